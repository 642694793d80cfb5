"""Soft (maximum-entropy) planning on a `TabularMDP` for batches of state rewards: soft value
iteration, its exact gradient, and the occupancy of soft policies.

**Model.** A state reward R(s) is collected on *arrival*: the step s -a-> s' earns R(s').
Terminal states are absorbing with value 0 and no actions (the step into a terminal state
still earns its reward, so a goal's reward is identifiable). Soft value iteration in log
space, with discount gamma and inverse temperature tau (the "tau" of docs/design.md §6,
log pi = tau (Q - V)):

    Q(s, a) = sum_b p(b | s, a) [R(s'_b) + gamma V(s'_b)]            s non-terminal
    V(s)    = (1 / tau) logsumexp_a tau Q(s, a)                      s non-terminal
    V(s) = Q(s, .) = 0                                               s terminal
    log pi(a | s) = tau (Q(s, a) - V(s))    (uniform, -log A, at terminal states)

Because R(s) + const changes which path lengths are preferred, the level of R is identified
too (there is no free additive constant with terminal states). `log_policies` of linear
rewards R = phi w are the NPBRS emission table; `npbrs.irl.maxent` fits w.

**Gradient.** `soft_value_iteration` is differentiable in the rewards through a
`jax.custom_vjp`: implicit differentiation of the fixed point, one linear solve of the
occupancy system D = c + gamma P_pi^T D (`solve_occupancy`) per cotangent, so `jax.grad`
of anything built on it is exact and cheap (no unrolled loop is stored).

**Numerics.** Soft VI is modified policy iteration (`solve_soft_bellman`) with the action
axis unrolled in the logsumexp; the occupancy system is solved by BiCGSTAB per column
(sweeps would need thousands of iterations for a diffuse policy at gamma near 1, and stop
early), then polished by sweeps. Where BiCGSTAB cannot help (at gamma = 1 under a policy
that hardly ever terminates, as MaxEnt's feature-matching gradient meets at w = 0:
terminal states are worth 0, so the soft policy avoids them) it is stopped once its
residual diverges, and on MDPs of up to 256 states the sweeps go on in blocks of 32 (a
dense sum of powers of the one-sweep matrix), the same loop with the same test, applied
every 32nd sweep. The solvers are in `npbrs.rl._linear_solve`. Tolerances are relative,
see `SoftVIConfig`.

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
from jax.typing import ArrayLike

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.rl._linear_solve import (
    BLOCK_SWEEPS,
    bicgstab_columns,
    blocked_sweeps,
    converged,
    fixed_point,
    fixed_point_loop,
    fixed_point_tolerance,
)
from npbrs.rl.checks import (
    check_features,
    check_mdp,
    check_rewards,
    check_weights,
)

__all__ = [
    "SoftVIConfig",
    "SoftValues",
    "fixed_point_tolerance",
    "soft_value_iteration",
    "log_policies",
    "log_policies_and_values",
    "expected_arrival_counts",
]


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


# --------------------------------------------------------------------------------------------
# The soft Bellman fixed point (and the dynamics helpers it shares with the occupancy).


def arrival_mass(mdp: TabularMDP, per_state_action: jax.Array) -> jax.Array:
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
        return jax.ops.segment_sum(mass, mdp.next_states.reshape(-1), num_segments=mdp.num_states)
    total = jnp.where(table[:, 0:1] >= 0, mass[table[:, 0]], 0.0)
    for m in range(1, table.shape[1]):
        total = total + jnp.where(table[:, m : m + 1] >= 0, mass[table[:, m]], 0.0)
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


# Policy-evaluation sweeps per improvement step of `solve_soft_bellman` (modified policy iteration).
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


#: Modified policy iteration steps of `solve_soft_bellman` before it falls back on value iteration.
_MPI_STEPS = 32


def solve_soft_bellman(
    config: SoftVIConfig,
    mdp: TabularMDP,
    rewards: jax.Array,
    start: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(Q float[S, A, K], V float[S, K]) at the soft-Bellman fixed point, from V = start.

    ``rewards`` float[S, K]; ``start`` float[S, K] (zeros when None).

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
        done = converged(improved, values, config.tolerance)
        pi = jnp.where(live[:, None], jnp.exp(tau * (q - improved[:, None, :])), 0.0)
        pi_by_action = [pi[:, a] for a in range(mdp.num_actions)]
        reward_pi = 0.0
        for a, pi_a in enumerate(pi_by_action):
            reward_pi = reward_pi + pi_a * (expected_rewards[a] - (q[:, a] - improved))

        def evaluation_sweep(_, w):
            total = reward_pi
            for pi_a, next_w in zip(pi_by_action, _expected_next_by_action(mdp, w), strict=True):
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
        lambda carry: ~carry[1] & (carry[2] < config.max_iterations),
        body,
        (start, jnp.bool_(False), jnp.int32(0)),
    )
    return improve(values)


def soft_policy(mdp: TabularMDP, q: jax.Array, v: jax.Array, tau: float | jax.Array) -> jax.Array:
    """pi(a|s) float[S, A, K], zero rows at terminal states (they take no action).

    ``q`` float[S, A, K], ``v`` float[S, K]; ``tau`` the inverse temperature.
    """
    pi = jnp.exp(tau * (q - v[:, None, :]))
    return jnp.where(mdp.terminal[:, None, None], 0.0, pi)


# --------------------------------------------------------------------------------------------
# The occupancy of a soft policy: the linear system of the gradient and of expected counts.


class OccupancySettings(NamedTuple):
    """What `solve_occupancy` reads of its config, where the discount may be 1."""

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
            mdp,
            (mass.reshape(num_states, num_actions * num_branches, -1) * x[:, None, :]).reshape(
                mass.shape
            ),
        )
    weights = [
        jnp.where(table[:, m : m + 1] >= 0, mass[table[:, m]], 0.0) for m in range(table.shape[1])
    ]
    sources = [
        jnp.maximum(table[:, m], 0) // (num_actions * num_branches) for m in range(table.shape[1])
    ]

    def push(x):
        total = weights[0] * x[sources[0]]
        for weight, source in zip(weights[1:], sources[1:], strict=True):
            total = total + weight * x[source]
        return total

    return push


# BiCGSTAB's cap. It converges in tens of iterations or not at all: in float32 it can
# stagnate just above the tolerance, and then ran to max_iterations (10^4 iterations, ten
# seconds of a sweep); the sweeps after it finish the solve to the same tolerance.
_KRYLOV_ITERATIONS = 200

# Blocked sweeps of the occupancy loop (see `blocked_sweeps`): used for MDPs with at most
# _BLOCKED_MAX_STATES states once _PLAIN_SWEEPS plain sweeps have not converged.
_BLOCKED_MAX_STATES = 256
_PLAIN_SWEEPS = 256


def solve_occupancy(
    config: SoftVIConfig | OccupancySettings,
    mdp: TabularMDP,
    pi: jax.Array,
    source: jax.Array,
    start: jax.Array | None = None,
) -> jax.Array:
    """D = source + gamma P_pi^T D on non-terminal states (terminal entries 0): float[S, K].

    ``config`` supplies discount (1 is allowed when pi terminates), tolerance and
    max_iterations; ``pi`` is float[S, A, K], ``source`` float[S, K] and ``start``
    (float[S, K]) a warm start. The system is linear, so it is solved by
    BiCGSTAB, all columns at once (`bicgstab_columns`): plain sweeps converge at the rate
    of pi's survival probability (thousands of sweeps for a diffuse policy at discount 1)
    and their change-per-sweep test stops far from the solution; a few sweeps then polish
    the Krylov answer (and stand in for it, column by column, should BiCGSTAB break down or
    diverge). If those sweeps have not converged after ``_PLAIN_SWEEPS``, MDPs of at most
    ``_BLOCKED_MAX_STATES`` states go on with `blocked_sweeps` (the answer of the plain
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

    x = bicgstab_columns(
        operator, source, start, config.tolerance, min(config.max_iterations, _KRYLOV_ITERATIONS)
    )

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
        and config.max_iterations > _PLAIN_SWEEPS + BLOCK_SWEEPS
    )
    if not blocked:
        return fixed_point(sweep, krylov, config.tolerance, config.max_iterations)
    # Plain sweeps first; only if they have not converged after _PLAIN_SWEEPS (the chain
    # hardly terminates under pi, typically discount 1 and an almost non-terminating
    # policy) go on in blocks of BLOCK_SWEEPS sweeps at once.
    occupancy, done, sweeps = fixed_point_loop(sweep, krylov, config.tolerance, _PLAIN_SWEEPS)
    return jax.lax.cond(
        done,
        lambda: occupancy,
        lambda: blocked_sweeps(config, mdp, pi, source, sweep, occupancy, done, sweeps),
    )


