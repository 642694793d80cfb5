"""Convergence diagnostics of NPBRS runs on label-invariant quantities, in plain words.

Skill labels permute between chains, so R-hat and ESS are computed only on quantities that
do not depend on labels: the log joint, K+, skills and segments per trajectory, the Hamming
distance to a reference, and the hyperparameters. Predictive fit (`predictive_fit`) is
PSIS-LOO over trajectories; `plot_change_points` draws the segmentation posterior.
"""

from npbrs.diagnostics.plots import plot_change_points, plot_traces
from npbrs.diagnostics.predictive_fit import (
    PARETO_K_MAX,
    loo_summary,
    require_log_likelihood,
)
from npbrs.diagnostics.summary import (
    ESS_MIN,
    RHAT_MAX,
    convergence_report,
    scalar_variables,
    summary_table,
)

__all__ = [
    "ESS_MIN",
    "RHAT_MAX",
    "PARETO_K_MAX",
    "convergence_report",
    "loo_summary",
    "plot_change_points",
    "plot_traces",
    "require_log_likelihood",
    "scalar_variables",
    "summary_table",
]
