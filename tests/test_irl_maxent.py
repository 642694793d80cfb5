"""Causal MaxEnt IRL: soft VI against enumeration, the gradient against finite differences,
feature-count invariants, batches against single problems, and input errors."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npbrs.envs import StateSet, TabularMDP, Task, make_four_rooms, make_mdp
from npbrs.errors import InputError
from npbrs.irl import (
    MaxEntConfig,
    combine_demonstrations,
    feature_expectations,
    learning_rate,
    log_likelihood,
    log_likelihood_and_gradient,
    maxent_irl,
    maxent_irl_from_counts,
    state_action_counts,
)
from npbrs.rl import (
    SoftVIConfig,
    Trajectories,
    expected_arrival_counts,
    log_policies,
    log_policies_and_values,
    rollout,
    soft_value_iteration,
    trajectories_from_lists,
    value_iteration,
)
from npbrs.rl.soft import fixed_point_tolerance


def diamond_mdp() -> TabularMDP:
    """Deterministic and acyclic: 0 -> {1, 2} -> {3, 4}, 3 -> 4, state 4 terminal.

    Every action sequence ends in 4 within three steps, so (state, action) paths can be
    enumerated.
    """
    next_states = np.array([[1, 2], [3, 4], [4, 3], [4, 4], [4, 4]])[..., None]
    return TabularMDP.create(
        next_states, np.ones_like(next_states, float), 0.0,
        terminal=[False, False, False, False, True], start_probs=[1, 0, 0, 0, 0],
    )  # fmt: skip


def slippery_loop_mdp() -> TabularMDP:
    """Stochastic with cycles: 5 states on a ring, 3 actions (stay, forward, back), 2 branches,
    state 4 terminal."""
    num_states = 5
    next_states = np.zeros((num_states, 3, 2), int)
    next_probs = np.zeros((num_states, 3, 2))
    for s in range(num_states):
        for a, step in enumerate((0, 1, -1)):
            next_states[s, a] = [(s + step) % num_states, (s + 1) % num_states]
            next_probs[s, a] = [0.8, 0.2]
    terminal = np.zeros(num_states, bool)
    terminal[4] = True
    return TabularMDP.create(next_states, next_probs, 0.0, terminal, [0.5, 0.5, 0, 0, 0])


def to_float64(mdp: TabularMDP) -> TabularMDP:
    return jax.tree.map(
        lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x, mdp
    )


def loop_demonstrations() -> Trajectories:
    states = [[0, 1, 2, 3, 4], [1, 1, 2, 3, 4], [2, 3, 2, 3, 4], [0, 4]]
    actions = [[1, 1, 1, 1], [0, 1, 1, 1], [1, 2, 1, 1], [2]]
    return trajectories_from_lists(states, actions)


def test_soft_values_satisfy_the_soft_bellman_equations_exactly():
    with jax.enable_x64(True):
        mdp = to_float64(slippery_loop_mdp())
        rewards = jnp.array([[0.3, -1.0], [-0.2, 0.5], [0.0, 2.0], [1.0, -0.7], [2.0, 1.0]])
        config = SoftVIConfig(discount=0.8, inverse_temperature=1.7, tolerance=1e-14)
        soft = soft_value_iteration(mdp, rewards, config)
        probs = np.asarray(mdp.next_probs)
        nxt = np.asarray(mdp.next_states)
        values = np.asarray(soft.values)
        r = np.asarray(rewards)
        q = np.einsum("sab,sabk->sak", probs, r[nxt] + 0.8 * values[nxt])
        q[4] = 0.0
        v = np.log(np.exp(1.7 * q).sum(axis=1)) / 1.7
        v[4] = 0.0
        np.testing.assert_allclose(soft.q_values, q, atol=1e-12)
        np.testing.assert_allclose(soft.values, v, atol=1e-12)
        np.testing.assert_allclose(soft.log_policy[:4], 1.7 * (q - v[:, None, :])[:4], atol=1e-12)
        np.testing.assert_allclose(np.exp(soft.log_policy).sum(axis=1), 1.0, atol=1e-12)


def enumerate_trajectories(mdp, start):
    """Every (states, actions) path of the deterministic diamond from ``start``."""
    nxt = np.asarray(mdp.next_states)[..., 0]
    terminal = np.asarray(mdp.terminal)
    paths = []
    for actions in itertools.product(range(2), repeat=3):
        states, taken = [start], []
        for a in actions:
            if terminal[states[-1]]:
                break
            taken.append(a)
            states.append(int(nxt[states[-1], a]))
        if terminal[states[-1]] and (states, taken) not in paths:
            paths.append((states, taken))
    return paths


def test_maxent_trajectory_distribution_matches_enumeration():
    """P(path) = prod pi(a|s) = exp(tau [R(path) - V(s0) - (1 - gamma) sum_{t>=1} V(s_t)]),
    which sums to 1 over all paths and tends to exp(tau R(path)) / Z as gamma -> 1."""
    with jax.enable_x64(True):
        mdp = to_float64(diamond_mdp())
        rewards = jnp.array([0.0, 0.4, -0.3, 1.1, 0.7])
        tau = 1.3
        paths = enumerate_trajectories(mdp, 0)
        assert len(paths) == 6  # state 3 has two actions, both into 4
        for discount in (0.6, 1.0 - 1e-10):
            config = SoftVIConfig(discount=discount, inverse_temperature=tau, tolerance=1e-15)
            soft = soft_value_iteration(mdp, rewards, config)
            log_pi, values = np.asarray(soft.log_policy), np.asarray(soft.values)
            path_rewards, probabilities = [], []
            for states, actions in paths:
                log_p = sum(log_pi[s, a] for s, a in zip(states, actions, strict=False))
                total = sum(float(rewards[s]) for s in states[1:])
                closed = tau * (
                    total - values[states[0]] - (1 - discount) * sum(values[s] for s in states[1:])
                )
                np.testing.assert_allclose(log_p, closed, atol=1e-12)
                path_rewards.append(total)
                probabilities.append(np.exp(log_p))
            np.testing.assert_allclose(sum(probabilities), 1.0, atol=1e-12)
        # gamma -> 1: the MaxEnt distribution over paths, exp(tau R) / Z.
        boltzmann = np.exp(tau * np.array(path_rewards))
        np.testing.assert_allclose(probabilities, boltzmann / boltzmann.sum(), atol=1e-8)
        # and V(s0) is the log partition function.
        np.testing.assert_allclose(values[0], np.log(boltzmann.sum()) / tau, atol=1e-8)


def test_gradient_matches_finite_differences_in_float64():
    with jax.enable_x64(True):
        mdp = to_float64(slippery_loop_mdp())
        demos = loop_demonstrations()
        rng = np.random.default_rng(0)
        features = jnp.asarray(rng.normal(size=(5, 3)))
        weights = jnp.asarray(rng.normal(size=(2, 3)) * 0.5)
        step_weights = jnp.asarray(rng.uniform(size=(2, demos.num_trajectories, demos.max_length)))
        counts, _ = state_action_counts(mdp, demos, step_weights)
        config = SoftVIConfig(discount=0.85, inverse_temperature=0.9, tolerance=1e-14)
        ll, grad = log_likelihood_and_gradient(mdp, features, weights, counts, config)
        eps = 1e-6
        numeric = np.zeros((2, 3))
        for k, j in itertools.product(range(2), range(3)):
            step = np.zeros((2, 3))
            step[k, j] = eps
            up = log_likelihood(mdp, features, weights + step, counts, config)[k]
            down = log_likelihood(mdp, features, weights - step, counts, config)[k]
            numeric[k, j] = (up - down) / (2 * eps)
        np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(ll, log_likelihood(mdp, features, weights, counts, config))

        # jax.grad through soft_value_iteration gives the same (implicit-function) gradient.
        def objective(w):
            log_pi = soft_value_iteration(mdp, features @ w.T, config).log_policy
            return jnp.sum(counts * log_pi)

        np.testing.assert_allclose(jax.grad(objective)(weights), grad, rtol=1e-10, atol=1e-10)


def test_feature_counts_sum_to_the_number_of_steps():
    mdp = slippery_loop_mdp()
    demos = loop_demonstrations()
    one_hot = jnp.eye(5)
    counts, num_demos = state_action_counts(mdp, demos)
    assert float(num_demos[0]) == demos.num_trajectories
    assert float(counts.sum()) == float(demos.lengths.sum())  # one count per real step
    config = SoftVIConfig(discount=0.9)
    weights = jnp.array([0.1, -0.2, 0.3, 0.0, 1.0])
    # Feature matching: demonstrated counts sum to the demonstrations' steps, expected
    # counts (undiscounted, from the demonstrations' starts) to the expected number of
    # steps before termination under pi, h = 1 + P_pi h on the non-terminal states.
    demonstrated, expected = feature_expectations(
        mdp, one_hot, weights, counts[..., 0], config, feature_matching=True
    )
    np.testing.assert_allclose(demonstrated.sum(), demos.lengths.sum(), rtol=1e-6)
    log_pi = log_policies(mdp, one_hot, weights, config)
    pi = np.exp(np.asarray(log_pi, np.float64))
    transitions = np.zeros((5, 5))
    for s, a, b in itertools.product(range(4), range(3), range(2)):
        transitions[s, int(mdp.next_states[s, a, b])] += pi[s, a] * float(mdp.next_probs[s, a, b])
    transitions[:, 4] = 0.0
    steps = np.linalg.solve(np.eye(5) - transitions, np.r_[np.ones(4), 0.0])
    starts = np.zeros(5)
    np.add.at(starts, np.asarray(demos.states[:, 0]), 1.0)
    np.testing.assert_allclose(float(expected.sum()), starts @ steps, rtol=1e-4)
    # The same counts from expected_arrival_counts started at the demonstrations' starts.
    arrivals = expected_arrival_counts(mdp, log_pi, jnp.asarray(starts), discount=1.0)
    np.testing.assert_allclose(arrivals, expected, rtol=1e-4, atol=1e-5)


def test_warm_started_tables_equal_cold_ones():
    """log_policies_and_values from nearby weights' values reaches the same fixed point,
    in fewer sweeps (the sampler's warm start): same log-policies and values as a cold
    soft value iteration, to its tolerance."""
    domain = make_four_rooms()
    mdp = make_mdp(domain, Task("g", StateSet(None), StateSet((11, 1))))
    features = jnp.asarray(domain.features)
    config = SoftVIConfig(discount=0.9, tolerance=1e-6)
    weights = jax.random.normal(jax.random.key(0), (3, domain.num_features))
    nearby = weights + 0.05 * jax.random.normal(jax.random.key(1), weights.shape)
    _, start = log_policies_and_values(mdp, features, nearby, config)
    warm_table, warm_values = log_policies_and_values(mdp, features, weights, config, start)
    cold = soft_value_iteration(mdp, features @ weights.T, config)
    # Each solve stops within tol * max(1, |V|) * gamma / (1 - gamma) of the fixed point
    # (tol as the test applies it: float32 cannot reach 1e-6), a difference of two solves
    # doubles that, and log pi = tau (Q - V) doubles it again.
    tolerance = fixed_point_tolerance(config.tolerance)
    bound = 2 * tolerance * max(1.0, float(jnp.max(jnp.abs(cold.values)))) * 9.0
    np.testing.assert_allclose(warm_values, cold.values, rtol=0, atol=bound)
    np.testing.assert_allclose(
        warm_table, log_policies(mdp, features, weights, config), rtol=0, atol=2 * bound
    )
    with pytest.raises(InputError, match="initial_values must have shape"):
        maxent_irl_from_counts(
            mdp,
            features,
            jnp.zeros((mdp.num_states, 4, 3)),
            jnp.ones(3),
            MaxEntConfig(soft_vi=config),
            initial_values=start[:, :2],
        )


def test_batch_gives_the_same_answers_as_one_problem_at_a_time():
    mdp = slippery_loop_mdp()
    features = jnp.asarray(np.random.default_rng(1).normal(size=(5, 2)), jnp.float32)
    sets = [loop_demonstrations(), trajectories_from_lists([[0, 1, 2, 3, 4]], [[1, 1, 1, 1]])]
    config = MaxEntConfig(soft_vi=SoftVIConfig(discount=0.8), max_iterations=300)
    stacked, step_weights = combine_demonstrations(sets)
    batch = maxent_irl(mdp, features, stacked, config, step_weights=step_weights)
    assert batch.weights.shape == (2, 2) and batch.rewards.shape == (2, 5)
    for k, demos in enumerate(sets):
        single = maxent_irl(mdp, features, demos, config)
        assert single.weights.shape == (2,)
        np.testing.assert_allclose(batch.weights[k], single.weights, rtol=1e-4, atol=1e-4)
        assert int(batch.iterations[k]) == int(single.iterations)
        np.testing.assert_allclose(batch.log_likelihood[k], single.log_likelihood, rtol=1e-5)
    # The gradient is tau (demonstrated - expected) feature counts, problem by problem.
    counts, _ = state_action_counts(mdp, stacked, step_weights)
    _, grad = log_likelihood_and_gradient(mdp, features, batch.weights, counts, config.soft_vi)
    demonstrated, expected = feature_expectations(
        mdp, features, batch.weights, counts, config.soft_vi
    )
    np.testing.assert_allclose(demonstrated - expected, grad, rtol=1e-4, atol=1e-4)
    assert log_policies(mdp, features, batch.weights, config.soft_vi).shape == (5, 3, 2)


def test_maxent_recovers_the_goal_and_warm_starts():
    # Four-rooms, 50 demonstrations and the experiment's converged-check settings, so the
    # jit compilations are shared with tests/test_reward_recovery.py.
    from npbrs.experiments.reward_recovery import Config, state_reward_mdp

    domain = make_four_rooms()
    mdp = make_mdp(domain, Task("g", StateSet(None), StateSet((11, 11))))
    goal_reward = (np.arange(domain.num_states) == domain.encode((11, 11))).astype(float)
    plan = value_iteration(
        state_reward_mdp(mdp, goal_reward), 0.9, tolerance=1e-12, max_iterations=20_000
    )
    demos = rollout(jax.random.key(3), mdp, plan.q_values, 50)
    config = Config().maxent_converged()
    fit = maxent_irl(mdp, domain.features, demos, config)
    assert bool(fit.converged) and float(fit.gradient_max_abs) < config.tolerance
    assert domain.decode(int(np.argmax(fit.rewards)))[:2] == (11, 11)
    again = maxent_irl(mdp, domain.features, demos, config, initial_weights=fit.weights)
    # Started at the answer, the fit stops at once: at most one step, because the first fit
    # stopped just below the gradient threshold and the two solve their fixed points from
    # different starts (equal only to the solvers' tolerance).
    assert int(again.iterations) <= 1 and bool(again.converged)
    np.testing.assert_allclose(again.weights, fit.weights, atol=0.05)
    assert float(learning_rate(MaxEntConfig(), 4)) == pytest.approx(0.2 / 5)


def test_feature_matching_fit_matches_feature_counts():
    mdp = slippery_loop_mdp()
    demos = loop_demonstrations()
    features = jnp.asarray(np.random.default_rng(2).normal(size=(5, 2)), jnp.float32)
    config = MaxEntConfig(
        soft_vi=SoftVIConfig(discount=0.8),
        learning_rate=0.1,
        decay_rate=0.0,
        gradient="feature-matching",
        max_iterations=5000,
    )
    fit = maxent_irl(mdp, features, demos, config)
    assert bool(fit.converged)
    counts, _ = state_action_counts(mdp, demos)
    demonstrated, expected = feature_expectations(
        mdp, features, fit.weights, counts[..., 0], config.soft_vi, feature_matching=True
    )
    gap = np.abs(np.asarray(demonstrated - expected)) / demos.num_trajectories
    assert gap.max() < config.tolerance


def test_map_estimate_balances_likelihood_and_prior():
    mdp = slippery_loop_mdp()
    demos = loop_demonstrations()
    features = jnp.eye(5)
    config = MaxEntConfig(
        learning_rate=0.5, decay_rate=0.0, tolerance=1e-4, prior_std=0.7, max_iterations=20_000
    )
    fit = maxent_irl(mdp, features, demos, config)
    assert bool(fit.converged)
    counts, _ = state_action_counts(mdp, demos)
    _, grad = log_likelihood_and_gradient(
        mdp, features, fit.weights, counts[..., 0], config.soft_vi
    )
    posterior_grad = (grad - fit.weights / 0.7**2) / demos.num_trajectories
    assert float(jnp.max(jnp.abs(posterior_grad))) < 1e-4


def test_core_functions_run_under_jit():
    mdp = slippery_loop_mdp()
    counts, _ = state_action_counts(mdp, loop_demonstrations())
    config = SoftVIConfig()

    @jax.jit
    def evaluate(weights):
        return log_likelihood_and_gradient(mdp, jnp.eye(5), weights, counts, config)

    ll, grad = evaluate(jnp.zeros((1, 5)))
    assert ll.shape == (1,) and grad.shape == (1, 5) and bool(jnp.all(jnp.isfinite(grad)))


def test_from_counts_validates_its_normaliser():
    mdp = slippery_loop_mdp()
    counts, _ = state_action_counts(mdp, loop_demonstrations())
    with pytest.raises(InputError, match="num_demonstrations"):
        maxent_irl_from_counts(mdp, jnp.eye(5), counts, [0.0], MaxEntConfig())


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(states=[[0, 9, 4]], actions=[[1, 1]]), "state ids"),
        (dict(states=[[0, 1, 4]], actions=[[1, 7]]), "action ids"),
        (dict(features=np.eye(4)), "features must have shape"),
        (dict(weights=[np.nan, 0, 0, 0, 0]), "finite"),
        (dict(states=[[4, 4]], actions=[[1]]), "terminal state"),
    ],
)
def test_bad_demonstrations_features_and_weights_raise(change, message):
    mdp = slippery_loop_mdp()
    states = change.get("states", [[0, 1, 4]])
    actions = change.get("actions", [[1, 1]])
    features = change.get("features", np.eye(5))
    with pytest.raises(InputError, match=message):
        demos = trajectories_from_lists(states, actions)
        counts, _ = state_action_counts(mdp, demos)
        log_likelihood(
            mdp, features, change.get("weights", np.zeros(5)), counts[..., 0], SoftVIConfig()
        )


def test_empty_demonstrations_and_bad_step_weights_raise():
    mdp = slippery_loop_mdp()
    with pytest.raises(InputError, match="empty"):
        trajectories_from_lists([[0]], [[]])
    empty = Trajectories(
        *(jnp.zeros((1, 2), jnp.int32) for _ in range(2)),
        jnp.zeros((1, 1)),
        jnp.zeros(1, jnp.int32),
        jnp.zeros((1, 1), jnp.int32),
    )
    with pytest.raises(InputError, match="empty"):
        state_action_counts(mdp, empty)
    demos = loop_demonstrations()
    with pytest.raises(InputError, match="step_weights must have shape"):
        state_action_counts(mdp, demos, jnp.ones((2, 3)))
    with pytest.raises(InputError, match="no demonstration steps"):
        state_action_counts(mdp, demos, jnp.zeros((1, demos.num_trajectories, demos.max_length)))
    with pytest.raises(InputError, match="Trajectories"):
        state_action_counts(mdp, [[0, 1]])


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: SoftVIConfig(discount=1.0), "discount"),
        (lambda: SoftVIConfig(discount=-0.1), "discount"),
        (lambda: SoftVIConfig(inverse_temperature=0.0), "inverse_temperature"),
        (lambda: MaxEntConfig(stop_rule="never"), "stop_rule"),
        (lambda: MaxEntConfig(learning_rate=0.0), "learning_rate"),
        (lambda: MaxEntConfig(prior_std=-1.0), "prior_std"),
        (lambda: MaxEntConfig(gradient="approximate"), "gradient"),
    ],
)
def test_bad_settings_raise(make, message):
    with pytest.raises(InputError, match=message):
        make()


def test_rewards_of_the_wrong_shape_raise():
    with pytest.raises(InputError, match="rewards must have shape"):
        soft_value_iteration(slippery_loop_mdp(), jnp.zeros((4, 2)), SoftVIConfig())


# --------------------------------------------------------------------------------------------
# The occupancy loop's numerics: blocked sweeps, the guarded BiCGSTAB, trimmed padding.


@pytest.mark.slow  # ~16 s, mostly compiling both loops; the ring-MDP tests cover the path
def test_blocked_feature_matching_fit_matches_the_plain_loop(monkeypatch):
    """Grid-world from w = 0, where the soft policy avoids the goal (terminal states are worth
    0, so the first undiscounted occupancy runs to the loop's cap): the blocked loop gives
    the plain loop's fit."""
    from npbrs.envs import make_grid_world
    from npbrs.experiments.reward_recovery import state_reward_mdp
    from npbrs.irl import maxent
    from npbrs.rl import soft

    domain = make_grid_world()
    mdp = make_mdp(domain, Task("g", StateSet(None), StateSet((11, 11))))
    goal_reward = (np.arange(domain.num_states) == domain.encode((11, 11))).astype(float)
    plan = value_iteration(state_reward_mdp(mdp, goal_reward), 0.9, tolerance=1e-12)
    demos = rollout(jax.random.key(1), mdp, plan.q_values, 50)
    config = MaxEntConfig(soft_vi=SoftVIConfig(discount=0.9, tolerance=1e-5),
                          stop_rule="step", gradient="feature-matching")  # fmt: skip
    counts, num_demos = state_action_counts(mdp, demos)
    features = jnp.asarray(domain.features)
    args = (mdp, features, counts, num_demos, jnp.zeros((1, domain.num_features)), None)
    blocked = maxent.maxent_irl_from_counts(*args[:4], config)
    monkeypatch.setattr(soft, "_BLOCKED_MAX_STATES", 0)
    plain = jax.jit(maxent._fit.__wrapped__, static_argnames=("config",))(*args, config)
    assert int(blocked.iterations[0]) == int(plain.iterations[0]) > 1
    scale = float(jnp.max(jnp.abs(plain.weights)))
    assert scale > 1.0  # the first step is large: the occupancy ran to its cap
    np.testing.assert_allclose(blocked.weights, plain.weights, atol=1e-5 * scale)
    np.testing.assert_allclose(blocked.log_likelihood, plain.log_likelihood, rtol=1e-5)


def test_counts_ignore_padding_beyond_the_longest_trajectory():
    mdp = slippery_loop_mdp()
    demos = loop_demonstrations()
    extra = 100  # pad far past the longest trajectory (as rollouts do)
    padded = Trajectories(
        states=jnp.pad(demos.states, ((0, 0), (0, extra)), mode="edge"),
        actions=jnp.pad(demos.actions, ((0, 0), (0, extra))),
        rewards=jnp.pad(demos.rewards, ((0, 0), (0, extra))),
        lengths=demos.lengths,
        decisions=jnp.pad(demos.decisions, ((0, 0), (0, extra)), constant_values=-1),
    )
    weights = np.random.default_rng(3).uniform(size=(2, demos.num_trajectories, demos.max_length))
    padded_weights = np.pad(weights, ((0, 0), (0, 0), (0, extra)), constant_values=0.7)
    for step_weights, padded_step_weights in ((None, None), (weights, padded_weights)):
        counts, num_demos = state_action_counts(mdp, demos, step_weights)
        padded_counts, padded_num_demos = state_action_counts(mdp, padded, padded_step_weights)
        np.testing.assert_array_equal(counts, padded_counts)
        np.testing.assert_array_equal(num_demos, padded_num_demos)
