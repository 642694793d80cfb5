"""Causal maximum-entropy IRL (Ziebart et al. 2008; Ziebart 2010) for batches of rewards.

**Model.** A reward over states, R(s) = w . phi(s) with phi = ``features`` float[S, d], is
collected on *arrival*: the step s -a-> s' earns R(s'). Terminal states are absorbing with
value 0 and no actions (the step into a terminal state still earns its reward, so a goal's
reward is identifiable). Soft value iteration in log space, with discount gamma and inverse
temperature tau (the "tau" of docs/design.md §6, log pi = tau (Q - V)):

    Q(s, a) = sum_b p(b | s, a) [R(s'_b) + gamma V(s'_b)]            s non-terminal
    V(s)    = (1 / tau) logsumexp_a tau Q(s, a)                      s non-terminal
    V(s) = Q(s, .) = 0                                               s terminal
    log pi(a | s) = tau (Q(s, a) - V(s))    (uniform, -log A, at terminal states)

Because R(s) + const changes which path lengths are preferred, the level of R is identified
too (there is no free additive constant with terminal states).

**Likelihood.** Demonstrations enter only through their (state, action) counts
n[s, a] = sum_{i,t} m_{i,t} [s_{i,t} = s, a_{i,t} = a], with m the mask of real steps times
optional per-problem step weights (NPBRS passes one 0/1 weight row per skill):

    L(w) = sum_{s,a} n[s, a] log pi_w(a | s).

**Gradient.** The exact gradient of L comes from implicit differentiation of the soft-VI
fixed point (a `jax.custom_vjp`, so `jax.grad` of anything built on `soft_value_iteration`
is exact and cheap; no unrolled loop is stored):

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

**Numerics.** Soft VI is plain sweeps (a contraction at rate gamma) with the action axis
unrolled in the logsumexp; the linear occupancy system of the gradient is solved by
BiCGSTAB per column (sweeps would need thousands of iterations for a diffuse policy at
gamma near 1, and stop early), then polished by sweeps. Where BiCGSTAB cannot help (at
gamma = 1 under a policy that hardly ever terminates, as the feature-matching gradient
meets at w = 0: terminal states are worth 0, so the soft policy avoids them) it is
stopped once its residual diverges, and on MDPs of up to 256 states the sweeps go on in
blocks of 32 (a dense sum of powers of the one-sweep matrix), the same loop with the
same test, applied every 32nd sweep; see `_blocked_sweeps`. Tolerances are relative, see
`SoftVIConfig`.

**Layout.** Batches are *batch-last*: rewards float[S, K] -> Q float[S, A, K], V float[S, K].
For 16 rewards on code-game-world (880 states) one soft VI + likelihood + gradient call ran
2-3.5x faster than `jax.vmap` over single rewards on the 2-core CPU (about 3 ms per reward;
``benchmarks/bench_maxent.py`` measures it). Every function here is pure and jit-able;
value checks on inputs are skipped when the inputs are tracers, so they can also be called
inside a caller's ``jit``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.rl.trajectories import Trajectories, concatenate_trajectories

__all__ = [
    "SoftVIConfig",
    "MaxEntConfig",
    "SoftValues",
    "fixed_point_tolerance",
    "MaxEntResult",
    "soft_value_iteration",
    "state_action_counts",
    "combine_demonstrations",
    "log_likelihood",
    "log_likelihood_and_gradient",
    "log_policies",
    "log_policies_and_values",
    "feature_expectations",
    "expected_arrival_counts",
    "learning_rate",
    "maxent_irl",
    "maxent_irl_from_counts",
    "maxent_steps",
    "MaxEntSteps",
]

STOP_RULES = ("gradient", "step")
GRADIENTS = ("exact", "feature-matching")


@dataclass(frozen=True)
class SoftVIConfig:
    """Soft value iteration settings (hashable, static under ``jit``).

    Attributes:
        discount: gamma in [0, 1).
        inverse_temperature: tau > 0 in log pi = tau (Q - V); large tau approaches the hard
            max of value iteration.
        tolerance: stop when max |V_new - V| <= tolerance * max(1, max |V|) (relative, so
            float32 can reach it at any reward scale); the gradient's linear solve stops at
            this relative residual.
        max_iterations: cap on sweeps of each fixed-point loop.
    """

    discount: float = 0.9
    inverse_temperature: float = 1.0
    tolerance: float = 1e-6
    max_iterations: int = 10_000

    def __post_init__(self):
        if not 0.0 <= float(self.discount) < 1.0:
            raise InputError(f"discount must lie in [0, 1), got {self.discount}")
        if not float(self.inverse_temperature) > 0.0 or not np.isfinite(self.inverse_temperature):
            raise InputError(
                f"inverse_temperature must be positive and finite, got {self.inverse_temperature}"
            )
        if not float(self.tolerance) > 0.0:
            raise InputError(f"tolerance must be positive, got {self.tolerance}")
        if int(self.max_iterations) < 1:
            raise InputError(f"max_iterations must be positive, got {self.max_iterations}")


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


class SoftValues(NamedTuple):
    """Soft value functions of a batch of rewards (batch-last).

    Attributes:
        q_values: float[S, A, K]; 0 at terminal states.
        values: float[S, K]; 0 at terminal states.
        log_policy: float[S, A, K], tau (Q - V); -log A at terminal states.
    """

    q_values: jax.Array
    values: jax.Array
    log_policy: jax.Array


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
# Input checks (value checks only on concrete arrays, so the functions also run under jit).


def _is_concrete(*arrays) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in arrays)


def _check_mdp(mdp) -> TabularMDP:
    if not isinstance(mdp, TabularMDP):
        raise InputError(f"mdp must be a TabularMDP, got {type(mdp).__name__}")
    return mdp


def _check_features(mdp: TabularMDP, features) -> jax.Array:
    features = jnp.asarray(features)
    if features.ndim != 2 or features.shape[0] != mdp.num_states:
        raise InputError(
            f"features must have shape (num_states={mdp.num_states}, num_features), "
            f"got {tuple(features.shape)}"
        )
    if not jnp.issubdtype(features.dtype, jnp.floating):
        features = features.astype(jnp.float32)
    if _is_concrete(features) and not np.all(np.isfinite(np.asarray(features))):
        raise InputError("features must be finite")
    return features


def _check_weights(weights, num_features: int, name: str = "weights") -> jax.Array:
    """float[K, d] (a single float[d] becomes [1, d])."""
    weights = jnp.asarray(weights)
    if not jnp.issubdtype(weights.dtype, jnp.floating):
        weights = weights.astype(jnp.float32)
    if weights.ndim == 1:
        weights = weights[None, :]
    if weights.ndim != 2 or weights.shape[1] != num_features:
        raise InputError(
            f"{name} must have shape (num_features={num_features},) or "
            f"(num_problems, {num_features}), got {tuple(weights.shape)}"
        )
    if _is_concrete(weights) and not np.all(np.isfinite(np.asarray(weights))):
        raise InputError(f"{name} must be finite (got NaN or inf)")
    return weights


def _check_rewards(mdp: TabularMDP, rewards) -> jax.Array:
    rewards = jnp.asarray(rewards)
    if not jnp.issubdtype(rewards.dtype, jnp.floating):
        rewards = rewards.astype(jnp.float32)
    if rewards.ndim not in (1, 2) or rewards.shape[0] != mdp.num_states:
        raise InputError(
            f"rewards must have shape (num_states={mdp.num_states},) or "
            f"(num_states, batch), got {tuple(rewards.shape)}"
        )
    if _is_concrete(rewards) and not np.all(np.isfinite(np.asarray(rewards))):
        raise InputError("rewards must be finite (got NaN or inf)")
    return rewards


def _check_counts(mdp: TabularMDP, counts) -> jax.Array:
    counts = jnp.asarray(counts)
    if not jnp.issubdtype(counts.dtype, jnp.floating):
        counts = counts.astype(jnp.float32)
    expected = (mdp.num_states, mdp.num_actions)
    if counts.ndim != 3 or counts.shape[:2] != expected:
        raise InputError(
            f"counts must have shape (num_states={expected[0]}, num_actions={expected[1]}, "
            f"num_problems), got {tuple(counts.shape)}"
        )
    if _is_concrete(counts, mdp.terminal):
        values = np.asarray(counts)
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise InputError("counts must be finite and non-negative")
        at_terminal = values.sum(axis=(1, 2))[np.asarray(mdp.terminal)]
        if at_terminal.size and at_terminal.max() > 0:
            bad = int(np.flatnonzero(np.asarray(mdp.terminal))[int(np.argmax(at_terminal))])
            raise InputError(
                f"demonstrations take actions in terminal state {bad}; terminal states have no "
                "actions (end each trajectory when it enters one)"
            )
    return counts


# --------------------------------------------------------------------------------------------
# Soft value iteration with an implicit-function gradient.


def _arrivals(mdp: TabularMDP, per_state_action: jax.Array) -> jax.Array:
    """Push mass on (s, a) to next states: float[S, A, K] -> float[S, K].

    out[x] = sum_{s,a,b} p(b | s, a) m[s, a] [next(s, a, b) = x] (a transposed gather: one
    gather per column of ``mdp.arrivals``, or a scatter when the MDP has no arrival table).
    """
    batch = per_state_action.shape[-1]
    mass = (mdp.next_probs[..., None] * per_state_action[:, :, None, :]).reshape(-1, batch)
    return _sum_arrivals(mdp, mass)


def _sum_arrivals(mdp: TabularMDP, mass: jax.Array) -> jax.Array:
    """float[S, K]: sum over the branches arriving in each state of ``mass`` float[S*A*B, K]
    (flat (state, action, branch) rows)."""
    table = mdp.arrivals
    if table.shape[1] == 0:
        return jax.ops.segment_sum(mass, mdp.next_states.reshape(-1),
                                   num_segments=mdp.num_states)
    total = jnp.where(table[:, 0:1] >= 0, mass[table[:, 0]], 0.0)
    for m in range(1, table.shape[1]):
        total = total + jnp.where(table[:, m:m + 1] >= 0, mass[table[:, m]], 0.0)
    return total


def _expected_next(mdp: TabularMDP, per_state: jax.Array) -> jax.Array:
    """E[f(s') | s, a] for f float[S, K]: float[S, A, K] (branches summed one by one)."""
    total = mdp.next_probs[:, :, 0, None] * per_state[mdp.next_states[:, :, 0]]
    for b in range(1, mdp.next_states.shape[2]):
        total = total + mdp.next_probs[:, :, b, None] * per_state[mdp.next_states[:, :, b]]
    return total


def _soft_q(mdp, rewards, values, discount):
    arrival = rewards + discount * values  # values are 0 at terminal states
    q = _expected_next(mdp, arrival)
    return jnp.where(mdp.terminal[:, None, None], 0.0, q)


def _logsumexp_actions(x):
    """logsumexp over axis 1 of float[S, A, K], as A elementwise passes over [S, K] slices.

    XLA on the CPU evaluates a fused reduction over the middle axis one output element at a
    time; with the (small, static) action axis unrolled, every exp runs over a contiguous
    [S, K] slice instead (up to 15x faster here for a single reward).
    """
    num_actions = x.shape[1]
    peak = x[:, 0]
    for a in range(1, num_actions):
        peak = jnp.maximum(peak, x[:, a])
    total = jnp.exp(x[:, 0] - peak)
    for a in range(1, num_actions):
        total = total + jnp.exp(x[:, a] - peak)
    return peak + jnp.log(total)


def _soft_v(mdp, q, inverse_temperature):
    v = _logsumexp_actions(inverse_temperature * q) / inverse_temperature
    return jnp.where(mdp.terminal[:, None], 0.0, v)


def fixed_point_tolerance(tolerance: float, dtype=jnp.float32) -> float:
    """The relative tolerance every fixed-point test applies: ``tolerance``, raised to
    ``_PRECISION_FLOOR`` machine epsilons of ``dtype`` (a relative change below a few
    rounding errors is not reachable in that precision, and such a test ran its loop to
    the cap)."""
    return max(float(tolerance), _PRECISION_FLOOR * float(jnp.finfo(dtype).eps))


def _converged(new, old, tolerance):
    tolerance = fixed_point_tolerance(tolerance, new.dtype)
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(new)))
    return jnp.max(jnp.abs(new - old)) <= tolerance * scale