# --------------------------------------------------------------------------------------------
# Soft value iteration as a custom VJP: the implicit-function gradient of the fixed point.


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _soft_fixed_point(config: SoftVIConfig, mdp: TabularMDP, rewards: jax.Array):
    return solve_soft_bellman(config, mdp, rewards)


def _soft_fixed_point_fwd(config, mdp, rewards):
    q, v = solve_soft_bellman(config, mdp, rewards)
    return (q, v), (mdp, q, v)


def _soft_fixed_point_bwd(config, residuals, cotangents):
    mdp, q, v = residuals
    q_bar, v_bar = cotangents
    live = ~mdp.terminal
    q_bar = jnp.where(live[:, None, None], q_bar, 0.0)  # Q is constant at terminal states
    pi = soft_policy(mdp, q, v, config.inverse_temperature)
    # Total cotangent on V(s), through V's own output and through every Q that reads V(s').
    source = v_bar + config.discount * arrival_mass(mdp, q_bar)
    lam = solve_occupancy(config, mdp, pi, source)
    rewards_bar = arrival_mass(mdp, q_bar + pi * lam[:, None, :])
    return None, rewards_bar


_soft_fixed_point.defvjp(_soft_fixed_point_fwd, _soft_fixed_point_bwd)


def soft_values(mdp: TabularMDP, rewards: jax.Array, config: SoftVIConfig) -> SoftValues:
    """`soft_value_iteration` of float[S, K] rewards without input checks (for callers
    inside ``jit``)."""
    q, v = _soft_fixed_point(config, mdp, rewards)
    log_policy = config.inverse_temperature * (q - v[:, None, :])
    uniform = -jnp.log(jnp.asarray(mdp.num_actions, dtype=log_policy.dtype))
    log_policy = jnp.where(mdp.terminal[:, None, None], uniform, log_policy)
    return SoftValues(q, v, log_policy)


