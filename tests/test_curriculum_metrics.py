"""Transfer metrics against learning curves small enough to compute by hand."""

import json
from collections import namedtuple

import numpy as np
import pytest

from npbrs.curriculum import (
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
from npbrs.errors import InputError

# Steps per episode, [seeds, episodes]. With window 2 and threshold 5:
#   arm seed 0: window means [9, 6, 3.5, 3] -> first <= 5 ends at episode 4: 10+8+4+3 = 25
#   arm seed 1: window means [9, 5.5, 4.5, 3] -> episode 4: 12+6+5+4 = 27
#   baseline seed 0: [20, 15, 8, 5] -> 5 <= 5 at episode 5: 20+20+10+6+4 = 60
#   baseline seed 1: always 20 -> never reached, censored at its total 100
ARM_STEPS = np.array([[10, 8, 4, 3, 3], [12, 6, 5, 4, 2]])
BASELINE_STEPS = np.array([[20, 20, 10, 6, 4], [20, 20, 20, 20, 20]])

# Returns, [seeds, episodes], floor -10 (a truncated episode). Shifted by +10:
#   arm:      [2, 6, 8, 8] -> trapezoid 4 + 7 + 8 = 19;  [0, 4, 8, 10] -> 2 + 6 + 9 = 17
#   baseline: [0, 0, 4, 6] -> 0 + 2 + 5 = 7;  [0, 2, 2, 4] -> 1 + 2 + 3 = 6;
#             [0, 1, 0, 0] -> 0.5 + 0.5 + 0 = 1   (three seeds: arms need not match in seeds)
ARM_RETURNS = np.array([[-8.0, -4, -2, -2], [-10, -6, -2, 0]])
BASELINE_RETURNS = np.array([[-10.0, -10, -6, -4], [-10, -8, -8, -6], [-10, -9, -10, -10]])
SEED = 0


def test_smoothed_steps_are_full_window_means():
    np.testing.assert_allclose(smoothed_steps(ARM_STEPS, 2), [[9, 6, 3.5, 3], [9, 5.5, 4.5, 3]])
    np.testing.assert_allclose(smoothed_steps(ARM_STEPS, 5), [[5.6], [5.8]])


def test_time_to_threshold_counts_samples_to_the_end_of_the_first_good_window():
    result = time_to_threshold(ARM_STEPS, threshold_steps=5, window=2, seed=SEED)
    assert result["per_seed"] == [25.0, 27.0]
    assert result["mean"] == 26.0
    assert result["ci95"] == [25.0, 27.0]  # two seeds: resampled means {25, 26, 27}
    assert result["reached"] == [True, True]
    assert result["episodes"] == [4, 4]
    assert result["all_reached"] and not result["lower_bound"]


def test_a_run_that_never_reaches_threshold_is_censored_and_flagged():
    result = time_to_threshold(BASELINE_STEPS, threshold_steps=5, window=2, seed=SEED)
    assert result["per_seed"] == [60.0, 100.0]  # "falls to" is <=: 5 counts at episode 5
    assert result["mean"] == 80.0
    assert result["reached"] == [True, False]
    assert result["episodes"] == [5, None]
    assert not result["all_reached"] and result["lower_bound"]
    never = time_to_threshold(BASELINE_STEPS[1:], threshold_steps=5, window=2, seed=SEED)
    assert never["per_seed"] == [100.0] and never["ci95"] == [100.0, 100.0]
    assert never["reached"] == [False] and never["lower_bound"]


def test_threshold_reduction_and_what_censoring_makes_of_it():
    result = threshold_reduction(ARM_STEPS, BASELINE_STEPS, threshold_steps=5, window=2, seed=SEED)
    assert result["mean"] == pytest.approx(1 - 26 / 80)  # 0.675
    np.testing.assert_allclose(result["per_seed"], [1 - 25 / 80, 1 - 27 / 80])
    assert result["bound"] == "lower"  # only the baseline is censored: at least 0.675
    assert result["arm_all_reached"] and not result["baseline_all_reached"]
    lo, hi = result["ci95"]
    # resampled arm means in [25, 27], baseline means in [60, 100]
    assert 1 - 27 / 60 <= lo <= result["mean"] <= hi <= 1 - 25 / 100

    swapped = threshold_reduction(BASELINE_STEPS, ARM_STEPS, threshold_steps=5, window=2, seed=SEED)
    assert swapped["mean"] == pytest.approx(1 - 80 / 26) and swapped["bound"] == "upper"
    both = threshold_reduction(
        BASELINE_STEPS, BASELINE_STEPS, threshold_steps=5, window=2, seed=SEED
    )
    assert both["mean"] == 0.0 and both["bound"] == "unknown"
    exact = threshold_reduction(ARM_STEPS, ARM_STEPS[::-1], threshold_steps=5, window=2, seed=SEED)
    assert exact["mean"] == 0.0 and exact["bound"] == "exact"


def test_total_reward_is_the_trapezoid_area_above_the_floor():
    result = total_reward(ARM_RETURNS, floor=-10, seed=SEED)
    assert result["per_seed"] == [19.0, 17.0]
    assert result["mean"] == 18.0
    assert result["ci95"] == [17.0, 19.0]
    baseline = total_reward(BASELINE_RETURNS, floor=-10, seed=SEED)
    assert baseline["per_seed"] == [7.0, 6.0, 1.0]


def test_transfer_ratio_is_the_ratio_of_mean_areas():
    result = transfer_ratio(ARM_RETURNS, BASELINE_RETURNS, floor=-10, seed=SEED)
    assert result["mean"] == pytest.approx(18 / (14 / 3))  # 27 / 7
    np.testing.assert_allclose(result["per_seed"], [19 * 3 / 14, 17 * 3 / 14])
    assert np.mean(result["per_seed"]) == pytest.approx(result["mean"])
    lo, hi = result["ci95"]
    # resampled arm means in [17, 19], baseline means in [1, 7]
    assert 17 / 7 <= lo <= result["mean"] <= hi <= 19 / 1
    same = transfer_ratio(ARM_RETURNS, ARM_RETURNS, floor=-10, seed=SEED)
    assert same["mean"] == 1.0


def test_jumpstart_and_asymptotic_performance():
    result = jumpstart(ARM_RETURNS, BASELINE_RETURNS, first_episodes=2, seed=SEED)
    # first two episodes: arm means -6, -8 (mean -7); baseline -10, -9, -9.5 (mean -9.5)
    assert result["per_seed"] == [3.5, 1.5]
    assert result["mean"] == 2.5
    lo, hi = result["ci95"]
    assert 1.0 <= lo <= 2.5 <= hi <= 4.0  # extremes: -8 - (-9) and -6 - (-10)
    final = asymptotic_performance(ARM_RETURNS, last_episodes=2, seed=SEED)
    assert final["per_seed"] == [-2.0, -1.0]
    assert final["mean"] == -1.5 and final["ci95"] == [-2.0, -1.0]


def test_bootstrap_is_reproducible_and_covers_the_spread():
    values = np.arange(10.0)
    a = bootstrap_mean(values, seed=3)
    assert a == bootstrap_mean(values, seed=3)
    irregular = np.sqrt(values)  # resampled means on no grid: another seed moves the ends
    assert bootstrap_mean(irregular, seed=3)["ci95"] != bootstrap_mean(irregular, seed=4)["ci95"]
    # sd of a resampled mean = sd(values, ddof=0) / sqrt(10) = 0.908: the interval is about
    # +-1.96 of it; 10000 resamples put each quantile within 0.1 of the normal one
    lo, hi = a["ci95"]
    assert 4.5 - 1.96 * 0.908 - 0.3 <= lo <= 4.5 - 1.96 * 0.908 + 0.3
    assert 4.5 + 1.96 * 0.908 - 0.3 <= hi <= 4.5 + 1.96 * 0.908 + 0.3
    assert bootstrap_mean([2.5], seed=0)["ci95"] == [2.5, 2.5]


def test_transfer_metrics_takes_learning_curves_and_gives_json():
    Curves = namedtuple("Curves", "steps returns")
    arm = Curves(ARM_STEPS[:, :4], ARM_RETURNS)
    baseline = (BASELINE_STEPS[:, :4], BASELINE_RETURNS[:2])
    result = transfer_metrics(
        arm,
        baseline,
        threshold_steps=threshold_steps(2.5),
        floor=-10,
        seed=SEED,
        first_episodes=2,
        last_episodes=2,
        window=2,
    )
    assert set(result) == {
        "jumpstart",
        "asymptotic",
        "total_reward",
        "transfer_ratio",
        "time_to_threshold",
    }
    assert result["time_to_threshold"]["per_seed"] == [25.0, 27.0]  # threshold 2 x 2.5 = 5
    assert result["total_reward"]["mean"] == 18.0
    assert result["transfer_ratio"]["mean"] == pytest.approx(18 / 6.5)
    json.dumps(result, allow_nan=False)
    for metric in result.values():
        assert isinstance(metric["mean"], float) and len(metric["ci95"]) == 2


def test_threshold_steps_is_twice_the_optimum_by_default():
    assert threshold_steps(67) == 134.0
    assert threshold_steps(11, factor=3) == 33.0
    with pytest.raises(InputError, match="optimal_steps"):
        threshold_steps(0)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: time_to_threshold(np.zeros((0, 5)), threshold_steps=5, seed=0), "empty"),
        (lambda: time_to_threshold(np.zeros((2, 0)), threshold_steps=5, seed=0), "empty"),
        (lambda: time_to_threshold([3, 4, 5], threshold_steps=5, seed=0), r"values\[None, :\]"),
        (
            lambda: time_to_threshold([[3, np.nan]], threshold_steps=5, seed=0, window=1),
            "finite, got nan at seed 0, episode 1",
        ),
        (
            lambda: time_to_threshold([[3, 2.5]], threshold_steps=5, seed=0, window=1),
            "positive whole numbers",
        ),
        (
            lambda: time_to_threshold([[3, 0]], threshold_steps=5, seed=0, window=1),
            "positive whole numbers",
        ),
        (
            lambda: time_to_threshold(ARM_STEPS, threshold_steps=5, seed=0, window=6),
            "window must be at most the number of episodes",
        ),
        (
            lambda: time_to_threshold(ARM_STEPS, threshold_steps=float("nan"), seed=0),
            "threshold_steps must be a finite number",
        ),
        (lambda: time_to_threshold(ARM_STEPS, threshold_steps=5, seed=None), "seed must be"),
        (
            lambda: threshold_reduction(
                ARM_STEPS, BASELINE_STEPS[:, :4], threshold_steps=5, seed=0
            ),
            "same number of episodes, got 5 and 4",
        ),
        (
            lambda: transfer_ratio(ARM_RETURNS, BASELINE_RETURNS[:, :3], floor=-10, seed=0),
            "same number of episodes",
        ),
        (
            lambda: transfer_ratio(ARM_RETURNS, BASELINE_RETURNS, floor=-5, seed=0),
            "below floor=-5.0",
        ),
        (lambda: total_reward(ARM_RETURNS[:, :1], floor=-10, seed=0), "at least 2 episodes"),
        (
            lambda: jumpstart(ARM_RETURNS, BASELINE_RETURNS, first_episodes=0, seed=0),
            "first_episodes must be an integer >= 1",
        ),
        (
            lambda: asymptotic_performance(ARM_RETURNS, last_episodes=5, seed=0),
            "last_episodes must be at most",
        ),
        (lambda: asymptotic_performance([["a", "b"]], seed=0), "numeric array"),
        (lambda: bootstrap_mean([], seed=0), "non-empty"),
        (lambda: bootstrap_mean([1.0], seed=0, num_resamples=0), "num_resamples"),
        (
            lambda: transfer_metrics(
                (ARM_STEPS, ARM_RETURNS),
                (ARM_STEPS, ARM_RETURNS),
                threshold_steps=5,
                floor=-10,
                seed=0,
            ),
            r"curves: steps and returns must have the same shape",
        ),
        (
            lambda: transfer_metrics(
                ARM_STEPS, (ARM_STEPS, ARM_RETURNS), threshold_steps=5, floor=-10, seed=0
            ),
            r"\(steps, returns\) pair",
        ),
    ],
)
def test_bad_input_is_refused_with_a_clear_message(call, message):
    with pytest.raises(InputError, match=message):
        call()
