"""Convergence of several chains: R-hat and bulk ESS of the label-invariant scalars, and the
stopping rule of run-until-converged sampling.

The numbers are ArviZ's (rank-normalised split R-hat, bulk ESS) with one convention added:
a quantity that takes one value in every draw of every chain (K+ when all chains sit at the
same number of skills) has R-hat 1 and an ESS equal to the number of draws, because every
estimate of its distribution from these draws is the same. ArviZ returns NaN there, which
no threshold can pass. Constant within each chain but different between chains is not
converged: R-hat is then infinite.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike

from npbrs.errors import InputError

__all__ = [
    "CHECKED",
    "ESS_MIN",
    "RHAT_MAX",
    "Convergence",
    "bulk_ess",
    "check_convergence_settings",
    "convergence",
    "rhat",
]

#: The quantities whose R-hat and ESS decide convergence.
CHECKED = ("log_joint", "num_skills")
#: The usual thresholds (Vehtari et al. 2021): R-hat at most 1.05, bulk ESS at least 100.
RHAT_MAX = 1.05
ESS_MIN = 100


def rhat(draws: ArrayLike) -> float:
    """Rank-normalised split R-hat of float[chain, draw] draws (see the module docstring)."""
    draws = np.asarray(draws, float)
    if draws.shape[0] < 2 or draws.shape[1] < 4:
        return float("nan")
    if np.all(draws == draws.flat[0]):
        return 1.0
    per_chain_constant = np.all(draws == draws[:, :1], axis=1)
    if per_chain_constant.all():
        return float("inf")
    import arviz as az

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        value = float(az.rhat(draws))
    return value if np.isfinite(value) else float("inf")


def bulk_ess(draws: ArrayLike) -> float:
    """Bulk effective sample size of float[chain, draw] draws (all chains together)."""
    draws = np.asarray(draws, float)
    if draws.shape[1] < 4:
        return float("nan")
    if np.all(draws == draws.flat[0]):
        return float(draws.size)
    import arviz as az

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        value = float(az.ess(draws, method="bulk"))
    return value if np.isfinite(value) else 0.0


class Convergence(dict):
    """``{"rhat_<name>": float, "ess_<name>": float}`` for the names in `CHECKED`, with
    `passes`."""

    def passes(self, rhat_max: float, ess_min: float) -> bool:
        """Every R-hat at most ``rhat_max`` and every bulk ESS at least ``ess_min``."""
        return all(self[f"rhat_{n}"] <= rhat_max and self[f"ess_{n}"] >= ess_min for n in CHECKED)

    def line(self) -> str:
        """A short progress text, e.g. ``R-hat log joint 1.021, K+ 1.000; ESS 143, 380``."""
        return (
            f"R-hat log joint {self['rhat_log_joint']:.3f}, K+ {self['rhat_num_skills']:.3f};"
            f" ESS {self['ess_log_joint']:.0f}, {self['ess_num_skills']:.0f}"
        )


def convergence(draws: dict) -> Convergence:
    """R-hat and bulk ESS of ``draws[name]`` (float[chain, draw]) for the names in `CHECKED`."""
    out = Convergence()
    for name in CHECKED:
        out[f"rhat_{name}"] = rhat(draws[name])
        out[f"ess_{name}"] = bulk_ess(draws[name])
    return out


def check_convergence_settings(
    until_rhat: float | None,
    max_sweeps: int | None,
    min_ess: float,
    num_warmup: int,
    num_samples: int,
    num_chains: int = 2,
) -> None:
    """Validate run-until-converged settings (see `segment`); InputError names the problem."""
    if until_rhat is None:
        if max_sweeps is not None:
            raise InputError(
                "max_sweeps caps run-until-converged sampling: give until_rhat "
                "too (e.g. --until-rhat 1.05)"
            )
        return
    if isinstance(until_rhat, bool) or not (1.0 < float(until_rhat) <= 2.0):
        raise InputError(f"until_rhat must be in (1, 2], got {until_rhat!r}")
    if int(num_chains) < 2:
        raise InputError(
            f"run-until-converged sampling compares chains: it needs at least 2, "
            f"got {num_chains} (or run a fixed number of sweeps, until_rhat none)"
        )
    if max_sweeps is None:
        raise InputError(
            "run-until-converged sampling needs max_sweeps, the cap on sweeps "
            "per chain (e.g. --max-sweeps 1000)"
        )
    if isinstance(max_sweeps, bool) or int(max_sweeps) != max_sweeps or int(max_sweeps) < 1:
        raise InputError(f"max_sweeps must be a positive integer, got {max_sweeps!r}")
    if int(max_sweeps) < int(num_warmup) + int(num_samples):
        raise InputError(
            f"max_sweeps ({max_sweeps}) must be at least warmup + samples "
            f"({int(num_warmup)} + {int(num_samples)})"
        )
    if not (float(min_ess) >= 0 and np.isfinite(min_ess)):
        raise InputError(f"min_ess must be a non-negative number, got {min_ess!r}")