#: The smallest relative tolerance a fixed-point test uses, in units of the machine epsilon
#: (about 3.8e-6 in float32): soft values carry rounding errors of a few eps times their
#: scale, so a finer test never passes.
_PRECISION_FLOOR = 32


def _fixed_point_loop(step, start, tolerance, max_iterations):
    """Iterate ``x <- step(x)`` from ``start`` until a relative change <= tolerance.

    Returns (x, converged, sweeps). (One sweep per loop iteration: unrolling several sweeps
    per convergence test ran 2x slower under XLA on the CPU.)
    """

    def body(carry):
        x, _, i = carry
        new = step(x)
        return new, _converged(new, x, tolerance), i + 1

    def cond(carry):
        _, done, i = carry
        return ~done & (i < max_iterations)

    return jax.lax.while_loop(cond, body, (start, jnp.bool_(False), jnp.int32(0)))


def _fixed_point(step, start, tolerance, max_iterations):
    """`_fixed_point_loop`'s iterate only."""
    return _fixed_point_loop(step, start, tolerance, max_iterations)[0]


# Policy-evaluation sweeps per improvement step of `_solve_soft` (modified policy iteration).
_EVALUATION_SWEEPS = 16


def _expected_next_by_action(mdp: TabularMDP, per_state: jax.Array) -> list[jax.Array]:
    """E[f(s') | s, a] for f float[S, K], one float[S, K] per action: the [S, A, K] gather of
    `_expected_next` written as A gathers of whole rows, several times faster on the CPU
    inside a loop."""
    out = []
    for a in range(mdp.next_states.shape[1]):
        total = mdp.next_probs[:, a, 0, None] * per_state[mdp.next_states[:, a, 0]]
        for b in range(1, mdp.next_states.shape[2]):
            total = total + mdp.next_probs[:, a, b, None] * per_state[mdp.next_states[:, a, b]]
        out.append(total)
    return out


