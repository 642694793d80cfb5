"""Taylor & Stone's transfer metrics from learning curves, with bootstrap intervals over seeds.

Inputs are learning curves of one arm: ``steps`` (primitive environment steps per episode,
positive whole numbers) and ``returns`` (undiscounted return per episode), both
float[num_seeds, num_episodes]. "Samples" are primitive steps, also inside options, so the
sample axis is ``cumsum(steps)``. Comparisons take a *baseline* arm (learning without
transfer, the Q-learning arm of the curriculum) with the same number of episodes; the two
arms are independent runs, so their seeds are not paired and may differ in number.

Definitions (docs/design.md §9; the choices it leaves open are in docs/decisions.md):

- **jumpstart**: mean return over the first ``first_episodes`` episodes, minus the same for
  the baseline. Per seed: the seed's value minus the baseline's mean over its seeds.
- **asymptotic performance** (``asymptotic``): mean return over the last ``last_episodes``
  episodes.
- **total reward**: area under the return curve by the trapezoidal rule over episodes
  (unit spacing, from the first episode to the last), of ``returns - floor``; ``floor`` is
  the return of an episode that is truncated without reaching the goal (``-max_steps``
  under -1 step rewards), so such an episode scores 0 and the area is never negative.
- **transfer ratio**: total reward of the arm over total reward of the baseline,
  ``mean(AUC) / mean(AUC_baseline)``; > 1 means transfer helped. Per seed: the seed's AUC
  over the baseline's mean AUC (so the per-seed values average to the ratio).
- **time to threshold** (TTT): the smoothed episode length is the mean of the last
  ``window`` episodes (defined from episode ``window`` on: a full window, so one lucky
  short episode is not enough); TTT is the number of samples up to and including the first
  episode at which it is ``<= threshold_steps`` (by default 2 x optimal steps, see
  `threshold_steps`). A run that never gets there is *censored*: its TTT is its total
  number of samples (a lower bound on the true TTT), flagged in ``reached``; the mean of a
  metric with any censored seed is then only a lower bound (``lower_bound: true``).
- **threshold reduction**: ``1 - mean(TTT) / mean(TTT_baseline)`` (the dissertation's
  71.32% on task 8). Censoring decides what it is: ``bound`` is ``"exact"`` when both arms
  reached threshold in every seed, ``"lower"`` when only the baseline has censored seeds
  (its true TTT can only be larger, so the true reduction too), ``"upper"`` when only the
  arm has, ``"unknown"`` when both have.

Uncertainty: every metric is ``{"per_seed": [...], "mean": x, "ci95": [lo, hi]}`` (plain
Python floats, JSON-ready). ``ci95`` is a percentile bootstrap over seeds: the statistic
(the mean, or the difference or ratio of two arms' means) is recomputed on
``num_resamples`` resamples of the seeds with replacement -- of both arms independently
for comparisons -- and the 2.5% and 97.5% empirical quantiles (inverted CDF, no
interpolation) are reported. Same ``seed``, same interval. With one seed the interval is
the point.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from npbrs.errors import InputError
from npbrs.limits import MAX_EPISODES
from npbrs.settings import Validated, setting

#: An arm's curves: anything with ``.steps`` and ``.returns`` (`npbrs.rl.LearningCurves`,
#: `npbrs.runner.Curves`) or a ``(steps, returns)`` pair.
CurvesLike = object

__all__ = [
    "MetricsConfig",
    "DEFAULT_NUM_RESAMPLES",
    "bootstrap_mean",
    "smoothed_steps",
    "threshold_steps",
    "jumpstart",
    "asymptotic_performance",
    "total_reward",
    "transfer_ratio",
    "time_to_threshold",
    "threshold_reduction",
    "transfer_metrics",
]

DEFAULT_NUM_RESAMPLES = 10_000


# ----------------------------------------------------------------------------- validation


@dataclass(frozen=True)
class MetricsConfig(Validated):
    """Settings of the transfer metrics an experiment reports.

    Attributes:
        threshold_factor: the time-to-threshold threshold is this times optimal steps
            (`threshold_steps`).
        window: episodes in the smoothed episode length of time to threshold.
        first_episodes, last_episodes: episodes of jumpstart and asymptotic performance.
        num_resamples: bootstrap resamples of the 95% intervals.
    """

    threshold_factor: float = setting(2.0, low=1.0)
    window: int = setting(5, low=1, high=MAX_EPISODES)
    first_episodes: int = setting(10, low=1, high=MAX_EPISODES)
    last_episodes: int = setting(10, low=1, high=MAX_EPISODES)
    num_resamples: int = setting(10_000, low=1, high=100_000)  # [resamples, seeds] arrays

    def check_episodes(
        self,
        episodes: int,
        names: tuple[str, ...] = ("window", "first_episodes", "last_episodes"),
    ) -> None:
        """An `InputError` if a count of ``names`` (those a run uses) exceeds ``episodes``,
        the learners' (``learner.episodes`` of the config holding this block)."""
        for name in names:
            if getattr(self, name) > episodes:
                raise InputError(
                    f"metrics.{name} ({getattr(self, name)}) cannot "
                    f"exceed learner.episodes ({episodes})"
                )


