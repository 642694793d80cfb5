"""Convergence diagnostics of NPBRS runs on label-invariant quantities, in plain words.

Skill labels permute between chains, so R-hat and ESS are computed only on quantities that
do not depend on labels: the log joint, K+, skills and segments per trajectory, the Hamming
distance to a reference, and the hyperparameters.
"""

from npbrs.diagnostics.plots import plot_traces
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
    "convergence_report",
    "plot_traces",
    "scalar_variables",
    "summary_table",
]