#: Modified policy iteration steps of `_solve_soft` before it falls back on value iteration.
_MPI_STEPS = 32


def _solve_soft(config: SoftVIConfig, mdp: TabularMDP, rewards: jax.Array, start=None):
    """(Q float[S, A, K], V float[S, K]) at the soft-Bellman fixed point, from V = start.

    Modified policy iteration: each step applies the soft Bellman operator T once (the
    exponentials), stops if max |T V - V| <= tolerance * max(1, max |T V|) (the test of
    plain soft value iteration, so the answer is as accurate), and otherwise moves V on by
    ``_EVALUATION_SWEEPS`` sweeps of the linear evaluation of the soft-greedy policy pi:

        W <- r_pi + gamma P_pi W,   r_pi(s) = sum_a pi(a|s) (E[R(s') | s, a] - log pi(a|s) / tau),

    which cost a few multiply-adds per (state, action) instead of an exponential. It
    converges to the same fixed point as value iteration (Puterman 1994, section 6.5; for
    the entropy-regularised operator, Geist, Scherrer & Pietquin 2019), in 3-5 times fewer
    exponentials here. In float32 the evaluation can keep it from settling (seen on
    rewards drawn from a wide prior: the residual stayed near 1 for 10^4 steps), so after
    ``_MPI_STEPS`` steps it goes on as plain soft value iteration, a contraction whose
    test passes after a few tens of steps more. ``max_iterations`` caps the steps.
    """
    discount, tau = config.discount, config.inverse_temperature
    live = ~mdp.terminal[:, None]
    expected_rewards = _expected_next_by_action(mdp, rewards)

    def improve(values):
        q = _soft_q(mdp, rewards, values, discount)
        return q, _soft_v(mdp, q, tau)

    def body(carry):
        values, _, steps = carry
        q, improved = improve(values)
        done = _converged(improved, values, config.tolerance)
        pi = jnp.where(live[:, None], jnp.exp(tau * (q - improved[:, None, :])), 0.0)
        pi_by_action = [pi[:, a] for a in range(mdp.num_actions)]
        reward_pi = 0.0
        for a, pi_a in enumerate(pi_by_action):
            reward_pi = reward_pi + pi_a * (expected_rewards[a] - (q[:, a] - improved))

        def evaluation_sweep(_, w):
            total = reward_pi
            for pi_a, next_w in zip(pi_by_action, _expected_next_by_action(mdp, w),
                                    strict=True):
                total = total + discount * pi_a * next_w
            return jnp.where(live, total, 0.0)

        evaluated = jax.lax.fori_loop(0, _EVALUATION_SWEEPS, evaluation_sweep, improved)
        evaluated = jnp.where(steps < _MPI_STEPS, evaluated, improved)
        return jnp.where(done, values, evaluated), done, steps + 1

    # The loop carries V in the dtype a sweep produces (the widest of the rewards, the
    # dynamics and the start), or a float32 start would become float64 under x64.
    dtype = jnp.result_type(rewards, mdp.next_probs, *(() if start is None else (start,)))
    start = jnp.zeros_like(rewards, dtype) if start is None else start.astype(dtype)
    values, _, _ = jax.lax.while_loop(
        lambda carry: ~carry[1] & (carry[2] < config.max_iterations), body,
        (start, jnp.bool_(False), jnp.int32(0)))
    return improve(values)


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _soft_fixed_point(config: SoftVIConfig, mdp: TabularMDP, rewards: jax.Array):
    return _solve_soft(config, mdp, rewards)


def _soft_fixed_point_fwd(config, mdp, rewards):
    q, v = _solve_soft(config, mdp, rewards)
    return (q, v), (mdp, q, v)


def _policy(mdp, q, v, tau):
    """pi(a|s) float[S, A, K], zero rows at terminal states (they take no action)."""
    pi = jnp.exp(tau * (q - v[:, None, :]))
    return jnp.where(mdp.terminal[:, None, None], 0.0, pi)


class _LoopSettings(NamedTuple):
    discount: float
    tolerance: float
    max_iterations: int


def _transposed_push(mdp: TabularMDP, pi: jax.Array):
    """x float[S, K] -> P_pi^T x, y(s') = sum_{s,a,b} pi(a|s) p(b|s,a) [next(s,a,b) = s'] x(s):
    with an arrival table the weights are gathered once and each call is a few gathers."""
    num_states, num_actions, num_branches = mdp.next_states.shape
    table = mdp.arrivals
    mass = (pi[:, :, None, :] * mdp.next_probs[..., None]).reshape(-1, pi.shape[-1])
    if table.shape[1] == 0:
        return lambda x: _sum_arrivals(
            mdp, (mass.reshape(num_states, num_actions * num_branches, -1) * x[:, None, :])
            .reshape(mass.shape))
    weights = [jnp.where(table[:, m:m + 1] >= 0, mass[table[:, m]], 0.0)
               for m in range(table.shape[1])]
    sources = [jnp.maximum(table[:, m], 0) // (num_actions * num_branches)
               for m in range(table.shape[1])]

    def push(x):
        total = weights[0] * x[sources[0]]
        for weight, source in zip(weights[1:], sources[1:], strict=True):
            total = total + weight * x[source]
        return total

    return push


