"""Trace plots of the label-invariant quantities."""

from __future__ import annotations

import warnings
from pathlib import Path

import arviz as az
import numpy as np
from matplotlib import MatplotlibDeprecationWarning
from matplotlib.ticker import MaxNLocator

from npbrs.io import atomic_savefig
from npbrs.plotting import plt

__all__ = ["plot_traces"]


#: Variables that take integer values (their axes get integer ticks).
INTEGER_VARIABLES = ("num_skills",)


def plot_traces(idata, path=None, var_names=("log_joint", "num_skills"), title=None):
    """ArviZ trace plot of ``var_names``, every chain its own line (density and trace, with
    a chain legend), integer ticks for K+, and ``title`` above: saved to ``path``
    (returned), or, without a path, the open matplotlib figure (e.g. for a notebook)."""
    var_names = [v for v in var_names if v in idata.posterior]
    with warnings.catch_warnings():
        # arviz 0.23 calls a matplotlib helper that matplotlib 3.11 deprecates; harmless.
        warnings.simplefilter("ignore", MatplotlibDeprecationWarning)
        axes = az.plot_trace(idata, var_names=var_names, compact=False, show=False,
                             legend=idata.posterior.sizes["chain"] > 1)
    axes = np.atleast_2d(axes)
    for row, name in zip(axes, var_names, strict=True):
        if name in INTEGER_VARIABLES:
            row[0].xaxis.set_major_locator(MaxNLocator(integer=True))
            row[1].yaxis.set_major_locator(MaxNLocator(integer=True))
    fig = axes.ravel()[0].figure
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is None:
        return fig
    out = atomic_savefig(fig, Path(path), dpi=110)
    plt.close(fig)
    return out
