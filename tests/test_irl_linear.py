"""Linear IRL (Ng & Russell 2000): a hand-solved LP, optimality of the policy, input errors."""

import numpy as np
import pytest

from npbrs.envs import StateSet, TabularMDP, Task, make_grid_world, make_mdp
from npbrs.errors import InputError
from npbrs.irl import LinearIRLConfig, dense_transitions, l1_penalty_threshold, linear_irl
from npbrs.rl import value_iteration


def chain_mdp() -> TabularMDP:
    """States 0 - 1 - 2 with 2 terminal; action 0 moves left (0 stays put), 1 moves right."""
    next_states = np.array([[0, 1], [0, 2], [2, 2]])[..., None]
    return TabularMDP.create(
        next_states, np.ones((3, 2, 1)), 0.0, [False, False, True], [1.0, 0.0, 0.0]
    )


# By hand, with gamma = 1/2 and pi = right: U = (R0 + R1/2 + R2/4, R1 + R2/2, R2); the
# margins are U1 - U0 = R1/2 + R2/4 - R0 (state 0, "left" stays) and U2 - U0 =
# 3 R2/4 - R1/2 - R0 (state 1, "left" goes to 0). Their sum is -2 R0 + R2, so the program
# maximises -2 R0 + R2 - lambda (|R0| + |R1| + |R2|) with both margins >= 0, |R| <= 1:
#   lambda < 1:      R = (-1, 0, 1), objective 3 - 2 lambda, margins (5/4, 7/4);
#   1 < lambda < 2:  R = (-1, 0, 0), objective 2 - lambda,   margins (1, 1);
#   lambda > 2:      R = 0.
@pytest.mark.parametrize(
    "l1_penalty, rewards, objective, margins",
    [
        (0.5, [-1, 0, 1], 2.0, [1.25, 1.75]),
        (1.5, [-1, 0, 0], 0.5, [1.0, 1.0]),
        (10.0, [0, 0, 0], 0.0, [0.0, 0.0]),
    ],
)
def test_chain_matches_the_hand_solved_program(l1_penalty, rewards, objective, margins):
    config = LinearIRLConfig(discount=0.5, l1_penalty=l1_penalty, max_reward=1.0)
    result = linear_irl(chain_mdp(), np.array([1, 1, 0]), config)
    np.testing.assert_allclose(result.rewards, rewards, atol=1e-9)
    assert result.objective == pytest.approx(objective, abs=1e-9)
    np.testing.assert_allclose(result.margins[:2], margins, atol=1e-9)
    assert result.margins[2] == 0.0  # terminal


def test_threshold_is_where_the_reward_vanishes():
    assert l1_penalty_threshold(chain_mdp(), np.array([1, 1, 0]), 0.5) == pytest.approx(2.0)
    for penalty, nonzero in ((1.99, True), (2.01, False)):
        rewards = linear_irl(
            chain_mdp(), np.array([1, 1, 0]), LinearIRLConfig(0.5, penalty, 1.0)
        ).rewards
        assert bool(np.any(np.abs(rewards) > 1e-9)) is nonzero


def grid_goal():
    domain = make_grid_world()
    mdp = make_mdp(domain, Task("goal", StateSet(None), StateSet((11, 11))))
    goal = domain.encode((11, 11))
    next_states = np.asarray(mdp.next_states)
    rewards = (next_states == goal).astype(np.float32)
    reward_mdp = TabularMDP.create(
        next_states, mdp.next_probs, rewards, mdp.terminal, mdp.start_probs
    )
    return domain, mdp, reward_mdp, goal


def test_recovered_reward_makes_the_policy_optimal():
    domain, mdp, reward_mdp, goal = grid_goal()
    plan = value_iteration(reward_mdp, 0.9)
    policy = np.asarray(plan.policy)
    result = linear_irl(mdp, policy, LinearIRLConfig(discount=0.5, l1_penalty=1.0))
    assert int(np.argmax(result.rewards)) == goal
    next_states = np.asarray(mdp.next_states)
    recovered = TabularMDP.create(
        next_states, mdp.next_probs, result.rewards[next_states], mdp.terminal, mdp.start_probs
    )
    q = np.asarray(value_iteration(recovered, 0.5, tolerance=1e-12).q_values, np.float64)
    live = ~np.asarray(mdp.terminal)
    chosen = q[np.arange(len(policy)), policy]
    assert np.all(chosen[live] >= q.max(axis=1)[live] - 1e-6)


def test_equivalent_actions_recover_the_sparse_true_reward():
    domain, mdp, reward_mdp, goal = grid_goal()
    plan = value_iteration(reward_mdp, 0.9)
    q = np.asarray(plan.q_values)
    ties = q >= q.max(axis=1, keepdims=True) - 1e-6
    policy = np.asarray(plan.policy)
    threshold = l1_penalty_threshold(mdp, policy, 0.5, ties)
    assert threshold > l1_penalty_threshold(mdp, policy, 0.5)  # no invented preferences
    result = linear_irl(mdp, policy, LinearIRLConfig(0.5, 0.9 * threshold, 1.0), ties)
    expected = np.zeros(domain.num_states)
    expected[goal] = 1.0
    np.testing.assert_allclose(result.rewards, expected, atol=1e-7)


def test_dense_transitions_are_stochastic():
    _, mdp, _, _ = grid_goal()
    dense = dense_transitions(mdp)
    assert dense.shape == (4, 121, 121)
    np.testing.assert_allclose(dense.sum(axis=2), 1.0)


@pytest.mark.parametrize(
    "policy, config, equivalent, message",
    [
        (np.array([1, 1]), LinearIRLConfig(), None, "policy must be int"),
        (np.array([1.0, 1.0, 0.0]), LinearIRLConfig(), None, "policy must be int"),
        (np.array([1, 5, 0]), LinearIRLConfig(), None, "policy actions"),
        (np.array([1, 1, 0]), LinearIRLConfig(), np.ones((2, 2), bool), "equivalent_actions"),
    ],
)
def test_bad_inputs_raise(policy, config, equivalent, message):
    with pytest.raises(InputError, match=message):
        linear_irl(chain_mdp(), policy, config, equivalent)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(discount=1.0), "discount"),
        (dict(l1_penalty=-1.0), "l1_penalty"),
        (dict(max_reward=0.0), "max_reward"),
    ],
)
def test_bad_settings_raise(kwargs, message):
    with pytest.raises(InputError, match=message):
        LinearIRLConfig(**kwargs)