def _occupancy(config, mdp, pi, source, start=None):
    """D = source + gamma P_pi^T D on non-terminal states (terminal entries 0): float[S, K].

    ``config`` supplies discount (1 is allowed when pi terminates), tolerance and
    max_iterations; ``start`` is a warm start. The system is linear, so it is solved by
    BiCGSTAB, all columns at once (`_bicgstab_columns`): plain sweeps converge at the rate
    of pi's survival probability (thousands of sweeps for a diffuse policy at discount 1)
    and their change-per-sweep test stops far from the solution; a few sweeps then polish
    the Krylov answer (and stand in for it, column by column, should BiCGSTAB break down or
    diverge). If those sweeps have not converged after ``_PLAIN_SWEEPS``, MDPs of at most
    ``_BLOCKED_MAX_STATES`` states go on with `_blocked_sweeps` (the answer of the plain
    loop, in a 32nd of the loop iterations); larger ones go on sweeping.
    """
    live = ~mdp.terminal[:, None]
    # Every loop below carries D in one dtype, the one a sweep produces (the widest of the
    # source, the start, pi and the dynamics): float32 and float64 mixed under x64 would
    # otherwise change a carry's dtype.
    dtype = jnp.result_type(source, pi, mdp.next_probs, *(() if start is None else (start,)))
    source = jnp.where(live, source, 0.0).astype(dtype)
    start = source if start is None else jnp.where(live, start, 0.0).astype(dtype)
    push_transposed = _transposed_push(mdp, pi)

    def push(occupancy):
        return config.discount * jnp.where(live, push_transposed(occupancy), 0.0)

    def operator(x):
        return x - push(x)

    x = _bicgstab_columns(operator, source, start, config.tolerance,
                          min(config.max_iterations, _KRYLOV_ITERATIONS))

    # Keep a column's Krylov answer only if it is at least as good as its start (in float32
    # BiCGSTAB can stagnate on the badly conditioned discount-1 systems).
    def residual(y):
        return jnp.max(jnp.abs(operator(y) - source), axis=0)

    better = jnp.all(jnp.isfinite(x), axis=0) & (residual(x) <= residual(start))
    krylov = jnp.where(better[None], x, start)

    def sweep(occupancy):
        return source + push(occupancy)

    blocked = (
        mdp.num_states <= _BLOCKED_MAX_STATES
        and config.max_iterations > _PLAIN_SWEEPS + _BLOCK_SWEEPS
    )
    if not blocked:
        return _fixed_point(sweep, krylov, config.tolerance, config.max_iterations)
    # Plain sweeps first; only if they have not converged after _PLAIN_SWEEPS (the chain
    # hardly terminates under pi, typically discount 1 and an almost non-terminating
    # policy) go on in blocks of _BLOCK_SWEEPS sweeps at once.
    occupancy, done, sweeps = _fixed_point_loop(sweep, krylov, config.tolerance, _PLAIN_SWEEPS)
    return jax.lax.cond(
        done,
        lambda: occupancy,
        lambda: _blocked_sweeps(config, mdp, pi, source, sweep, occupancy, done, sweeps),
    )


# BiCGSTAB's cap. It converges in tens of iterations or not at all: in float32 it can
# stagnate just above the tolerance, and then ran to max_iterations (10^4 iterations, ten
# seconds of a sweep); the sweeps after it finish the solve to the same tolerance.
_KRYLOV_ITERATIONS = 200

# Blocked sweeps of the occupancy loop (see `_blocked_sweeps`): used for MDPs with at most
# _BLOCKED_MAX_STATES states once _PLAIN_SWEEPS plain sweeps have not converged.
_BLOCKED_MAX_STATES = 256
_PLAIN_SWEEPS = 256
_BLOCK_SWEEPS = 32  # a power of 2


def _blocked_sweeps(config, mdp, pi, source, sweep, occupancy, done, sweeps):
    """Continue ``D <- source + M D`` (``sweep``) from ``occupancy`` after ``sweeps`` sweeps
    (returned as it is if ``done``, the plain loop's test, holds).

    The same loop with the same test, but ``_BLOCK_SWEEPS`` sweeps per loop iteration: one
    ordinary sweep D_{n+1}, tested exactly as in `_fixed_point_loop` (and returned if it
    passes), then a jump to D_{n+m} = D_n + (sum_{t<m} M^t) (D_{n+1} - D_n), with the
    dense float[K, S, S] sum of powers found by doubling (written on the increment, the
    jump rounds like m plain sweeps do; applied to D_n itself, a rounded M^m compounds
    over the blocks). So the test is applied every ``_BLOCK_SWEEPS`` sweeps: the loop may
    stop up to ``_BLOCK_SWEEPS - 1`` sweeps later than the plain loop (nearer the fixed
    point), and where the plain loop runs to ``max_iterations`` (a chain that does not
    stop within it, e.g. discount 1 and a policy that avoids the terminal states) the
    result is the same iterate, D after ``max_iterations`` sweeps, in a 32nd of the loop
    iterations (each costs microseconds on the CPU however small the MDP).

    The dense matrices are built inside a loop that runs once if the plain loop has not
    converged and not at all otherwise: the caller's ``lax.cond`` skips this function
    when ``done``, but under ``vmap`` it becomes a select that runs both branches.
    """
    num_states, batch = mdp.num_states, source.shape[1]
    live = ~mdp.terminal
    dtype = jnp.result_type(mdp.next_probs.dtype, pi.dtype)

    def build(carry):
        # M[k, x, s] = gamma [x live] sum_{a,b} pi(a|s) p(b|s,a) [next(s,a,b) = x], one
        # sweep; returns sum_{t<m} M^t for m = _BLOCK_SWEEPS. (The scatter adds into the
        # carried zeros: a body that ignored its carry would be hoisted out of the loop by
        # XLA and run on every call.)
        mass = mdp.next_probs[..., None] * pi[:, :, None, :]  # [S, A, B, K]
        rows = mdp.next_states.reshape(-1)
        cols = jnp.broadcast_to(
            jnp.arange(num_states)[:, None, None], mdp.next_states.shape
        ).reshape(-1)
        dense = carry[0].at[:, rows, cols].add(mass.reshape(-1, batch).T)
        power = config.discount * jnp.where(live[None, :, None], dense, 0.0)  # M^m, m = 1
        total = jnp.broadcast_to(jnp.eye(num_states, dtype=dtype), power.shape)
        doublings = _BLOCK_SWEEPS.bit_length() - 1
        for d in range(doublings):
            total = total + jnp.matmul(power, total)
            if d + 1 < doublings:
                power = jnp.matmul(power, power)
        return total, jnp.bool_(True)

    empty = jnp.zeros((batch, num_states, num_states), dtype)
    total, _ = jax.lax.while_loop(
        lambda carry: ~carry[1] & ~done, build, (empty, jnp.bool_(False))
    )

    def body(carry):
        x, _, i = carry
        new = sweep(x)
        done = _converged(new, x, config.tolerance)
        jump = ~done & (i + _BLOCK_SWEEPS <= config.max_iterations)
        jumped = x + jnp.einsum("kxs,sk->xk", total, new - x)
        return (
            jnp.where(jump, jumped, new),
            done,
            i + jnp.where(jump, _BLOCK_SWEEPS, 1).astype(i.dtype),
        )

    def cond(carry):
        _, done, i = carry
        return ~done & (i < config.max_iterations)

    return jax.lax.while_loop(cond, body, (occupancy, done, sweeps))[0]


