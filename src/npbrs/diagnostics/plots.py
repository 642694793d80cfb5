"""Trace plots of the label-invariant quantities."""

from __future__ import annotations

import warnings
from pathlib import Path

import arviz as az
from matplotlib import MatplotlibDeprecationWarning

from npbrs.io import atomic_savefig
from npbrs.plotting import plt

__all__ = ["plot_traces"]


def plot_traces(idata, path=None, var_names=("log_joint", "num_skills")):
    """ArviZ trace plot (density and trace per chain) of ``var_names``: saved to ``path``
    (returned), or, without a path, the open matplotlib figure (e.g. for a notebook)."""
    var_names = [v for v in var_names if v in idata.posterior]
    with warnings.catch_warnings():
        # arviz 0.23 calls a matplotlib helper that matplotlib 3.11 deprecates; harmless.
        warnings.simplefilter("ignore", MatplotlibDeprecationWarning)
        axes = az.plot_trace(idata, var_names=var_names, compact=False, show=False)
    fig = axes.ravel()[0].figure
    fig.tight_layout()
    if path is None:
        return fig
    out = atomic_savefig(fig, Path(path), dpi=110)
    plt.close(fig)
    return out