def _curve(values, name: str) -> np.ndarray:
    """float64[num_seeds, num_episodes], non-empty and finite."""
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a numeric array of shape (seeds, episodes)") from None
    if array.ndim != 2:
        raise InputError(
            f"{name} must have shape (seeds, episodes), got shape {array.shape}"
            + (" (for one seed pass values[None, :])" if array.ndim == 1 else "")
        )
    if array.size == 0:
        raise InputError(
            f"{name} is empty (shape {array.shape}): need at least one seed and one episode"
        )
    bad = ~np.isfinite(array)
    if bad.any():
        seed, episode = np.argwhere(bad)[0]
        raise InputError(
            f"{name} must be finite, got {array[seed, episode]} at seed {seed}, episode {episode}"
        )
    return array


def _steps(values, name: str = "steps") -> np.ndarray:
    steps = _curve(values, name)
    if np.any(steps < 1) or np.any(steps != np.round(steps)):
        raise InputError(
            f"{name} must hold positive whole numbers of primitive steps per "
            f"episode, got values in [{steps.min()}, {steps.max()}]"
        )
    return steps


def _same_episodes(a: np.ndarray, b: np.ndarray, what: str) -> None:
    if a.shape[1] != b.shape[1]:
        raise InputError(
            f"{what}: the arm and the baseline must have the same number of "
            f"episodes, got {a.shape[1]} and {b.shape[1]}"
        )


def _same_shape(steps: np.ndarray, returns: np.ndarray, name: str) -> None:
    if steps.shape != returns.shape:
        raise InputError(
            f"{name}: steps and returns must have the same shape (seeds, "
            f"episodes), got {steps.shape} and {returns.shape}"
        )


