"""The posterior over segmentations, from draws of the modes: label-invariant summaries.

A draw's labels are arbitrary (any relabelling of the skills is the same segmentation), so
the summaries are the ones that do not depend on them:

- ``switch_probabilities``: per trajectory and step t, P(z_t != z_{t+1}), the posterior
  probability of a skill switch between t and t + 1;
- ``cosegmentation``: per trajectory, the matrix P(z_t = z_u) of two steps sharing a skill.

Both are Monte Carlo averages over the kept draws; entries past a trajectory's length are
NaN.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from npbrs.errors import InputError

__all__ = [
    "MAX_COSEGMENTATION_ROWS",
    "switch_probabilities",
    "cosegmentation",
    "cosegmentation_rows",
]

#: How many trajectories' co-segmentation matrices a result keeps (each is T x T).
MAX_COSEGMENTATION_ROWS = 16


def _check(modes, lengths):
    modes, lengths = np.asarray(modes), np.asarray(lengths)
    if modes.ndim != 3 or lengths.shape != modes.shape[1:2]:
        raise InputError(
            f"modes must be draws int[D, N, T] and lengths int[N]; got shapes "
            f"{modes.shape} and {lengths.shape}"
        )
    if modes.shape[0] == 0:
        raise InputError("the segmentation posterior needs at least one draw of the modes")
    return modes, lengths


def switch_probabilities(modes: ArrayLike, lengths: ArrayLike) -> np.ndarray:
    """float[N, T - 1]: P(z_t != z_{t+1}) over the draws ``modes`` int[D, N, T]; NaN where
    t + 1 >= lengths[i] (``lengths`` int[N])."""
    modes, lengths = _check(modes, lengths)
    switches = (modes[:, :, 1:] != modes[:, :, :-1]).mean(axis=0)
    real = np.arange(1, modes.shape[2])[None, :] < lengths[:, None]
    return np.where(real, switches, np.nan)


def cosegmentation(modes: ArrayLike, lengths: ArrayLike, rows: ArrayLike) -> np.ndarray:
    """float[len(rows), T, T]: P(z_t = z_u) for the trajectories ``rows`` over the draws
    ``modes`` int[D, N, T] (``lengths`` int[N], ``rows`` int[R]); NaN where t or u is past
    the trajectory's length."""
    modes, lengths = _check(modes, lengths)
    rows = np.asarray(rows, int)
    picked = modes[:, rows]  # [D, R, T]
    same = (picked[:, :, :, None] == picked[:, :, None, :]).mean(axis=0)
    steps = np.arange(modes.shape[2])
    real = steps[None, :] < lengths[rows][:, None]
    return np.where(real[:, :, None] & real[:, None, :], same, np.nan)


def cosegmentation_rows(frozen: ArrayLike, limit: int = MAX_COSEGMENTATION_ROWS) -> np.ndarray:
    """int[<= limit]: the trajectories whose co-segmentation a result keeps: the first
    ``limit`` that the sampler moves (``frozen`` bool[N]; frozen rows have one fixed
    segmentation)."""
    return np.flatnonzero(~np.asarray(frozen, bool))[:limit]
