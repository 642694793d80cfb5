"""Trace plots of the label-invariant quantities; change-point probabilities."""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import arviz as az
import numpy as np
from matplotlib import MatplotlibDeprecationWarning
from matplotlib.ticker import MaxNLocator

from npbrs.io import atomic_savefig
from npbrs.plotting import plt

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from npbrs.bphmm.segment import SegmentationResult

__all__ = ["default_title", "plot_traces", "plot_change_points"]


#: Variables that take integer values (their axes get integer ticks).
INTEGER_VARIABLES = ("num_skills",)


def default_title(idata: az.InferenceData, path: str | os.PathLike | None = None) -> str:
    """The run a trace figure shows: the folder ``path`` is saved in (the run directory of
    ``npbrs segment``), then chains x draws, e.g. ``seg: 4 chains x 200 draws``."""
    sizes = idata.posterior.sizes
    shape = " x ".join(
        f"{sizes[dim]} {dim}{'s' if sizes[dim] != 1 else ''}" for dim in ("chain", "draw")
    )
    run = Path(path).absolute().parent.name if path is not None else ""
    return f"{run}: {shape}" if run else shape


def plot_traces(
    idata: az.InferenceData,
    path: str | os.PathLike | None = None,
    var_names: Sequence[str] = ("log_joint", "num_skills"),
    title: str | None = None,
) -> Figure | Path:
    """ArviZ trace plot of ``var_names``, every chain its own line (density and trace, with
    a chain legend), integer ticks for K+, and ``title`` above (default `default_title`:
    the folder of ``path`` and chains x draws; ``""`` for none): saved to ``path``
    (returned), or, without a path, the open matplotlib figure (e.g. for a notebook)."""
    if title is None:
        title = default_title(idata, path)
    var_names = [v for v in var_names if v in idata.posterior]
    with warnings.catch_warnings():
        # arviz 0.23 calls a matplotlib helper that matplotlib 3.11 deprecates; harmless.
        warnings.simplefilter("ignore", MatplotlibDeprecationWarning)
        axes = az.plot_trace(
            idata,
            var_names=var_names,
            compact=False,
            show=False,
            legend=idata.posterior.sizes["chain"] > 1,
        )
    axes = np.atleast_2d(axes)
    for row, name in zip(axes, var_names, strict=True):
        if name in INTEGER_VARIABLES:
            row[0].xaxis.set_major_locator(MaxNLocator(integer=True))
            row[1].yaxis.set_major_locator(MaxNLocator(integer=True))
    fig = axes.ravel()[0].figure
    if title:
        fig.suptitle(title)
    return _finish(fig, path)


def _finish(fig, path):
    """Lay out ``fig``; save it to ``path`` and close it (the path is returned), or return
    the open figure when there is no path (a notebook)."""
    fig.tight_layout()
    if path is None:
        return fig
    out = atomic_savefig(fig, Path(path), dpi=110)
    plt.close(fig)
    return out


def plot_change_points(
    result: SegmentationResult,
    path: str | os.PathLike | None = None,
    rows: Iterable[int] | None = None,
    max_rows: int = 4,
    title: str | None = None,
) -> Figure | Path:
    """Per trajectory (``rows``, default the first ``max_rows`` that the sampler moved), the
    posterior probability of a skill switch between t and t + 1, with the chosen state's
    switches (solid lines) and, when the result has a reference segmentation, its switches
    (dotted). Saved to ``path`` (returned), or the figure without a path."""
    if result.switch_probabilities is None:
        from npbrs.errors import InputError

        raise InputError("this result has no segmentation posterior (switch probabilities)")
    if rows is None:
        rows = np.flatnonzero(~np.asarray(result.frozen, bool))[:max_rows]
    rows = [int(i) for i in rows]
    fig, axes = plt.subplots(
        len(rows), 1, figsize=(8, 1.6 * len(rows) + 0.6), squeeze=False, sharex=True
    )
    for ax, i in zip(axes[:, 0], rows, strict=True):
        length = int(result.lengths[i])
        probability = result.switch_probabilities[i, : length - 1]
        ax.bar(
            np.arange(length - 1) + 0.5,
            probability,
            width=1.0,
            color="C0",
            alpha=0.7,
            label="P(switch)",
        )
        for k, switch in enumerate(result.switches(i)):
            ax.axvline(
                switch["step"] + 0.5, color="C3", lw=1.2, label="chosen state" if k == 0 else None
            )
        if result.reference_modes is not None:
            z = result.reference_modes[i, :length]
            for k, t in enumerate(np.flatnonzero(np.diff(z))):
                ax.axvline(
                    t + 0.5, color="k", ls=":", lw=1.2, label="reference" if k == 0 else None
                )
        ax.set_ylim(0, 1.05)
        ax.set_ylabel(f"traj. {i}", fontsize=9)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[-1, 0].set_xlabel("step t (a switch between t and t + 1 is drawn at t + 0.5)")
    fig.suptitle(title if title is not None else "posterior probability of a skill switch")
    return _finish(fig, path)
