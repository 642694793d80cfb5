"""Initiation sets by competence: exact success probabilities and the extended sets."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from handmade_skills import DOMAIN, INPUTS, MDP, PLANS, UNUSED, segmentation_of
from npbrs.envs import StateSet, TabularMDP, Task, make_mdp
from npbrs.errors import InputError
from npbrs.rl import Options
from npbrs.skills import (
    OptionsConfig,
    build_options,
    extend_initiation,
    option_outcomes,
    state_starts,
    success_probability,
)

FORWARD = 0.8  # a "right" step moves with this probability, else stays


def corridor(length: int = 6, forward: float = FORWARD) -> TabularMDP:
    """States 0..length-1; action 0 = right (moves w.p. ``forward``), action 1 = stay."""
    next_states = np.zeros((length, 2, 2), np.int32)
    next_probs = np.zeros((length, 2, 2))
    for s in range(length):
        next_states[s, 0] = [min(s + 1, length - 1), s]
        next_probs[s, 0] = [forward, 1 - forward]
        next_states[s, 1] = [s, s]
        next_probs[s, 1] = [1.0, 0.0]
    return TabularMDP.create(
        next_states, next_probs, 0.0, np.zeros(length, bool), np.ones(length) / length
    )


def to_the_end(length: int = 6, beta_outside: float = 0.0) -> Options:
    """One option: go right, stop at the last state (beta 1), called only in state 0."""
    beta = np.full(length, beta_outside, np.float32)
    beta[-1] = 1.0
    initiation = np.zeros(length, bool)
    initiation[0] = True
    return Options(initiation[None], np.zeros((1, length), np.int32), beta[None])


def binomial_tail(successes: int, trials: int, p: float) -> float:
    """P(at least ``successes`` of ``trials`` Bernoulli(p))."""
    return sum(
        math.comb(trials, j) * p**j * (1 - p) ** (trials - j) for j in range(successes, trials + 1)
    )


@pytest.mark.parametrize("max_steps", [1, 3, 5, 8])
def test_success_probability_is_the_exact_negative_binomial(max_steps):
    length = 6
    success = success_probability(to_the_end(length), corridor(length), max_steps)
    for s in range(length - 1):
        distance = length - 1 - s
        assert success[0, s] == pytest.approx(
            binomial_tail(distance, max_steps, FORWARD), abs=1e-6
        )  # the MDP stores float32


def test_stopping_by_the_beta_coin_outside_the_region_is_a_failure():
    length = 4
    success = success_probability(
        to_the_end(length, beta_outside=0.25), corridor(length, forward=1.0), 50
    )
    # each arrival at an interior state is a 1/4 chance of stopping short
    for s in range(length - 1):
        interior = length - 2 - s
        assert success[0, s] == pytest.approx(0.75**interior, abs=1e-6)


def test_success_probability_agrees_with_the_forward_outcomes_of_every_start():
    segmentation, trajectories = segmentation_of(PLANS, extra_features=[UNUSED])
    library = build_options(
        segmentation,
        trajectories,
        MDP,
        jnp.asarray(DOMAIN.features),
        INPUTS,
        OptionsConfig(merge_duplicates=False),
    ).library
    # the skills' MDP, and a task MDP whose goal is terminal
    task = make_mdp(DOMAIN, Task("t", StateSet("bottom-right"), StateSet("bottom-left")))
    inside = (np.asarray(library.options.termination) >= 0.5).astype(float)
    for mdp in (MDP, task):
        for max_steps in (1, 7, 60):
            backward = success_probability(library.options, mdp, max_steps)
            forward = option_outcomes(library.options, mdp, max_steps, np.eye(mdp.num_states))
            expected = np.einsum("kms,ks->km", forward.end, inside)
            assert np.allclose(backward, expected, atol=1e-9), max_steps


def test_extend_initiation_adds_the_competent_states_outside_the_termination_region():
    length = 6
    options, mdp = to_the_end(length), corridor(length)
    success = success_probability(options, mdp, 5)
    extended = extend_initiation(options, mdp, 5, 0.9)
    initiation = np.asarray(extended.initiation[0])
    assert initiation[0]  # the fitted set is kept
    expected = (success[0] >= 0.9) | np.asarray(options.initiation[0])
    expected[-1] = False  # the termination region itself is never added
    assert np.array_equal(initiation, expected)
    assert initiation[3] and not initiation[-1]  # 2 steps to go: 0.99 within 5
    assert np.array_equal(extended.policy, options.policy)
    assert np.array_equal(extended.termination, options.termination)
    with pytest.raises(InputError, match="min_probability"):
        extend_initiation(options, mdp, 5, 0.0)


def test_build_options_with_initiation_reach_only_adds_states_that_work():
    segmentation, trajectories = segmentation_of(PLANS, extra_features=[UNUSED])
    common = dict(trajectory_tasks=["task 1"] * len(PLANS), max_option_steps=60)
    features = jnp.asarray(DOMAIN.features)
    plain = build_options(
        segmentation,
        trajectories,
        MDP,
        features,
        INPUTS,
        OptionsConfig(merge_duplicates=False),
        **common,
    ).library
    reach = build_options(
        segmentation,
        trajectories,
        MDP,
        features,
        INPUTS,
        OptionsConfig(merge_duplicates=False, initiation_reach=0.95),
        **common,
    ).library
    before, after = np.asarray(plain.options.initiation), np.asarray(reach.options.initiation)
    assert np.all(after >= before) and after.sum() > before.sum()
    added = after & ~before
    success = success_probability(reach.options, MDP, 60)
    assert np.all(success[added] >= 0.95)
    # and the options really do stop inside their termination regions from there
    for k in range(reach.num_options):
        states = np.flatnonzero(added[k])
        if states.size:
            outcomes = option_outcomes(reach.options, MDP, 60, state_starts(states, MDP.num_states))
            inside = np.asarray(reach.options.termination[k]) >= 0.5
            assert np.all(outcomes.end[k][:, inside].sum(axis=1) >= 0.95)
    assert reach.settings["options"]["initiation_reach"] == 0.95
    assert reach.settings["max_option_steps"] == 60


@pytest.mark.parametrize("value", [0, 1.5, -0.1, True, "0.9", float("nan")])
def test_initiation_reach_must_be_a_probability(value):
    with pytest.raises(InputError, match="initiation_reach"):
        OptionsConfig(initiation_reach=value)