def soft_value_iteration(mdp: TabularMDP, rewards: ArrayLike, config: SoftVIConfig) -> SoftValues:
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
    check_mdp(mdp)
    rewards = check_rewards(mdp, rewards)
    if rewards.ndim == 1:
        out = _soft_values_jit(mdp, rewards[:, None], config)
        return SoftValues(*(x[..., 0] for x in out))
    return _soft_values_jit(mdp, rewards, config)


_soft_values_jit = jax.jit(soft_values, static_argnames=("config",))


# --------------------------------------------------------------------------------------------
# Linear rewards R = phi w, and expected arrivals.


def log_policies(
    mdp: TabularMDP, features: ArrayLike, weights: ArrayLike, config: SoftVIConfig
) -> jax.Array:
    """log pi_k(a | s) of R_k = phi w_k: float[S, A, K] (batch-last) for weights float[K, d].

    This is NPBRS's emission table: log p(a_t | s_t, z_t = k) = log_policies[s_t, a_t, k].
    ``features`` float[S, d]; float[d] weights give float[S, A].
    """
    check_mdp(mdp)
    features = check_features(mdp, features)
    single = np.ndim(weights) == 1
    weights = check_weights(weights, features.shape[1])
    out = _soft_values_jit(mdp, features @ weights.T, config).log_policy
    return out[..., 0] if single else out


def log_policies_and_values(
    mdp: TabularMDP,
    features: ArrayLike,
    weights: ArrayLike,
    config: SoftVIConfig,
    initial_values: ArrayLike | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(log pi float[S, A, K], V float[S, K]) of R_k = phi w_k for weights float[K, d].

    ``features`` float[S, d]. `log_policies` and the soft values, with soft value iteration
    started from ``initial_values`` (float[S, K], e.g. the values of nearby weights) instead
    of zeros:
    the fixed point is the same (to the tolerance), reached in fewer sweeps. Not
    differentiable (use `soft_value_iteration` for gradients).
    """
    check_mdp(mdp)
    features = check_features(mdp, features)
    weights = check_weights(weights, features.shape[1])
    if initial_values is None:
        initial_values = jnp.zeros((mdp.num_states, weights.shape[0]), features.dtype)
    return _log_policies_and_values_jit(
        mdp, features @ weights.T, jnp.asarray(initial_values), config
    )


@partial(jax.jit, static_argnames=("config",))
def _log_policies_and_values_jit(mdp, rewards, initial_values, config: SoftVIConfig):
    q, v = solve_soft_bellman(config, mdp, rewards, initial_values.astype(rewards.dtype))
    log_policy = config.inverse_temperature * (q - v[:, None, :])
    uniform = -jnp.log(jnp.asarray(mdp.num_actions, dtype=log_policy.dtype))
    return jnp.where(mdp.terminal[:, None, None], uniform, log_policy), v


def expected_arrival_counts(
    mdp: TabularMDP,
    log_policy: ArrayLike,
    sources: ArrayLike,
    discount: float,
    tolerance: float = 1e-6,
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
    check_mdp(mdp)
    if not 0.0 <= float(discount) <= 1.0:
        raise InputError(f"discount must lie in [0, 1], got {discount}")
    log_policy, sources = jnp.asarray(log_policy), jnp.asarray(sources)
    single = log_policy.ndim == 2
    if single:
        log_policy, sources = log_policy[..., None], sources[..., None]
    if log_policy.shape[:2] != (mdp.num_states, mdp.num_actions) or sources.shape != (
        mdp.num_states,
        log_policy.shape[2],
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
    settings = OccupancySettings(discount, tolerance, max_iterations)
    occupancy = solve_occupancy(settings, mdp, pi, sources)
    return arrival_mass(mdp, pi * occupancy[:, None, :])
