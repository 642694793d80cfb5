"""Causal maximum-entropy IRL (Ziebart et al. 2008; Ziebart 2010) for batches of rewards.

**Model.** A reward over states, R(s) = w . phi(s) with phi = ``features`` float[S, d], is
collected on arrival, and the demonstrator acts by the soft policy of R,
log pi_w = tau (Q - V), from soft value iteration with discount gamma and inverse
temperature tau (`npbrs.rl.soft`, which states the model and its numerics).

**Likelihood.** Demonstrations enter only through their (state, action) counts n[s, a]
(`npbrs.irl.counts`):

    L(w) = sum_{s,a} n[s, a] log pi_w(a | s).

**Gradient.** The exact gradient of L comes from implicit differentiation of the soft-VI
fixed point (the `jax.custom_vjp` of `npbrs.rl.soft.soft_value_iteration`):

    dL/dR(x) = tau [ sum_{s,a} n[s,a] P(x | s,a)  -  sum_s D(s) sum_a pi(a|s) P(x | s,a) ],
    D = c + gamma P_pi^T D (restricted to non-terminal states),  c = rho - gamma nu,

with rho[s] = sum_a n[s, a] the visits and nu[s'] = sum_{s,a} n[s,a] P(s'|s,a) the expected
arrivals. The first term is the demonstrations' (arrival) feature counts; the second is the
expected feature counts under pi started from the signed source c. For whole trajectories
and gamma -> 1, c telescopes to the start-state counts and this is the familiar "demo counts
minus expected counts from the demonstrations' start states"; for gamma < 1 it is the exact
correction. ``dL/dw = phi^T dL/dR``.

**Fitting.** Gradient ascent on (L(w) + log N(w; 0, sigma^2 I)) / n_demos (the prior is
optional: with it the result is the MAP), with learning rate ``lr_k = lr0 / (1 + decay k)``
(what the irl-maxent package, whose settings the dissertation quotes, calls "linear decay":
the denominator grows linearly), stopped when the gradient's max-abs is below delta (or,
``stop_rule="step"``, when the step's max-abs is, as irl-maxent does). Dividing by the
number of demonstrations makes lr0 and delta mean the same at any data size (they are
per-demonstration feature-count differences, as in irl-maxent). Inside the fit both fixed
points are warm-started from the previous step. ``gradient="feature-matching"`` replaces
the exact gradient by Ziebart's feature-matching one (expected counts undiscounted, from the
start states), the algorithm of irl-maxent's ``irl_causal``.

Caveat: with one-hot features and deterministic demonstrations the likelihood's supremum
is at infinity (cells the demonstrations never enter want R -> -inf), and under
lr0 / (1 + k) the weights move at most about lr0 ln k, so the gradient rule may never fire
before ``max_iterations``; use ``decay_rate=0``, a prior, or the step rule.

**Defaults.** ``discount=0.9`` and ``inverse_temperature=1``: the discount of the
dissertation's other experiments; tau = 1 is Ziebart's soft-max (rewards are then in units of
log-odds of actions, so a reward learned from demonstrations is directly a log-policy
model, which is what NPBRS needs). See `npbrs.experiments.reward_recovery` for how these
behave on experiment 4.2.

**Layout.** Batches are batch-last, as in `npbrs.rl.soft`: counts float[S, A, K] for K
problems with weights float[K, d]. Every function here is pure and jit-able; value checks
on inputs are skipped when the inputs are tracers.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.irl.counts import check_counts, state_action_counts
from npbrs.rl.checks import check_features, check_mdp, check_weights, is_concrete
from npbrs.rl.soft import (
    OccupancySettings,
    SoftVIConfig,
    arrival_mass,
    soft_policy,
    soft_values,
    solve_occupancy,
    solve_soft_bellman,
)
from npbrs.rl.trajectories import Trajectories

__all__ = [
    "MaxEntConfig",
    "MaxEntResult",
    "log_likelihood",
    "log_likelihood_and_gradient",
    "feature_expectations",
    "learning_rate",
    "maxent_irl",
    "maxent_irl_from_counts",
    "maxent_steps",
    "MaxEntSteps",
]

STOP_RULES = ("gradient", "step")
GRADIENTS = ("exact", "feature-matching")


@dataclass(frozen=True)
class MaxEntConfig:
    """MaxEnt IRL settings (hashable, static under ``jit``); defaults are the seed's.

    Attributes:
        soft_vi: the soft value iteration (discount, inverse temperature, tolerances).
        learning_rate: lr0, the first step size (0.2 in the dissertation).
        decay_rate: lr_k = lr0 / (1 + decay_rate * k); 0 keeps it constant.
        tolerance: delta (0.01 in the dissertation), see ``stop_rule``.
        stop_rule: ``"gradient"``: stop when max |gradient| < delta (the gradient of the
            per-demonstration objective); ``"step"``: stop when max |w_new - w| < delta, the
            rule of the irl-maxent package.
        max_iterations: cap on gradient steps per problem.
        prior_std: sigma of a N(0, sigma^2 I) prior on w (MAP), or ``None`` for maximum
            likelihood.
        gradient: ``"exact"``: the gradient of the discounted likelihood (see the module
            docstring); ``"feature-matching"``: Ziebart's, demonstrated minus expected
            feature counts with the expected counts *undiscounted*, from the
            demonstrations' start states until termination (the algorithm of irl-maxent's
            ``irl_causal``; the exact gradient in the limit gamma -> 1). It needs every
            state to reach a terminal state under a soft policy.
    """

    soft_vi: SoftVIConfig = SoftVIConfig()
    learning_rate: float = 0.2
    decay_rate: float = 1.0
    tolerance: float = 0.01
    stop_rule: str = "gradient"
    max_iterations: int = 5000
    prior_std: float | None = None
    gradient: str = "exact"

    def __post_init__(self):
        if not isinstance(self.soft_vi, SoftVIConfig):
            raise InputError(f"soft_vi must be a SoftVIConfig, got {type(self.soft_vi).__name__}")
        if not float(self.learning_rate) > 0.0:
            raise InputError(f"learning_rate must be positive, got {self.learning_rate}")
        if not float(self.decay_rate) >= 0.0:
            raise InputError(f"decay_rate must be non-negative, got {self.decay_rate}")
        if not float(self.tolerance) > 0.0:
            raise InputError(f"tolerance must be positive, got {self.tolerance}")
        if self.stop_rule not in STOP_RULES:
            raise InputError(
                f"stop_rule must be one of {', '.join(STOP_RULES)}, got {self.stop_rule!r}"
            )
        if int(self.max_iterations) < 1:
            raise InputError(f"max_iterations must be positive, got {self.max_iterations}")
        if self.prior_std is not None and not float(self.prior_std) > 0.0:
            raise InputError(f"prior_std must be positive or None, got {self.prior_std}")
        if self.gradient not in GRADIENTS:
            raise InputError(
                f"gradient must be one of {', '.join(GRADIENTS)}, got {self.gradient!r}"
            )


class MaxEntResult(NamedTuple):
    """Fitted MaxEnt IRL problems (leading axis K; absent for a single problem).

    Attributes:
        weights: float[K, d], the fitted w.
        rewards: float[K, S], R = phi w.
        log_likelihood: float[K], L(w) of each problem's demonstrations (without the prior).
        gradient_max_abs: float[K], max |gradient| of the per-demonstration objective at the
            returned weights' last step.
        iterations: int[K], gradient steps taken.
        converged: bool[K], whether the stop rule fired before ``max_iterations``.
    """

    weights: jax.Array
    rewards: jax.Array
    log_likelihood: jax.Array
    gradient_max_abs: jax.Array
    iterations: jax.Array
    converged: jax.Array


# --------------------------------------------------------------------------------------------
# Likelihood, gradient, feature expectations.


def _log_likelihoods(mdp, features, weights, counts, config: SoftVIConfig):
    rewards = features @ weights.T  # [S, K]
    soft = soft_values(mdp, rewards, config)
    return jnp.sum(counts * soft.log_policy, axis=(0, 1))


@partial(jax.jit, static_argnames=("config",))
def _log_likelihood_jit(mdp, features, weights, counts, config):
    return _log_likelihoods(mdp, features, weights, counts, config)


def _value_and_grad(mdp, features, weights, counts, config: SoftVIConfig):
    # The K problems are independent, so the gradient of the sum is the stack of gradients.
    def total(w):
        ll = _log_likelihoods(mdp, features, w, counts, config)
        return jnp.sum(ll), ll

    (_, ll), grad = jax.value_and_grad(total, has_aux=True)(weights)
    return ll, grad


_value_and_grad_jit = jax.jit(_value_and_grad, static_argnames=("config",))


def _prepare(mdp, features, weights, counts):
    check_mdp(mdp)
    features = check_features(mdp, features)
    single = np.ndim(weights) == 1
    weights = check_weights(weights, features.shape[1])
    if single and np.ndim(counts) == 2:
        counts = jnp.asarray(counts)[..., None]
    counts = check_counts(mdp, counts)
    if counts.shape[2] != weights.shape[0]:
        raise InputError(
            f"counts has {counts.shape[2]} problems but weights has {weights.shape[0]}"
        )
    return features, weights, counts, single


def log_likelihood(
    mdp: TabularMDP,
    features: ArrayLike,
    weights: ArrayLike,
    counts: ArrayLike,
    config: SoftVIConfig,
) -> jax.Array:
    """L(w_k) = sum_{s,a} counts[s, a, k] log pi_{w_k}(a | s) for each problem k.

    Args:
        mdp: dynamics and terminal set.
        features: float[S, d], phi.
        weights: float[K, d] (or float[d] for one problem).
        counts: float[S, A, K] from `state_action_counts` (float[S, A] with float[d]
            weights).
        config: soft value iteration settings.

    Returns:
        float[K] (a scalar for float[d] weights).
    """
    features, weights, counts, single = _prepare(mdp, features, weights, counts)
    ll = _log_likelihood_jit(mdp, features, weights, counts, config)
    return ll[0] if single else ll


def log_likelihood_and_gradient(
    mdp: TabularMDP,
    features: ArrayLike,
    weights: ArrayLike,
    counts: ArrayLike,
    config: SoftVIConfig,
) -> tuple[jax.Array, jax.Array]:
    """L(w_k) and dL/dw_k for each problem: (float[K], float[K, d]); unbatched for float[d].

    ``features`` float[S, d], ``weights`` float[K, d] (or float[d]), ``counts`` float[S, A, K]
    (or float[S, A]), as in `log_likelihood`.
    """
    features, weights, counts, single = _prepare(mdp, features, weights, counts)
    ll, grad = _value_and_grad_jit(mdp, features, weights, counts, config)
    return (ll[0], grad[0]) if single else (ll, grad)


def feature_expectations(
    mdp: TabularMDP,
    features: ArrayLike,
    weights: ArrayLike,
    counts: ArrayLike,
    config: SoftVIConfig,
    feature_matching: bool = False,
) -> tuple[jax.Array, jax.Array]:
    """The two halves of the causal MaxEnt gradient, dL/dw = tau (demonstrated - expected).

    With ``feature_matching=True`` the expected counts are undiscounted, from the start
    states (Ziebart's feature-matching gradient, see `MaxEntConfig.gradient`). ``features``
    float[S, d], ``weights`` float[K, d] (or float[d]), ``counts`` float[S, A, K] (or
    float[S, A]).

    Returns:
        (demonstrated float[K, d], expected float[K, d]): the demonstrations' expected
        arrival feature counts sum_{s,a} n[s,a] E[phi(s') | s, a], and the expected feature
        counts under pi_w from the signed source c = rho - gamma nu (see the module
        docstring), which for whole trajectories and gamma -> 1 is the start-state counts.
        Unbatched for float[d] weights.
    """
    features, weights, counts, single = _prepare(mdp, features, weights, counts)
    demonstrated, expected = _feature_expectations_jit(
        mdp, features, weights, counts, config, bool(feature_matching)
    )
    return (demonstrated[0], expected[0]) if single else (demonstrated, expected)


@partial(jax.jit, static_argnames=("config", "feature_matching"))
def _feature_expectations_jit(mdp, features, weights, counts, config, feature_matching):
    soft = soft_values(mdp, features @ weights.T, config)
    pi = soft_policy(mdp, soft.q_values, soft.values, config.inverse_temperature)
    arrivals = arrival_mass(mdp, counts)  # nu, [S, K]
    visits = jnp.sum(counts, axis=1)  # rho, [S, K]
    discount = 1.0 if feature_matching else config.discount
    loop = OccupancySettings(discount, config.tolerance, config.max_iterations)
    occupancy = solve_occupancy(loop, mdp, pi, visits - discount * arrivals)
    expected = arrival_mass(mdp, pi * occupancy[:, None, :])
    return (features.T @ arrivals).T, (features.T @ expected).T


# --------------------------------------------------------------------------------------------
# Fitting.


def learning_rate(config: MaxEntConfig, step: ArrayLike) -> float | jax.Array:
    """lr_k = lr0 / (1 + decay_rate * k) for step k = 0, 1, ... (irl-maxent's linear decay)."""
    return config.learning_rate / (1.0 + config.decay_rate * step)


class _FitState(NamedTuple):
    weights: jax.Array  # [K, d]
    values: jax.Array  # [S, K], soft values of the last weights (warm start)
    occupancy: jax.Array  # [S, K], the gradient's occupancy (warm start)
    log_likelihood: jax.Array  # [K]
    gradient_max_abs: jax.Array  # [K]
    iterations: jax.Array  # [K]
    converged: jax.Array  # [K]
    sweep: jax.Array  # scalar


@partial(jax.jit, static_argnames=("config",))
def _fit(
    mdp, features, counts, num_demonstrations, initial_weights, initial_values, config: MaxEntConfig
):
    soft = config.soft_vi
    tau = soft.inverse_temperature
    # The fit runs in the widest dtype of its inputs (all float32 unless some were made
    # float64 under x64), so that no step turns a float32 carry into a float64 one.
    dtype = jnp.result_type(initial_weights, features, counts, num_demonstrations, mdp.next_probs)
    initial_weights = initial_weights.astype(dtype)
    scale = 1.0 / num_demonstrations[:, None]  # per-demonstration objective
    # The gradient's data terms (see the module docstring) do not change with w.
    demonstrated = arrival_mass(mdp, counts)  # nu
    # Exact: c = rho - gamma nu, occupancy discounted by gamma. Feature matching: the same
    # with gamma = 1 in this pass only, where c telescopes to the start states.
    occupancy_discount = soft.discount if config.gradient == "exact" else 1.0
    loop = OccupancySettings(occupancy_discount, soft.tolerance, soft.max_iterations)
    source = jnp.sum(counts, axis=1) - occupancy_discount * demonstrated

    def objective_gradient(weights, values, occupancy):
        # The custom VJP's gradient written out, with both fixed points warm-started from
        # the previous step's (a small step barely moves them).
        rewards = features @ weights.T
        q, v = solve_soft_bellman(soft, mdp, rewards, values)
        ll = jnp.sum(counts * tau * (q - v[:, None, :]), axis=(0, 1))
        pi = soft_policy(mdp, q, v, tau)
        occupancy = solve_occupancy(loop, mdp, pi, source, occupancy)
        reward_grad = tau * (demonstrated - arrival_mass(mdp, pi * occupancy[:, None, :]))
        grad = (features.T @ reward_grad).T
        if config.prior_std is not None:
            grad = grad - weights / config.prior_std**2
        return ll, grad * scale, v, occupancy

    def body(state: _FitState) -> _FitState:
        ll, grad, values, occupancy = objective_gradient(
            state.weights, state.values, state.occupancy
        )
        grad_max = jnp.max(jnp.abs(grad), axis=1)
        active = ~state.converged
        step = learning_rate(config, state.iterations.astype(grad.dtype))[:, None] * grad
        if config.stop_rule == "gradient":
            stops = grad_max < config.tolerance
            moves = active & ~stops
        else:  # "step": take the step, then stop if it was small
            stops = jnp.max(jnp.abs(step), axis=1) < config.tolerance
            moves = active
        weights = jnp.where(moves[:, None], state.weights + step, state.weights)
        return _FitState(
            weights=weights,
            values=values,
            occupancy=occupancy,
            log_likelihood=jnp.where(active, ll, state.log_likelihood),
            gradient_max_abs=jnp.where(active, grad_max, state.gradient_max_abs),
            iterations=state.iterations + moves.astype(state.iterations.dtype),
            converged=state.converged | (active & stops),
            sweep=state.sweep + 1,
        )

    def cond(state: _FitState):
        return jnp.any(~state.converged) & (state.sweep < config.max_iterations)

    num_problems = initial_weights.shape[0]
    start = _FitState(
        weights=initial_weights,
        values=(
            jnp.zeros((mdp.num_states, num_problems), dtype)
            if initial_values is None
            else initial_values.astype(dtype)
        ),
        occupancy=jnp.where(mdp.terminal[:, None], 0.0, source).astype(dtype),
        log_likelihood=jnp.zeros(num_problems, dtype),
        gradient_max_abs=jnp.full(num_problems, jnp.inf, dtype),
        iterations=jnp.zeros(num_problems, jnp.int32),
        converged=jnp.zeros(num_problems, bool),
        sweep=jnp.int32(0),
    )
    state = jax.lax.while_loop(cond, body, start)
    # The likelihood at the weights actually returned.
    q, v = solve_soft_bellman(soft, mdp, features @ state.weights.T, state.values)
    final_ll = jnp.sum(counts * tau * (q - v[:, None, :]), axis=(0, 1))
    return MaxEntResult(
        weights=state.weights,
        rewards=(features @ state.weights.T).T,
        log_likelihood=final_ll,
        gradient_max_abs=state.gradient_max_abs,
        iterations=state.iterations,
        converged=state.converged,
    )


class MaxEntSteps(NamedTuple):
    """The result of `maxent_steps` (batch-last tables, leading axis K for weights).

    Attributes:
        weights: float[K, d] after the steps.
        log_policy: float[S, A, K], log pi of the new weights (-log A at terminal states).
        values: float[S, K], their soft values (the warm start of the next solve).
        occupancy: float[S, K], the gradient's occupancy at the last step's start.
    """

    weights: jax.Array
    log_policy: jax.Array
    values: jax.Array
    occupancy: jax.Array


def maxent_steps(
    mdp: TabularMDP,
    features: jax.Array,
    counts: jax.Array,
    num_demonstrations: jax.Array,
    weights: jax.Array,
    log_policy: jax.Array,
    values: jax.Array,
    config: MaxEntConfig,
    num_steps: int | jax.Array,
    moving: jax.Array | None = None,
    occupancy: jax.Array | None = None,
) -> MaxEntSteps:
    """``num_steps`` gradient-ascent steps of the MaxEnt objective from a known solution.

    The steps of `maxent_irl_from_counts` (the per-demonstration objective, the prior if
    ``config.prior_std`` is set, learning rate ``config.learning_rate``, no decay and no
    stopping rule), for callers that already hold the log-policy and soft values of
    ``weights``: each step solves the gradient's occupancy once and the new weights' soft
    values once, both warm-started from the previous solution, and the last solve is the
    returned table, so ``num_steps`` steps cost ``num_steps`` solves of each kind. Pure and
    jit-able (no input checks; use `maxent_irl_from_counts` for a validated fit).

    Args:
        mdp, features: the dynamics and phi float[S, d].
        counts: float[S, A, K] (state, action) counts of each problem.
        num_demonstrations: float[K] > 0, the objective's normaliser.
        weights: float[K, d]; log_policy: float[S, A, K] and values: float[S, K] of them.
        config: `MaxEntConfig` (soft VI, learning rate, prior).
        num_steps: steps to take (an int, possibly traced).
        moving: bool[K], the problems that move (default all); the others keep their
            weights, and their solves, started at the answer, converge at once.
        occupancy: float[S, K] warm start of the first occupancy solve (default: the
            source c of the module docstring).

    Returns:
        `MaxEntSteps`.
    """
    soft = config.soft_vi
    tau = soft.inverse_temperature
    live = ~mdp.terminal
    scale = 1.0 / num_demonstrations[:, None]
    demonstrated = arrival_mass(mdp, counts)  # nu
    loop = OccupancySettings(soft.discount, soft.tolerance, soft.max_iterations)
    source = jnp.sum(counts, axis=1) - soft.discount * demonstrated
    moving = jnp.ones(weights.shape[0], bool) if moving is None else moving
    occupancy = jnp.where(live[:, None], source, 0.0) if occupancy is None else occupancy
    # The loop carries every table in one dtype, the widest of the inputs' (float32 and
    # float64 mixed under x64 would otherwise change a carry's dtype).
    dtype = jnp.result_type(
        weights, log_policy, values, occupancy, features, counts, num_demonstrations, mdp.next_probs
    )
    weights, log_policy, values, occupancy = (
        x.astype(dtype) for x in (weights, log_policy, values, occupancy)
    )
    uniform = -jnp.log(jnp.asarray(mdp.num_actions, dtype=log_policy.dtype))

    def step(_, carry):
        weights, log_policy, values, occupancy = carry
        pi = jnp.where(live[:, None, None], jnp.exp(log_policy), 0.0)
        occupancy = solve_occupancy(loop, mdp, pi, source, occupancy)
        reward_grad = tau * (demonstrated - arrival_mass(mdp, pi * occupancy[:, None, :]))
        grad = (features.T @ reward_grad).T
        if config.prior_std is not None:
            grad = grad - weights / config.prior_std**2
        weights = jnp.where(moving[:, None], weights + config.learning_rate * grad * scale, weights)
        q, values = solve_soft_bellman(soft, mdp, features @ weights.T, values)
        log_policy = jnp.where(live[:, None, None], tau * (q - values[:, None, :]), uniform)
        return weights, log_policy, values, occupancy

    # a loop, not an unrolled sequence: one compiled step however many are taken
    carry = jax.lax.fori_loop(0, num_steps, step, (weights, log_policy, values, occupancy))
    return MaxEntSteps(*carry)


def maxent_irl_from_counts(
    mdp: TabularMDP,
    features: ArrayLike,
    counts: ArrayLike,
    num_demonstrations: ArrayLike,
    config: MaxEntConfig,
    initial_weights: ArrayLike | None = None,
    initial_values: ArrayLike | None = None,
) -> MaxEntResult:
    """Fit K independent MaxEnt IRL problems given their (state, action) counts.

    Args:
        mdp: dynamics and terminal set.
        features: float[S, d].
        counts: float[S, A, K] from `state_action_counts`.
        num_demonstrations: float[K] > 0, the objective's per-problem normaliser.
        config: `MaxEntConfig`.
        initial_weights: float[K, d] warm start (zeros if ``None``).
        initial_values: float[S, K] soft values to start the first soft value iteration
            from (e.g. those of ``initial_weights``, from `log_policies_and_values`); only
            the speed depends on it.

    Returns:
        `MaxEntResult` with a leading axis K.
    """
    check_mdp(mdp)
    if not isinstance(config, MaxEntConfig):
        raise InputError(f"config must be a MaxEntConfig, got {type(config).__name__}")
    features = check_features(mdp, features)
    counts = check_counts(mdp, counts)
    num_problems = counts.shape[2]
    if initial_weights is None:
        initial_weights = jnp.zeros((num_problems, features.shape[1]), features.dtype)
    initial_weights = check_weights(initial_weights, features.shape[1], "initial_weights")
    if initial_weights.shape[0] != num_problems:
        raise InputError(
            f"initial_weights has {initial_weights.shape[0]} problems, counts has {num_problems}"
        )
    num_demonstrations = jnp.asarray(num_demonstrations, initial_weights.dtype).reshape(-1)
    if num_demonstrations.shape != (num_problems,):
        raise InputError(
            f"num_demonstrations must have shape ({num_problems},), "
            f"got {tuple(num_demonstrations.shape)}"
        )
    if is_concrete(num_demonstrations) and not np.all(np.asarray(num_demonstrations) > 0):
        raise InputError("num_demonstrations must be positive")
    if initial_values is not None:
        initial_values = jnp.asarray(initial_values)
        if initial_values.shape != (mdp.num_states, num_problems):
            raise InputError(
                f"initial_values must have shape ({mdp.num_states}, "
                f"{num_problems}), got {tuple(initial_values.shape)}"
            )
    return _fit(mdp, features, counts, num_demonstrations, initial_weights, initial_values, config)


def maxent_irl(
    mdp: TabularMDP,
    features: ArrayLike,
    demonstrations: Trajectories,
    config: MaxEntConfig,
    *,
    step_weights: ArrayLike | None = None,
    initial_weights: ArrayLike | None = None,
) -> MaxEntResult:
    """MaxEnt IRL from demonstrations: one problem, or K problems over shared trajectories.

    Args:
        mdp: dynamics and terminal set (the demonstrations' own rewards are not used).
        features: float[S, d], phi (e.g. ``domain.features``).
        demonstrations: N padded trajectories.
        config: `MaxEntConfig`.
        step_weights: float[K, N, T] per-problem weights on the time steps (0/1 masks pick
            each problem's steps; see `combine_demonstrations` for separate sets), or
            ``None`` for a single problem using every step.
        initial_weights: warm start, float[d] (single problem) or float[K, d].

    Returns:
        `MaxEntResult`: leading axis K when ``step_weights`` is given, none otherwise.
    """
    counts, demos = state_action_counts(mdp, demonstrations, step_weights)
    single = step_weights is None
    if single and initial_weights is not None and np.ndim(initial_weights) == 1:
        initial_weights = jnp.asarray(initial_weights)[None, :]
    result = maxent_irl_from_counts(mdp, features, counts, demos, config, initial_weights)
    return _first_problem(result) if single else result


@jax.jit
def _first_problem(result: MaxEntResult) -> MaxEntResult:
    return MaxEntResult(*(x[0] for x in result))
