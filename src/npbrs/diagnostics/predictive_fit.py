"""Predictive fit of an NPBRS posterior: PSIS-LOO over trajectories (`arviz.loo`).

"Leave one trajectory out" here: the pointwise log-likelihood of trajectory i at a draw is
log p(a_i | s_i, f_i, eta_i, w), its actions given its states with the modes summed out,
at that draw's skill rewards w and at trajectory i's own feature row f_i and transition
weights eta_i. PSIS-LOO then estimates sum_i log p(a_i | s_i, a_-i) with trajectory i's
*global* evidence (the rewards) refitted without it but its *local* latent variables
(f_i, eta_i) still those drawn with it: a conditional, not a fresh-trajectory, predictive.
It ranks settings that share the data by how well their skills explain each
demonstration; the dynamics log P(s' | s, a) are left out, the same for every setting.
Pareto k above 0.7 marks a trajectory whose importance weights cannot be trusted.

PSIS runs in float64: ArviZ's Pareto fit on float32 log-likelihoods returns NaN when one
trajectory's values span hundreds of nats across draws, which unconverged runs reach.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from npbrs.errors import InputError

if TYPE_CHECKING:
    import arviz

__all__ = [
    "PARETO_K_MAX",
    "LOG_LIKELIHOOD_VARIABLE",
    "require_log_likelihood",
    "loo_summary",
    "loo_inference_data",
]

#: Pareto k above this: the PSIS estimate of that trajectory is unreliable (ArviZ's rule).
PARETO_K_MAX = 0.7
#: The variable of the ``log_likelihood`` group that holds the per-trajectory values.
LOG_LIKELIHOOD_VARIABLE = "actions"


def require_log_likelihood(idata: arviz.InferenceData, name: str = "the run") -> None:
    """Raise `InputError` unless ``idata`` has the per-trajectory log-likelihood."""
    group = getattr(idata, "log_likelihood", None)
    if group is None or LOG_LIKELIHOOD_VARIABLE not in group:
        raise InputError(
            f"{name} has no per-trajectory log-likelihood (no log_likelihood group in its "
            "posterior; results saved before npbrs recorded it lack it): segment the "
            "demonstrations again to compare predictive fit"
        )


def loo_inference_data(log_likelihood: ArrayLike) -> arviz.InferenceData:
    """The smallest `arviz.InferenceData` that `arviz.loo` and `arviz.compare` take: the
    per-trajectory log-likelihood float[chain, draw, trajectory] in float64."""
    import arviz as az

    values = np.asarray(log_likelihood, np.float64)
    return az.from_dict(
        posterior={"log_likelihood_sum": values.sum(axis=-1)},
        log_likelihood={LOG_LIKELIHOOD_VARIABLE: values},
    )


def loo_summary(idata: arviz.InferenceData, name: str = "the run") -> dict:
    """PSIS-LOO of the trajectories: ``elpd_loo``, ``se``, ``p_loo``, the number of
    trajectories, and how many have Pareto k > `PARETO_K_MAX` (``pareto_k_bad``) and the
    largest k."""
    import arviz as az

    require_log_likelihood(idata, name)
    run = loo_inference_data(idata.log_likelihood[LOG_LIKELIHOOD_VARIABLE].values)
    with warnings.catch_warnings():
        # ArviZ warns on Pareto k > 0.7; the count is reported instead
        warnings.simplefilter("ignore", UserWarning)
        # Its generalized-Pareto fit exponentiates log-likelihood differences; an overflow
        # there gives a weight of 0, which it then drops (the fit is unaffected).
        warnings.filterwarnings("ignore", message="overflow encountered", category=RuntimeWarning)
        loo = az.loo(run, pointwise=True, var_name=LOG_LIKELIHOOD_VARIABLE)
    k = np.asarray(loo.pareto_k)
    return {
        "elpd_loo": float(loo.elpd_loo),
        "se": float(loo.se),
        "p_loo": float(loo.p_loo),
        "num_trajectories": int(k.size),
        "pareto_k_bad": int(np.sum(k > PARETO_K_MAX)),
        "pareto_k_max": float(np.max(k)),
    }
