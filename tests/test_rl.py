"""Planning, Q-learning and SMDP Q-learning against hand-computed numbers and invariants."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npbrs.envs import HALLWAYS, StateSet, TabularMDP, Task, make_four_rooms, make_mdp
from npbrs.errors import InputError
from npbrs.rl import (
    LearnerConfig,
    Options,
    Trajectories,
    epsilon_greedy,
    hallway_options,
    initial_q,
    rollout,
    steps_to_goal,
    train,
    train_seeds,
    trajectories_from_lists,
    value_iteration,
)


def chain():
    """0 -> 1 -> 2 (terminal) with one action: -1 for a step, +1 for entering state 2."""
    next_states = np.array([[[1]], [[2]], [[2]]])
    rewards = np.array([[[-1.0]], [[1.0]], [[0.0]]])
    return TabularMDP.create(
        next_states, np.ones((3, 1, 1)), rewards, [False, False, True], [1.0, 0.0, 0.0],
        max_steps=10,
    )  # fmt: skip


def chain_option(terminate_at_1: bool) -> Options:
    return Options(
        jnp.array([[True, False, False]]),
        jnp.zeros((1, 3), jnp.int32),
        jnp.array([[0.0, 1.0 if terminate_at_1 else 0.0, 1.0]]),
    )


def test_q_learning_updates_match_hand_computation():
    config = LearnerConfig(discount=0.9, learning_rate=0.5, epsilon=0.0, episodes=2)
    curves = train(
        jax.random.key(0),
        chain(),
        chain_option(False)._replace(initiation=jnp.zeros((1, 3), bool)),
        config,
    )  # option never available: plain Q-learning
    # episode 1: Q0 = 0.5 * (-1 + 0.9 * 0) = -0.5, Q1 = 0.5 * 1 = 0.5
    # episode 2: Q0 = -0.5 + 0.5 * (-1 + 0.9 * 0.5 + 0.5) = -0.525, Q1 = 0.5 + 0.5 * 0.5 = 0.75
    np.testing.assert_allclose(curves.q_values[:, 0], [-0.525, 0.75, 0.0], atol=1e-6)
    np.testing.assert_array_equal(curves.steps, [2, 2])
    np.testing.assert_allclose(curves.returns, [0.0, 0.0])


def test_smdp_update_of_a_two_step_option_matches_hand_computation():
    config = LearnerConfig(discount=0.9, learning_rate=0.5, epsilon=0.0, episodes=2)
    q_start = jnp.array([[-100.0, 0.0], [0.0, 0.0], [0.0, 0.0]])  # forces the option at 0
    curves = train(jax.random.key(0), chain(), chain_option(False), config, q_start)
    # R = -1 + 0.9 * 1 = -0.1 over k = 2 steps into a terminal state: target -0.1
    # episode 1: 0.5 * (-0.1) = -0.05; episode 2: -0.05 + 0.5 * (-0.1 + 0.05) = -0.075
    assert float(curves.q_values[0, 1]) == pytest.approx(-0.075, abs=1e-6)
    assert float(curves.q_values[1, 0]) == 0.0  # never updated: the option ran through state 1
    np.testing.assert_array_equal(curves.steps, [2, 2])
    np.testing.assert_array_equal(curves.decisions, [1, 1])


def test_smdp_update_bootstraps_over_available_decisions_only():
    config = LearnerConfig(discount=0.9, learning_rate=0.5, epsilon=0.0, episodes=1)
    q_start = jnp.array([[-100.0, 0.0], [0.3, 5.0], [0.0, 0.0]])  # Q(1, option) is unavailable
    curves = train(jax.random.key(0), chain(), chain_option(True), config, q_start)
    # option stops at 1 after one step: target = -1 + 0.9 * max(Q(1, primitive)) = -0.73
    assert float(curves.q_values[0, 1]) == pytest.approx(0.5 * -0.73, abs=1e-6)
    # then the primitive at 1: 0.3 + 0.5 * (1 - 0.3) = 0.65
    assert float(curves.q_values[1, 0]) == pytest.approx(0.65, abs=1e-6)
    assert int(curves.decisions[0]) == 2


def test_epsilon_greedy_respects_availability_and_breaks_ties_at_random():
    q_row = jnp.array([1.0, 1.0, 5.0, 1.0])
    available = jnp.array([True, True, False, True])
    keys = jax.random.split(jax.random.key(1), 3000)
    greedy = jax.vmap(lambda k: epsilon_greedy(k, q_row, available, 0.0))(keys)
    explore = jax.vmap(lambda k: epsilon_greedy(k, q_row, available, 1.0))(keys)
    for draws in (np.asarray(greedy), np.asarray(explore)):
        assert not np.any(draws == 2)
        counts = np.bincount(draws, minlength=4)[[0, 1, 3]]
        # each of 3 tied choices ~ Binomial(3000, 1/3): sd 25.8; 6 sd is a 2e-9 false alarm
        assert np.all(np.abs(counts - 1000) < 155)


def four_rooms_goal(cell, max_steps=1000):
    domain = make_four_rooms()
    task = Task("goal", StateSet(None), StateSet(cell), max_steps=max_steps)
    return domain, make_mdp(domain, task)


def test_value_iteration_matches_shortest_paths():
    domain, mdp = four_rooms_goal((11, 11))
    plan = value_iteration(mdp, discount=0.9)
    steps = steps_to_goal(mdp)
    # -1 per step and +1 on arrival: V(s) = -sum_{t<d-1} 0.9^t + 0.9^(d-1) for d = steps
    d = steps[~np.asarray(mdp.terminal)]
    expected = -(1 - 0.9 ** (d - 1)) / 0.1 + 0.9 ** (d - 1)
    np.testing.assert_allclose(
        np.asarray(plan.values)[~np.asarray(mdp.terminal)], expected, rtol=1e-4, atol=1e-4
    )
    assert steps[domain.encode((11, 1))] == 12


def test_smdp_q_learning_with_hallway_options_converges_to_the_optimum():
    domain, mdp = four_rooms_goal(HALLWAYS["right"], max_steps=500)
    plan = value_iteration(mdp, discount=0.9)
    config = LearnerConfig(discount=0.9, learning_rate=1.0, epsilon=0.3, episodes=5000)
    options = hallway_options(domain)
    curves = train(jax.random.key(3), mdp, options, config)
    available = np.concatenate(
        [np.ones((mdp.num_states, 4), bool), np.asarray(options.initiation).T], axis=1
    )
    best = np.where(available, np.asarray(curves.q_values), -np.inf).max(axis=1)
    # deterministic dynamics: with alpha = 1 each update is an exact Bellman backup
    np.testing.assert_allclose(best, np.asarray(plan.values), atol=1e-3)


def test_options_are_never_called_outside_their_initiation_set():
    domain, mdp = four_rooms_goal((11, 11), max_steps=200)
    rng = np.random.default_rng(0)
    initiation = rng.random((5, domain.num_states)) < 0.3
    options = Options(
        jnp.asarray(initiation),
        jnp.asarray(rng.integers(0, 4, (5, domain.num_states)), jnp.int32),
        jnp.ones((5, domain.num_states)),  # every call lasts one step, so every step is a call
    )
    q = initial_q(mdp, 5, 0.0)
    trajectories = rollout(jax.random.key(0), mdp, q, 50, options=options, epsilon=1.0)
    decisions = np.asarray(trajectories.decisions)
    states = np.asarray(trajectories.states)[:, :-1]
    called = decisions >= 4
    assert called.sum() > 500
    assert np.all(initiation[decisions[called] - 4, states[called]])
    # rollouts follow the dynamics
    mask = np.asarray(trajectories.mask)
    nxt = np.asarray(mdp.next_states)[states, np.asarray(trajectories.actions), 0]
    assert np.all((nxt == np.asarray(trajectories.states)[:, 1:])[mask])


def test_hallway_options_reach_their_hallways():
    domain = make_four_rooms()
    options = hallway_options(domain)
    assert options.num_options == 8
    policy = np.asarray(options.policy)
    termination = np.asarray(options.termination)
    for k in range(8):
        for s in np.flatnonzero(np.asarray(options.initiation[k])):
            state = s
            for _ in range(30):
                state = int(domain.next_states[state, policy[k, state], 0])
                if termination[k, state] == 1.0:
                    break
            hallways = {domain.encode(h) for h in HALLWAYS.values()}
            assert state in hallways, (k, domain.decode(s))


def test_vmapped_seeds_are_reproducible_and_distinct():
    _, mdp = four_rooms_goal((11, 11), max_steps=300)
    config = LearnerConfig(episodes=5)
    a = train_seeds([1, 2], mdp, None, config)
    b = train_seeds([1, 2], mdp, None, config)
    np.testing.assert_array_equal(a.steps, b.steps)
    assert not np.array_equal(a.steps[0], a.steps[1])


def test_learner_config_rejects_bad_values():
    with pytest.raises(InputError, match="discount"):
        LearnerConfig(discount=1.0)
    with pytest.raises(InputError, match="episodes"):
        LearnerConfig(episodes=0)
    with pytest.raises(InputError, match="seed"):
        train_seeds([], chain(), None, LearnerConfig())


def test_select_keeps_the_chosen_trajectories_padded_to_the_longest():
    demos = trajectories_from_lists([[0, 1, 2, 3], [4, 5], [6, 7, 8]], [[0, 1, 2], [3], [0, 1]])
    chosen = demos.select([2, 1])
    expected = trajectories_from_lists([[6, 7, 8], [4, 5]], [[0, 1], [3]])
    for name in Trajectories._fields:
        np.testing.assert_array_equal(getattr(chosen, name), getattr(expected, name))
    assert chosen.to_lists()[1]["states"].tolist() == [4, 5]