def _bicgstab_columns(operator, b, x0, tolerance, max_iterations):
    """BiCGSTAB for ``operator(x) = b`` from ``x0``, float[S, K]: K independent systems
    (``operator`` acts column by column) solved together, each with its own scalars.

    The iteration of `jax.scipy.sparse.linalg.bicgstab` (unpreconditioned), per column,
    stopping a column when its residual is below ``tolerance`` times |b|, when it breaks
    down, or when its residual has grown past max(|b|, |r_0|) / eps: Krylov methods cannot
    get the true residual below about eps times the largest residual they have passed
    through, so from there on the answer is no better than x0 and the caller falls back
    on its start. (On a chain that hardly terminates at discount 1 the residual grows
    without bound until it overflows to NaN: hundreds of iterations, where the guard stops
    after about a hundred.) The loop runs while any column goes on.
    """

    def dot(u, v):
        return jnp.sum(u * v, axis=0)

    b_squared = dot(b, b)
    target = jnp.square(jnp.asarray(tolerance, b.dtype)) * b_squared  # not float64 under x64
    r0 = b - operator(x0)
    diverged = jnp.maximum(b_squared, dot(r0, r0)) / jnp.square(jnp.finfo(b.dtype).eps)

    def going(value):
        _, r, *_, k = value
        r_squared = dot(r, r)
        return (r_squared > target) & (k < max_iterations) & (k >= 0) & (r_squared <= diverged)

    def safe_divide(num, den):
        return num / jnp.where(den == 0, 1.0, den)

    def body(value):
        x, r, r_hat, alpha, omega, rho, p, q, k = value
        on = going(value)
        rho_ = dot(r_hat, r)
        beta = safe_divide(rho_, rho) * safe_divide(alpha, omega)
        p_ = r + beta * (p - omega * q)
        q_ = operator(p_)
        alpha_ = safe_divide(rho_, dot(r_hat, q_))
        s = r - alpha_ * q_
        exit_early = dot(s, s) < target
        t = operator(s)
        omega_ = safe_divide(dot(t, s), dot(t, t))
        x_ = jnp.where(exit_early, x + alpha_ * p_, x + (alpha_ * p_ + omega_ * s))
        r_ = jnp.where(exit_early, s, s - omega_ * t)
        k_ = jnp.where((omega_ == 0) | (alpha_ == 0), -11, k + 1)  # breakdown
        k_ = jnp.where(rho_ == 0, -10, k_)
        new = (x_, r_, r_hat, alpha_, omega_, rho_, p_, q_, k_)
        return tuple(jnp.where(on, n, o) for n, o in zip(new, value, strict=True))

    ones = jnp.ones(b.shape[1:], b.dtype)
    start = (x0, r0, r0, ones, ones, ones, r0, r0, jnp.zeros(b.shape[1:], jnp.int32))
    return jax.lax.while_loop(lambda value: jnp.any(going(value)), body, start)[0]


def _soft_fixed_point_bwd(config, residuals, cotangents):
    mdp, q, v = residuals
    q_bar, v_bar = cotangents
    live = ~mdp.terminal
    q_bar = jnp.where(live[:, None, None], q_bar, 0.0)  # Q is constant at terminal states
    pi = _policy(mdp, q, v, config.inverse_temperature)
    # Total cotangent on V(s), through V's own output and through every Q that reads V(s').
    source = v_bar + config.discount * _arrivals(mdp, q_bar)
    lam = _occupancy(config, mdp, pi, source)
    rewards_bar = _arrivals(mdp, q_bar + pi * lam[:, None, :])
    return None, rewards_bar


_soft_fixed_point.defvjp(_soft_fixed_point_fwd, _soft_fixed_point_bwd)


def _soft_values(mdp: TabularMDP, rewards: jax.Array, config: SoftVIConfig) -> SoftValues:
    q, v = _soft_fixed_point(config, mdp, rewards)
    log_policy = config.inverse_temperature * (q - v[:, None, :])
    uniform = -jnp.log(jnp.asarray(mdp.num_actions, dtype=log_policy.dtype))
    log_policy = jnp.where(mdp.terminal[:, None, None], uniform, log_policy)
    return SoftValues(q, v, log_policy)


def soft_value_iteration(mdp: TabularMDP, rewards, config: SoftVIConfig) -> SoftValues:
    """Soft (log-space) value iteration for one or a batch of state rewards.

    Args:
        mdp: the dynamics (``next_states``, ``next_probs``) and ``terminal`` set; its own
            ``rewards`` are not used.
        rewards: float[S, K] (batch-last) or float[S]: R(s), earned on arrival in s.
        config: discount, inverse temperature and tolerances.

    Returns:
        `SoftValues` with q_values float[S, A, K], values float[S, K], log_policy
        float[S, A, K] (no K axis for float[S] rewards). Differentiable in ``rewards``
        (implicit-function gradient through the fixed point).
    """
    _check_mdp(mdp)
    rewards = _check_rewards(mdp, rewards)
    if rewards.ndim == 1:
        out = _soft_values_jit(mdp, rewards[:, None], config)
        return SoftValues(*(x[..., 0] for x in out))
    return _soft_values_jit(mdp, rewards, config)


