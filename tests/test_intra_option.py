"""Intra-option Q-learning (``LearnerConfig(learner="intra-option")``) against hand-computed
updates and a step-by-step NumPy reference that consumes the engine's random numbers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npbrs.envs import StateSet, TabularMDP, Task, make_four_rooms, make_mdp
from npbrs.errors import InputError
from npbrs.rl import LearnerConfig, Options, hallway_options, train, train_seeds
from npbrs.rl.learning import _BLOCK, intra_option_update


def two_actions_chain(start: int) -> TabularMDP:
    """States 0, 1, 2 (terminal); action 0 moves right, action 1 stays. -1 a step, +1 on 2.

    ``max_steps=1``: an episode is one primitive step, so one update.
    """
    next_states = np.array([[[1], [0]], [[2], [1]], [[2], [2]]])
    rewards = np.array([[[-1.0], [-1.0]], [[1.0], [-1.0]], [[0.0], [0.0]]])
    start_probs = np.eye(3)[start]
    return TabularMDP.create(
        next_states, np.ones((3, 2, 1)), rewards, [False, False, True], start_probs, max_steps=1
    )


#: o0: takes 0 at state 0, starts at 0 only, beta(1) = 0.25.
#: o1: takes 1 at state 0 (inconsistent with action 0 there).
#: o2: takes 0 at 0 but neither starts (not in I) nor continues (beta = 1) there.
#: o3: takes 0 at 0, not in I at 0 but continues there (beta(0) = 0.5), beta(1) = 1.
CHAIN_OPTIONS = Options(
    jnp.array([[True, False, False], [True, True, False], [False, True, False],
               [False, True, False]]),
    jnp.array([[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 0]], jnp.int32),
    jnp.array([[0.0, 0.25, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.5, 1.0, 1.0]]),
)  # fmt: skip


def chain_q_start():
    # columns: a0, a1, o0, o1, o2, o3. At 0 the greedy decision is a0 (o2, o3 unavailable).
    return jnp.array([
        [0.0, -5.0, -3.0, -4.0, -2.0, -6.0],
        [2.0, -1.0, 1.0, 0.5, 3.0, 0.0],  # available at 1: a0, a1, o1, o2, o3; max 3.0
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ])  # fmt: skip


CHAIN_CONFIG = LearnerConfig(
    discount=0.9, learning_rate=0.5, epsilon=0.0, episodes=1, learner="intra-option"
)


def test_one_intra_option_step_matches_hand_computation():
    q0 = chain_q_start()
    curves = train(jax.random.key(0), two_actions_chain(0), CHAIN_OPTIONS, CHAIN_CONFIG, q0)
    assert int(curves.steps[0]) == 1 and int(curves.decisions[0]) == 1
    expected = np.array(q0)
    # step (0, a0, -1, 1), truncated (not terminal): bootstrap from Q(1, .); max avail = 3.0
    expected[0, 0] = 0.0 + 0.5 * (-1 + 0.9 * 3.0 - 0.0)  # 0.85
    # o0: U = 0.75 * Q(1, o0) + 0.25 * 3.0 = 1.5, target -1 + 0.9 * 1.5 = 0.35
    expected[0, 2] = -3.0 + 0.5 * (0.35 + 3.0)  # -1.325
    # o3 continues at 0 (beta 0.5 < 1): U = beta(1) * 3.0 = 3.0, target 1.7
    expected[0, 5] = -6.0 + 0.5 * (1.7 + 6.0)  # -2.15
    # o1 (other action) and o2 (cannot be at 0) are untouched; nothing else moves
    np.testing.assert_allclose(curves.q_values, expected, atol=1e-6)


def test_intra_option_update_into_a_terminal_state_drops_the_bootstrap():
    q0 = chain_q_start()
    curves = train(jax.random.key(0), two_actions_chain(1), CHAIN_OPTIONS, CHAIN_CONFIG, q0)
    # at 1 the greedy decision is o2 (3.0); it takes action 0 into the terminal state 2
    assert int(curves.steps[0]) == 1
    expected = np.array(q0)
    expected[1, 0] = 2.0 + 0.5 * (1.0 - 2.0)  # the primitive a0, target r = +1
    # consistent at 1 with action 0: o2 (in I) and o3 (in I); o0 takes 0 at 1 too and
    # continues there (beta(1) = 0.25 < 1); o1 takes 0 at 1 and is in I
    for column in (2, 3, 4, 5):
        expected[1, column] = float(q0[1, column]) + 0.5 * (1.0 - float(q0[1, column]))
    np.testing.assert_allclose(curves.q_values, expected, atol=1e-6)


def test_the_smdp_learner_updates_only_the_executed_decision_on_the_same_step():
    config = LearnerConfig(discount=0.9, learning_rate=0.5, epsilon=0.0, episodes=1)
    q0 = chain_q_start()
    curves = train(jax.random.key(0), two_actions_chain(0), CHAIN_OPTIONS, config, q0)
    expected = np.array(q0)
    expected[0, 0] = 0.85
    np.testing.assert_allclose(curves.q_values, expected, atol=1e-6)


def test_intra_option_update_function_matches_the_engine_gate():
    q0 = chain_q_start()
    available = jnp.concatenate([jnp.ones((3, 2), bool), CHAIN_OPTIONS.initiation.T], axis=1)
    q = intra_option_update(
        q0, 0, 0, -1.0, 1, False, CHAIN_OPTIONS, available, 0.9, 0.5, learn=jnp.bool_(False)
    )
    np.testing.assert_array_equal(q, q0)


def four_rooms(goal=(9, 9), max_steps=300):
    domain = make_four_rooms()
    task = Task("goal", StateSet(None), StateSet(goal), max_steps=max_steps)
    return domain, make_mdp(domain, task)


def test_without_options_intra_option_learning_is_exactly_q_learning():
    _, mdp = four_rooms()
    smdp = LearnerConfig(episodes=15, learning_rate=0.5)
    intra = LearnerConfig(episodes=15, learning_rate=0.5, learner="intra-option")
    a = train_seeds([0, 1], mdp, None, smdp)
    b = train_seeds([0, 1], mdp, None, intra)
    for field in a._fields:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)


def test_smdp_is_the_default_learner():
    # equal settings hash alike, so `train` runs the very same compiled program: the SMDP
    # path is the engine's old one (the step-by-step reference below checks its updates)
    assert LearnerConfig().learner == "smdp"
    assert LearnerConfig(learner="smdp") == LearnerConfig()
    assert hash(LearnerConfig(learner="smdp")) == hash(LearnerConfig())


def reference_train(key, mdp, options, config):
    """The engine re-written as a plain per-step NumPy loop (deterministic dynamics only),
    drawing the same random numbers in the same order: the SMDP and intra-option updates
    exactly as the module docstring states them."""
    num_actions = mdp.num_actions
    num_options = options.num_options
    next_states = np.asarray(mdp.next_states)[:, :, 0]
    rewards = np.asarray(mdp.rewards)[:, :, 0]
    terminal = np.asarray(mdp.terminal)
    initiation = np.asarray(options.initiation)
    policy = np.asarray(options.policy)
    beta = np.asarray(options.termination, np.float32)
    available = np.concatenate([np.ones((mdp.num_states, num_actions), bool), initiation.T], 1)
    gamma, alpha = np.float32(config.discount), np.float32(config.learning_rate)
    # gamma^k exactly as the engine computes it
    powers = np.asarray(
        jax.jit(lambda k: config.discount**k)(
            jnp.arange(config.max_option_steps + 1, dtype=jnp.int32)
        )
    )
    q = np.where(terminal[:, None], 0.0, config.q_init).astype(np.float32)
    q = np.broadcast_to(q, (mdp.num_states, num_actions + num_options)).copy()
    start_cdf = np.cumsum(np.asarray(mdp.start_probs))

    def start(u):
        return min(int(np.searchsorted(start_cdf, u * start_cdf[-1])), len(start_cdf) - 1)

    def best(s):
        return np.max(np.where(available[s], q[s], -np.inf)).astype(np.float32)

    key, key_first = jax.random.split(key)
    state = start(float(jax.random.uniform(key_first)))
    steps, t, running, episode = [], 0, False, 0
    decision = origin = duration = 0
    reward_sum = np.float32(0)
    while episode < config.episodes:
        key, key_block = jax.random.split(key)
        block = np.asarray(jax.random.uniform(key_block, (_BLOCK, 4 + q.shape[1])))
        for u in block:
            if episode == config.episodes:
                break
            if not running:
                masked = np.where(available[state], q[state], -np.inf)
                ties = available[state] & (masked >= masked.max())
                if u[0] < config.epsilon:
                    decision = int(np.argmax(np.where(available[state], u[4:], -1.0)))
                else:
                    decision = int(np.argmax(np.where(ties, u[4:], -1.0)))
                origin, reward_sum, duration = state, np.float32(0), 0
            is_option = decision >= num_actions
            action = int(policy[decision - num_actions, state]) if is_option else decision
            nxt, r = int(next_states[state, action]), np.float32(rewards[state, action])
            reward_sum = np.float32(reward_sum + powers[duration] * r)
            duration += 1
            t += 1
            over = bool(terminal[nxt]) or t >= mdp.max_steps
            ends = (
                not is_option
                or over
                or u[2] < beta[decision - num_actions, nxt]
                or duration >= config.max_option_steps
            )
            if config.learner == "smdp":
                if ends:
                    target = reward_sum + (0 if terminal[nxt] else powers[duration] * best(nxt))
                    q[origin, decision] += alpha * (np.float32(target) - q[origin, decision])
            else:
                value = best(nxt)
                targets = np.empty(q.shape[1], np.float32)
                targets[:num_actions] = r + (0 if terminal[nxt] else gamma * value)
                b = beta[:, nxt]
                cont = (np.float32(1) - b) * q[nxt, num_actions:] + b * value
                targets[num_actions:] = r + (0 if terminal[nxt] else gamma * cont)
                update = np.zeros(q.shape[1], bool)
                update[action] = True
                update[num_actions:] = (policy[:, state] == action) & (
                    initiation[:, state] | (beta[:, state] < 1)
                )
                old = q[state].copy()
                q[state] = np.where(update, old + alpha * (targets - old), old)
            running, state = not ends, nxt
            if over:
                steps.append(t)
                episode += 1
                t, running = 0, False
                state = start(float(u[3]))
    return q, np.array(steps)


@pytest.mark.parametrize("learner", ["intra-option", "smdp"])
def test_engine_matches_a_step_by_step_reference_with_hallway_options(learner):
    domain, mdp = four_rooms(max_steps=200)
    options = hallway_options(domain)
    # gamma = alpha = 0.5: every product is an exact power-of-two scaling, so the float32
    # results cannot depend on whether XLA fuses a multiply-add into an FMA (it does on the
    # CPU, e.g. z + 0.9 * y), and the reference can be compared bit for bit.
    config = LearnerConfig(
        discount=0.5, learning_rate=0.5, epsilon=0.2, episodes=30, q_init=-2.0, learner=learner
    )
    key = jax.random.key(7)
    curves = train(key, mdp, options, config)
    q, steps = reference_train(key, mdp, options, config)
    np.testing.assert_array_equal(curves.steps, steps)
    np.testing.assert_array_equal(curves.q_values, q)
    # many steps, and options ran (an option call covers several steps with one decision)
    assert steps.sum() > 300
    assert np.sum(np.asarray(curves.decisions) < steps) >= 5


def test_intra_option_learning_with_hallway_options_converges_to_the_optimum():
    from npbrs.rl import value_iteration

    domain, mdp = four_rooms(goal=(7, 9), max_steps=300)
    options = hallway_options(domain)
    config = LearnerConfig(
        discount=0.9, learning_rate=1.0, epsilon=0.3, episodes=1500, learner="intra-option"
    )
    curves = train(jax.random.key(3), mdp, options, config)
    available = np.concatenate(
        [np.ones((mdp.num_states, 4), bool), np.asarray(options.initiation).T], axis=1
    )
    best = np.where(available, np.asarray(curves.q_values), -np.inf).max(axis=1)
    plan = value_iteration(mdp, discount=0.9)
    np.testing.assert_allclose(best, np.asarray(plan.values), atol=1e-3)


def test_learner_config_names_the_valid_learners():
    with pytest.raises(InputError, match="one of smdp, intra-option"):
        LearnerConfig(learner="intra_option")
    with pytest.raises(InputError, match="q_init"):
        LearnerConfig(q_init=float("nan"))