def _count(value, name: str, low: int = 1, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
    if high is not None and value > high:
        raise InputError(f"{name} must be at most the number of episodes ({high}), got {value}")
    return int(value)


def _seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def _number(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    return float(value)


# ------------------------------------------------------------------------------ bootstrap


def _quantiles(statistics: np.ndarray) -> list[float]:
    lo, hi = np.quantile(statistics, [0.025, 0.975], method="inverted_cdf")
    return [float(lo), float(hi)]


def _resampled_means(values: np.ndarray, rng: np.random.Generator, num_resamples: int):
    index = rng.integers(0, values.shape[0], size=(num_resamples, values.shape[0]))
    return values[index].mean(axis=1)


def _summary(per_seed: np.ndarray, mean: float, statistics: np.ndarray) -> dict:
    return {
        "per_seed": [float(v) for v in per_seed],
        "mean": float(mean),
        "ci95": _quantiles(statistics),
    }


def bootstrap_mean(
    values: ArrayLike, *, seed: int, num_resamples: int = DEFAULT_NUM_RESAMPLES
) -> dict:
    """``{"per_seed", "mean", "ci95"}`` of per-seed values float[num_seeds]."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.size == 0 or not np.all(np.isfinite(values)):
        raise InputError(
            f"values must be a non-empty finite 1-D array (one per seed), got shape {values.shape}"
        )
    rng = np.random.default_rng(_seed(seed))
    num_resamples = _count(num_resamples, "num_resamples")
    return _summary(values, values.mean(), _resampled_means(values, rng, num_resamples))


def _compare(values, baseline, combine, *, seed, num_resamples) -> dict:
    """Two independent samples: per seed ``combine(values_i, mean(baseline))``; the mean
    and each resample use ``combine(mean(values), mean(baseline))``."""
    rng = np.random.default_rng(_seed(seed))
    num_resamples = _count(num_resamples, "num_resamples")
    means = _resampled_means(values, rng, num_resamples)
    baseline_means = _resampled_means(baseline, rng, num_resamples)
    with np.errstate(divide="ignore", invalid="ignore"):
        statistics = combine(means, baseline_means)
        per_seed = combine(values, baseline.mean())
        mean = combine(values.mean(), baseline.mean())
    return _summary(per_seed, mean, statistics)


# ---------------------------------------------------------------------------- the metrics


def threshold_steps(optimal_steps: float, factor: float = 2.0) -> float:
    """The threshold episode length: ``factor`` x the optimal steps (the dissertation's 2)."""
    optimal_steps = _number(optimal_steps, "optimal_steps")
    factor = _number(factor, "factor")
    if optimal_steps <= 0 or factor < 1:
        raise InputError(
            f"need optimal_steps > 0 and factor >= 1, got {optimal_steps} and {factor}"
        )
    return factor * optimal_steps


def smoothed_steps(steps: ArrayLike, window: int) -> np.ndarray:
    """float[num_seeds, num_episodes - window + 1]: the mean episode length of each full
    window of ``window`` consecutive episodes; column j ends at episode ``j + window - 1``."""
    steps = _steps(steps)
    window = _count(window, "window", high=steps.shape[1])
    totals = np.cumsum(np.pad(steps, ((0, 0), (1, 0))), axis=1)
    return (totals[:, window:] - totals[:, :-window]) / window


def jumpstart(
    returns: ArrayLike,
    baseline_returns: ArrayLike,
    *,
    seed: int,
    first_episodes: int = 10,
    num_resamples: int = DEFAULT_NUM_RESAMPLES,
) -> dict:
    """Mean return of the first ``first_episodes`` episodes minus the baseline's."""
    returns = _curve(returns, "returns")
    baseline = _curve(baseline_returns, "baseline_returns")
    _same_episodes(returns, baseline, "jumpstart")
    n = _count(first_episodes, "first_episodes", high=returns.shape[1])
    return _compare(
        returns[:, :n].mean(axis=1),
        baseline[:, :n].mean(axis=1),
        np.subtract,
        seed=seed,
        num_resamples=num_resamples,
    )


def asymptotic_performance(
    returns: ArrayLike,
    *,
    seed: int,
    last_episodes: int = 10,
    num_resamples: int = DEFAULT_NUM_RESAMPLES,
) -> dict:
    """Mean return of the last ``last_episodes`` episodes."""
    returns = _curve(returns, "returns")
    n = _count(last_episodes, "last_episodes", high=returns.shape[1])
    return bootstrap_mean(returns[:, -n:].mean(axis=1), seed=seed, num_resamples=num_resamples)


def _areas(returns: np.ndarray, floor: float, name: str) -> np.ndarray:
    if returns.shape[1] < 2:
        raise InputError(
            f"{name}: the area under a curve needs at least 2 episodes, got {returns.shape[1]}"
        )
    lowest = returns.min()
    if lowest < floor:
        raise InputError(
            f"{name} go below floor={floor} (lowest {lowest}): floor must be "
            "the lowest possible return, that of a truncated episode (e.g. "
            "-max_steps under -1 step rewards)"
        )
    return np.trapezoid(returns - floor, axis=1)


def total_reward(
    returns: ArrayLike, *, floor: float, seed: int, num_resamples: int = DEFAULT_NUM_RESAMPLES
) -> dict:
    """Trapezoid area under the return curve over episodes, shifted by ``floor``."""
    returns = _curve(returns, "returns")
    areas = _areas(returns, _number(floor, "floor"), "returns")
    return bootstrap_mean(areas, seed=seed, num_resamples=num_resamples)


def transfer_ratio(
    returns: ArrayLike,
    baseline_returns: ArrayLike,
    *,
    floor: float,
    seed: int,
    num_resamples: int = DEFAULT_NUM_RESAMPLES,
) -> dict:
    """Total reward with transfer over total reward without (> 1: transfer helped).

    If the baseline's area is 0 (every episode of every seed truncated) the ratio is
    infinite and reported as ``inf`` (``"inf"`` in npbrs' JSON files).
    """
    floor = _number(floor, "floor")
    returns = _curve(returns, "returns")
    baseline = _curve(baseline_returns, "baseline_returns")
    _same_episodes(returns, baseline, "transfer_ratio")
    return _compare(
        _areas(returns, floor, "returns"),
        _areas(baseline, floor, "baseline_returns"),
        np.divide,
        seed=seed,
        num_resamples=num_resamples,
    )


def _time_to_threshold(steps: np.ndarray, threshold: float, window: int):
    """(samples float[num_seeds], reached bool[num_seeds], episodes int[num_seeds])."""
    window = _count(window, "window", high=steps.shape[1])
    below = smoothed_steps(steps, window) <= threshold
    reached = below.any(axis=1)
    last = np.where(reached, np.argmax(below, axis=1) + window - 1, steps.shape[1] - 1)
    samples = np.cumsum(steps, axis=1)[np.arange(steps.shape[0]), last]
    return samples, reached, last + 1


def time_to_threshold(
    steps: ArrayLike,
    *,
    threshold_steps: float,
    seed: int,
    window: int = 5,
    num_resamples: int = DEFAULT_NUM_RESAMPLES,
) -> dict:
    """Samples until the ``window``-episode mean length first falls to ``threshold_steps``.

    Besides ``per_seed``, ``mean`` and ``ci95`` (in samples), the result has ``reached``
    (per seed), ``episodes`` (per seed: episodes used, ``None`` if never reached),
    ``all_reached`` and ``lower_bound`` (true when a seed is censored at its total samples,
    so the mean and interval only bound the true TTT from below).
    """
    steps = _steps(steps)
    threshold = _number(threshold_steps, "threshold_steps")
    if threshold <= 0:
        raise InputError(f"threshold_steps must be positive, got {threshold}")
    samples, reached, episodes = _time_to_threshold(steps, threshold, window)
    result = bootstrap_mean(samples, seed=seed, num_resamples=num_resamples)
    result["reached"] = [bool(r) for r in reached]
    result["episodes"] = [int(e) if r else None for e, r in zip(episodes, reached, strict=True)]
    result["all_reached"] = bool(reached.all())
    result["lower_bound"] = not result["all_reached"]
    return result


def threshold_reduction(
    steps: ArrayLike,
    baseline_steps: ArrayLike,
    *,
    threshold_steps: float,
    seed: int,
    window: int = 5,
    num_resamples: int = DEFAULT_NUM_RESAMPLES,
) -> dict:
    """``1 - mean(TTT) / mean(TTT_baseline)``: the fraction of samples saved by transfer.

    The result has ``per_seed``, ``mean``, ``ci95``, ``arm_all_reached``,
    ``baseline_all_reached`` and ``bound``: ``"exact"``, ``"lower"`` (only the baseline has
    censored seeds: the true reduction is at least this), ``"upper"`` (only the arm has) or
    ``"unknown"`` (both have).
    """
    steps = _steps(steps)
    baseline = _steps(baseline_steps, "baseline_steps")
    _same_episodes(steps, baseline, "threshold_reduction")
    threshold = _number(threshold_steps, "threshold_steps")
    if threshold <= 0:
        raise InputError(f"threshold_steps must be positive, got {threshold}")
    arm_samples, arm_reached, _ = _time_to_threshold(steps, threshold, window)
    base_samples, base_reached, _ = _time_to_threshold(baseline, threshold, window)
    result = _compare(
        arm_samples, base_samples, lambda a, b: 1.0 - a / b, seed=seed, num_resamples=num_resamples
    )
    arm_ok, base_ok = bool(arm_reached.all()), bool(base_reached.all())
    result["arm_all_reached"] = arm_ok
    result["baseline_all_reached"] = base_ok
    result["bound"] = {
        (True, True): "exact",
        (True, False): "lower",
        (False, True): "upper",
        (False, False): "unknown",
    }[(arm_ok, base_ok)]
    return result


def _steps_and_returns(curves, name: str):
    if hasattr(curves, "steps") and hasattr(curves, "returns"):
        steps, returns = curves.steps, curves.returns
    elif isinstance(curves, tuple | list) and len(curves) == 2:
        steps, returns = curves
    else:
        raise InputError(
            f"{name} must have .steps and .returns (e.g. LearningCurves) or be "
            f"a (steps, returns) pair, got {type(curves).__name__}"
        )
    steps = _steps(steps, f"{name}.steps")
    returns = _curve(returns, f"{name}.returns")
    _same_shape(steps, returns, name)
    return steps, returns


def transfer_metrics(
    curves: CurvesLike,
    baseline: CurvesLike,
    *,
    threshold_steps: float,
    floor: float,
    seed: int,
    first_episodes: int = 10,
    last_episodes: int = 10,
    window: int = 5,
    num_resamples: int = DEFAULT_NUM_RESAMPLES,
) -> dict:
    """All five metrics of one arm against a baseline arm.

    ``curves`` and ``baseline``: `npbrs.rl.LearningCurves` (from `train_seeds`) or
    ``(steps, returns)`` pairs of float[num_seeds, num_episodes]. Returns a dict with
    ``jumpstart``, ``asymptotic``, ``total_reward``, ``transfer_ratio`` and
    ``time_to_threshold``, each as its function returns it.
    """
    steps, returns = _steps_and_returns(curves, "curves")
    _, baseline_returns = _steps_and_returns(baseline, "baseline")
    common = {"seed": seed, "num_resamples": num_resamples}
    return {
        "jumpstart": jumpstart(returns, baseline_returns, first_episodes=first_episodes, **common),
        "asymptotic": asymptotic_performance(returns, last_episodes=last_episodes, **common),
        "total_reward": total_reward(returns, floor=floor, **common),
        "transfer_ratio": transfer_ratio(returns, baseline_returns, floor=floor, **common),
        "time_to_threshold": time_to_threshold(
            steps, threshold_steps=threshold_steps, window=window, **common
        ),
    }