_soft_values_jit = jax.jit(_soft_values, static_argnames=("config",))


# --------------------------------------------------------------------------------------------
# Demonstrations as counts.


def _check_trajectories(mdp: TabularMDP, trajectories) -> Trajectories:
    if not isinstance(trajectories, Trajectories):
        raise InputError(
            f"demonstrations must be a Trajectories, got {type(trajectories).__name__} "
            "(build one with npbrs.rl.trajectories_from_lists)"
        )
    if _is_concrete(*trajectories):
        trajectories.validate(mdp.num_states, mdp.num_actions)
    return trajectories


def _check_step_weights(trajectories: Trajectories, step_weights) -> jax.Array:
    step_weights = jnp.asarray(step_weights)
    shape = (trajectories.num_trajectories, trajectories.max_length)
    if step_weights.ndim != 3 or step_weights.shape[1:] != shape:
        raise InputError(
            "step_weights must have shape (num_problems, num_trajectories, max_length) = "
            f"(K, {shape[0]}, {shape[1]}), got {tuple(step_weights.shape)}"
        )
    if not jnp.issubdtype(step_weights.dtype, jnp.floating):
        step_weights = step_weights.astype(jnp.float32)
    if _is_concrete(step_weights):
        values = np.asarray(step_weights)
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise InputError("step_weights must be finite and non-negative")
        used = np.sum(values * np.asarray(trajectories.mask)[None], axis=(1, 2))
        if np.any(used <= 0):
            empty = int(np.argmin(used))
            raise InputError(
                f"problem {empty} has no demonstration steps (its step_weights are zero on "
                "every real step)"
            )
    return step_weights


@partial(jax.jit, static_argnames=("num_states", "num_actions", "dtype"))
def _counts(states, actions, lengths, step_weights, num_states, num_actions, dtype):
    """Counts and demonstrations per problem; ``step_weights=None`` is one problem of ones
    of ``dtype``."""
    mask = jnp.arange(actions.shape[1])[None, :] < lengths[:, None]
    if step_weights is None:
        step_weights = jnp.ones((1, *actions.shape), dtype)
    weights = step_weights * mask.astype(step_weights.dtype)[None]  # [K, N, T]
    flat = (states[:, :-1] * num_actions + actions).reshape(-1)
    table = jax.ops.segment_sum(
        weights.reshape(weights.shape[0], -1).T, flat, num_segments=num_states * num_actions
    )  # [S*A, K]
    counts = table.reshape(num_states, num_actions, -1)
    # Demonstrations per problem: a trajectory counts by its largest step weight (1 for a
    # trajectory with any 0/1-weighted step).
    demos = jnp.sum(jnp.max(weights, axis=2), axis=1)
    return counts, demos


def state_action_counts(
    mdp: TabularMDP, trajectories: Trajectories, step_weights=None
) -> tuple[jax.Array, jax.Array]:
    """The demonstrations' weighted (state, action) counts, one column per problem.

    Args:
        mdp: gives the state and action ranges and the terminal set.
        trajectories: N padded trajectories (``mask`` marks real steps).
        step_weights: float[K, N, T] non-negative weights of each step for each of K problems
            (e.g. NPBRS's per-skill 0/1 masks over one shared set of trajectories), or
            ``None`` for one problem that uses every real step.

    Returns:
        (counts float[S, A, K], num_demonstrations float[K]); the second is the objective's
        normaliser: each trajectory counts by its largest step weight. Both have the dtype
        of ``step_weights``, or without them that of ``mdp.next_probs`` (float32 unless
        the MDP was made float64 under x64).
    """
    _check_mdp(mdp)
    trajectories = _check_trajectories(mdp, trajectories)
    if step_weights is not None:  # None: one problem, weight 1 on every real step
        step_weights = _check_step_weights(trajectories, step_weights)
    states, actions = trajectories.states, trajectories.actions
    if _is_concrete(trajectories.lengths):
        # Padding past the longest trajectory holds no steps: drop it (to a power of 2, so
        # that few distinct shapes are compiled). Rollouts pad to the MDP's step limit,
        # which can be 50x the demonstrations' length.
        longest = max(int(np.max(np.asarray(trajectories.lengths), initial=1)), 1)
        keep = min(1 << (longest - 1).bit_length(), trajectories.max_length)
        if keep < trajectories.max_length:
            states, actions = states[:, : keep + 1], actions[:, :keep]
            if step_weights is not None:
                step_weights = step_weights[:, :, :keep]
    counts, demos = _counts(
        states, actions, trajectories.lengths, step_weights, mdp.num_states, mdp.num_actions,
        np.dtype(mdp.next_probs.dtype),
    )
    return _check_counts(mdp, counts), demos


def combine_demonstrations(demonstrations) -> tuple[Trajectories, jax.Array]:
    """Stack one `Trajectories` per problem into one set with 0/1 ``step_weights``.

    Args:
        demonstrations: a sequence of K `Trajectories`, problem k's demonstrations.

    Returns:
        (trajectories with sum_k N_k rows padded to the longest, step_weights
        float32[K, sum_k N_k, T] selecting each problem's rows).
    """
    demonstrations = list(demonstrations)
    if not demonstrations:
        raise InputError("no problems given: pass one Trajectories per problem")
    stacked = concatenate_trajectories(demonstrations)  # checks every part is a Trajectories
    max_length = stacked.max_length
    sizes = [d.num_trajectories for d in demonstrations]
    owner = np.repeat(np.arange(len(sizes)), sizes)
    step_weights = (owner[None, :] == np.arange(len(sizes))[:, None]).astype(np.float32)
    step_weights = np.broadcast_to(step_weights[:, :, None], (*step_weights.shape, max_length))
    return stacked, jnp.asarray(step_weights)


# --------------------------------------------------------------------------------------------
# Likelihood, gradient, feature expectations.


