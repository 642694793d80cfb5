"""The curriculum (Algorithm 4) and Taylor & Stone's transfer metrics.

Modules: `metrics` (jumpstart, asymptotic performance, total reward, transfer ratio, time
to threshold and the threshold reduction, with bootstrap intervals over seeds).
"""

from npbrs.curriculum import metrics
from npbrs.curriculum.metrics import (
    DEFAULT_NUM_RESAMPLES,
    asymptotic_performance,
    bootstrap_mean,
    jumpstart,
    smoothed_steps,
    threshold_reduction,
    threshold_steps,
    time_to_threshold,
    total_reward,
    transfer_metrics,
    transfer_ratio,
)

__all__ = [
    "DEFAULT_NUM_RESAMPLES",
    "asymptotic_performance",
    "bootstrap_mean",
    "jumpstart",
    "metrics",
    "smoothed_steps",
    "threshold_reduction",
    "threshold_steps",
    "time_to_threshold",
    "total_reward",
    "transfer_metrics",
    "transfer_ratio",
]
