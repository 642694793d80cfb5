"""ArviZ summaries and the R-hat / ESS checks, explained for newcomers."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import arviz as az
import numpy as np

from npbrs.bphmm.convergence import CHECKED, ESS_MIN, RHAT_MAX, bulk_ess
from npbrs.bphmm.convergence import rhat as converged_rhat

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["RHAT_MAX", "ESS_MIN", "scalar_variables", "summary_table", "convergence_report"]


_ORDER = ("log_joint", "num_skills", "hamming", "mass", "alpha", "kappa")


def scalar_variables(idata: az.InferenceData) -> list[str]:
    """The label-invariant scalar variables present in ``idata.posterior``."""
    return [name for name in _ORDER if name in idata.posterior]


def summary_table(idata: az.InferenceData, var_names: Sequence[str] | None = None) -> pd.DataFrame:
    """`arviz.summary` (a pandas DataFrame) of the label-invariant scalars."""
    var_names = scalar_variables(idata) if var_names is None else var_names
    with warnings.catch_warnings():
        # A quantity constant within chains (e.g. K+ in a short run) has no defined R-hat;
        # ArviZ then divides by zero. The report below says so in words instead.
        warnings.simplefilter("ignore", RuntimeWarning)
        return az.summary(idata, var_names=var_names, kind="all", round_to=4)


def _value(table, name, column):
    value = float(table.loc[name, column])
    return value if np.isfinite(value) else float("nan")


def convergence_report(idata: az.InferenceData) -> tuple[list[str], dict]:
    """Plain-language warnings for R-hat > 1.05 or ESS < 100, and the numbers behind them.

    Returns:
        (messages, numbers) where numbers has ``rhat_<var>`` and ``ess_<var>`` (bulk ESS)
        for every label-invariant scalar.
    """
    table = summary_table(idata)
    chains = idata.posterior.sizes["chain"]
    messages, numbers = [], {}
    for name in table.index:
        rhat, ess = _value(table, name, "r_hat"), _value(table, name, "ess_bulk")
        if name in CHECKED:  # the convention for a value that never changes in any chain
            draws = idata.posterior[name].values
            rhat, ess = converged_rhat(draws), bulk_ess(draws)
        numbers[f"rhat_{name}"], numbers[f"ess_{name}"] = rhat, ess
        if chains > 1 and np.isnan(rhat):
            messages.append(
                f"{name}: R-hat is undefined because the value never changed within the "
                "chains; run longer before trusting it."
            )
        elif chains > 1 and not rhat <= RHAT_MAX:  # inf: constant chains that disagree
            messages.append(
                f"{name}: R-hat is {rhat:.3f} (above {RHAT_MAX}). The {chains} chains do not "
                "agree yet, so they have not converged to the same distribution; run more "
                "warmup and samples, and check the trace plot for chains stuck apart."
            )
        if not ess >= ESS_MIN:
            messages.append(
                f"{name}: the effective sample size is {ess:.0f} (below {ESS_MIN}). The draws "
                "are strongly autocorrelated, so they carry the information of only that many "
                "independent draws; means and intervals are unreliable. Run more samples."
            )
    if chains == 1:
        messages.append("only one chain: R-hat needs at least two chains to compare.")
    return messages, numbers