def _log_likelihoods(mdp, features, weights, counts, config: SoftVIConfig):
    rewards = features @ weights.T  # [S, K]
    soft = _soft_values(mdp, rewards, config)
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
    _check_mdp(mdp)
    features = _check_features(mdp, features)
    single = np.ndim(weights) == 1
    weights = _check_weights(weights, features.shape[1])
    if single and np.ndim(counts) == 2:
        counts = jnp.asarray(counts)[..., None]
    counts = _check_counts(mdp, counts)
    if counts.shape[2] != weights.shape[0]:
        raise InputError(
            f"counts has {counts.shape[2]} problems but weights has {weights.shape[0]}"
        )
    return features, weights, counts, single


def log_likelihood(mdp: TabularMDP, features, weights, counts, config: SoftVIConfig) -> jax.Array:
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
    mdp: TabularMDP, features, weights, counts, config: SoftVIConfig
) -> tuple[jax.Array, jax.Array]:
    """L(w_k) and dL/dw_k for each problem: (float[K], float[K, d]); unbatched for float[d]."""
    features, weights, counts, single = _prepare(mdp, features, weights, counts)
    ll, grad = _value_and_grad_jit(mdp, features, weights, counts, config)
    return (ll[0], grad[0]) if single else (ll, grad)


def log_policies(mdp: TabularMDP, features, weights, config: SoftVIConfig) -> jax.Array:
    """log pi_k(a | s) of R_k = phi w_k: float[S, A, K] (batch-last) for weights float[K, d].

    This is NPBRS's emission table: log p(a_t | s_t, z_t = k) = log_policies[s_t, a_t, k].
    float[d] weights give float[S, A].
    """
    _check_mdp(mdp)
    features = _check_features(mdp, features)
    single = np.ndim(weights) == 1
    weights = _check_weights(weights, features.shape[1])
    out = _soft_values_jit(mdp, features @ weights.T, config).log_policy
    return out[..., 0] if single else out


def log_policies_and_values(mdp: TabularMDP, features, weights, config: SoftVIConfig,
                            initial_values=None) -> tuple[jax.Array, jax.Array]:
    """(log pi float[S, A, K], V float[S, K]) of R_k = phi w_k for weights float[K, d].

    `log_policies` and the soft values, with soft value iteration started from
    ``initial_values`` (float[S, K], e.g. the values of nearby weights) instead of zeros:
    the fixed point is the same (to the tolerance), reached in fewer sweeps. Not
    differentiable (use `soft_value_iteration` for gradients).
    """
    _check_mdp(mdp)
    features = _check_features(mdp, features)
    weights = _check_weights(weights, features.shape[1])
    if initial_values is None:
        initial_values = jnp.zeros((mdp.num_states, weights.shape[0]), features.dtype)
    return _log_policies_and_values_jit(mdp, features @ weights.T, jnp.asarray(initial_values),
                                        config)


@partial(jax.jit, static_argnames=("config",))
def _log_policies_and_values_jit(mdp, rewards, initial_values, config: SoftVIConfig):
    q, v = _solve_soft(config, mdp, rewards, initial_values.astype(rewards.dtype))
    log_policy = config.inverse_temperature * (q - v[:, None, :])
    uniform = -jnp.log(jnp.asarray(mdp.num_actions, dtype=log_policy.dtype))
    return jnp.where(mdp.terminal[:, None, None], uniform, log_policy), v


def expected_arrival_counts(
    mdp: TabularMDP, log_policy, sources, discount: float, tolerance: float = 1e-6,
    max_iterations: int = 10_000,
) -> jax.Array:
    """Expected discounted arrivals under a policy started from (signed) source masses.

    E(x) = sum_{t >= 0} gamma^t Pr(s_{t+1} = x), the chain started from ``sources`` and
    stopped on entering a terminal state; with ``discount=1`` this is the expected number
    of visits (finite when the policy terminates with probability 1).

    Args:
        mdp: dynamics and terminal set.
        log_policy: float[S, A, K] (or float[S, A]).
        sources: float[S, K] (or float[S]) start masses; terminal entries are ignored.
        discount: gamma in [0, 1].
        tolerance, max_iterations: the fixed-point loop's relative tolerance and cap.

    Returns:
        float[S, K] (float[S] for unbatched inputs).
    """
    _check_mdp(mdp)
    if not 0.0 <= float(discount) <= 1.0:
        raise InputError(f"discount must lie in [0, 1], got {discount}")
    log_policy, sources = jnp.asarray(log_policy), jnp.asarray(sources)
    single = log_policy.ndim == 2
    if single:
        log_policy, sources = log_policy[..., None], sources[..., None]
    if log_policy.shape[:2] != (mdp.num_states, mdp.num_actions) or sources.shape != (
        mdp.num_states, log_policy.shape[2],
    ):
        raise InputError(
            f"log_policy must be (S, A, K) = ({mdp.num_states}, {mdp.num_actions}, K) and "
            f"sources (S, K); got {tuple(log_policy.shape)} and {tuple(sources.shape)}"
        )
    out = _expected_arrivals_jit(
        mdp, log_policy, sources, float(discount), float(tolerance), int(max_iterations)
    )
    return out[..., 0] if single else out


@partial(jax.jit, static_argnames=("discount", "tolerance", "max_iterations"))
def _expected_arrivals_jit(mdp, log_policy, sources, discount, tolerance, max_iterations):
    pi = jnp.where(mdp.terminal[:, None, None], 0.0, jnp.exp(log_policy))
    # The occupancy loop only reads discount, tolerance and max_iterations from its config;
    # a discount of 1 is allowed here (the policy's termination makes the series finite).
    settings = _LoopSettings(discount, tolerance, max_iterations)
    occupancy = _occupancy(settings, mdp, pi, sources)
    return _arrivals(mdp, pi * occupancy[:, None, :])


def feature_expectations(
    mdp: TabularMDP, features, weights, counts, config: SoftVIConfig, feature_matching=False
) -> tuple[jax.Array, jax.Array]:
    """The two halves of the causal MaxEnt gradient, dL/dw = tau (demonstrated - expected).

    With ``feature_matching=True`` the expected counts are undiscounted, from the start
    states (Ziebart's feature-matching gradient, see `MaxEntConfig.gradient`).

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
    soft = _soft_values(mdp, features @ weights.T, config)
    pi = _policy(mdp, soft.q_values, soft.values, config.inverse_temperature)
    arrivals = _arrivals(mdp, counts)  # nu, [S, K]
    visits = jnp.sum(counts, axis=1)  # rho, [S, K]
    discount = 1.0 if feature_matching else config.discount
    loop = _LoopSettings(discount, config.tolerance, config.max_iterations)
    occupancy = _occupancy(loop, mdp, pi, visits - discount * arrivals)
    expected = _arrivals(mdp, pi * occupancy[:, None, :])
    return (features.T @ arrivals).T, (features.T @ expected).T


# --------------------------------------------------------------------------------------------
# Fitting.


def learning_rate(config: MaxEntConfig, step):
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
def _fit(mdp, features, counts, num_demonstrations, initial_weights, initial_values,
         config: MaxEntConfig):
    soft = config.soft_vi
    tau = soft.inverse_temperature
    # The fit runs in the widest dtype of its inputs (all float32 unless some were made
    # float64 under x64), so that no step turns a float32 carry into a float64 one.
    dtype = jnp.result_type(initial_weights, features, counts, num_demonstrations,
                            mdp.next_probs)
    initial_weights = initial_weights.astype(dtype)
    scale = 1.0 / num_demonstrations[:, None]  # per-demonstration objective
    # The gradient's data terms (see the module docstring) do not change with w.
    demonstrated = _arrivals(mdp, counts)  # nu
    # Exact: c = rho - gamma nu, occupancy discounted by gamma. Feature matching: the same
    # with gamma = 1 in this pass only, where c telescopes to the start states.
    occupancy_discount = soft.discount if config.gradient == "exact" else 1.0
    loop = _LoopSettings(occupancy_discount, soft.tolerance, soft.max_iterations)
    source = jnp.sum(counts, axis=1) - occupancy_discount * demonstrated

    def objective_gradient(weights, values, occupancy):
        # The custom VJP's gradient written out, with both fixed points warm-started from
        # the previous step's (a small step barely moves them).
        rewards = features @ weights.T
        q, v = _solve_soft(soft, mdp, rewards, values)
        ll = jnp.sum(counts * tau * (q - v[:, None, :]), axis=(0, 1))
        pi = _policy(mdp, q, v, tau)
        occupancy = _occupancy(loop, mdp, pi, source, occupancy)
        reward_grad = tau * (demonstrated - _arrivals(mdp, pi * occupancy[:, None, :]))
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
        values=(jnp.zeros((mdp.num_states, num_problems), dtype) if initial_values is None
                else initial_values.astype(dtype)),
        occupancy=jnp.where(mdp.terminal[:, None], 0.0, source).astype(dtype),
        log_likelihood=jnp.zeros(num_problems, dtype),
        gradient_max_abs=jnp.full(num_problems, jnp.inf, dtype),
        iterations=jnp.zeros(num_problems, jnp.int32),
        converged=jnp.zeros(num_problems, bool),
        sweep=jnp.int32(0),
    )
    state = jax.lax.while_loop(cond, body, start)
    # The likelihood at the weights actually returned.
    q, v = _solve_soft(soft, mdp, features @ state.weights.T, state.values)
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


def maxent_steps(mdp: TabularMDP, features, counts, num_demonstrations, weights, log_policy,
                 values, config: MaxEntConfig, num_steps: int, moving=None,
                 occupancy=None) -> MaxEntSteps:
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
    demonstrated = _arrivals(mdp, counts)  # nu
    loop = _LoopSettings(soft.discount, soft.tolerance, soft.max_iterations)
    source = jnp.sum(counts, axis=1) - soft.discount * demonstrated
    moving = jnp.ones(weights.shape[0], bool) if moving is None else moving
    occupancy = jnp.where(live[:, None], source, 0.0) if occupancy is None else occupancy
    # The loop carries every table in one dtype, the widest of the inputs' (float32 and
    # float64 mixed under x64 would otherwise change a carry's dtype).
    dtype = jnp.result_type(weights, log_policy, values, occupancy, features, counts,
                            num_demonstrations, mdp.next_probs)
    weights, log_policy, values, occupancy = (
        x.astype(dtype) for x in (weights, log_policy, values, occupancy))
    uniform = -jnp.log(jnp.asarray(mdp.num_actions, dtype=log_policy.dtype))

    def step(_, carry):
        weights, log_policy, values, occupancy = carry
        pi = jnp.where(live[:, None, None], jnp.exp(log_policy), 0.0)
        occupancy = _occupancy(loop, mdp, pi, source, occupancy)
        reward_grad = tau * (demonstrated - _arrivals(mdp, pi * occupancy[:, None, :]))
        grad = (features.T @ reward_grad).T
        if config.prior_std is not None:
            grad = grad - weights / config.prior_std**2
        weights = jnp.where(moving[:, None], weights + config.learning_rate * grad * scale,
                            weights)
        q, values = _solve_soft(soft, mdp, features @ weights.T, values)
        log_policy = jnp.where(live[:, None, None], tau * (q - values[:, None, :]), uniform)
        return weights, log_policy, values, occupancy

    # a loop, not an unrolled sequence: one compiled step however many are taken
    carry = jax.lax.fori_loop(0, num_steps, step, (weights, log_policy, values, occupancy))
    return MaxEntSteps(*carry)


def maxent_irl_from_counts(
    mdp: TabularMDP,
    features,
    counts,
    num_demonstrations,
    config: MaxEntConfig,
    initial_weights=None,
    initial_values=None,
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
    _check_mdp(mdp)
    if not isinstance(config, MaxEntConfig):
        raise InputError(f"config must be a MaxEntConfig, got {type(config).__name__}")
    features = _check_features(mdp, features)
    counts = _check_counts(mdp, counts)
    num_problems = counts.shape[2]
    if initial_weights is None:
        initial_weights = jnp.zeros((num_problems, features.shape[1]), features.dtype)
    initial_weights = _check_weights(initial_weights, features.shape[1], "initial_weights")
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
    if _is_concrete(num_demonstrations) and not np.all(np.asarray(num_demonstrations) > 0):
        raise InputError("num_demonstrations must be positive")
    if initial_values is not None:
        initial_values = jnp.asarray(initial_values)
        if initial_values.shape != (mdp.num_states, num_problems):
            raise InputError(f"initial_values must have shape ({mdp.num_states}, "
                             f"{num_problems}), got {tuple(initial_values.shape)}")
    return _fit(mdp, features, counts, num_demonstrations, initial_weights, initial_values,
                config)


def maxent_irl(
    mdp: TabularMDP,
    features,
    demonstrations: Trajectories,
    config: MaxEntConfig,
    *,
    step_weights=None,
    initial_weights=None,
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
