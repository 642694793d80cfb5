"""The iterative solvers behind `npbrs.rl.soft`: the relative-change fixed-point loop,
BiCGSTAB on many columns at once and blocked sweeps for slowly converging linear chains.

Private to soft planning (only `npbrs.rl.soft` imports it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def fixed_point_tolerance(tolerance: float, dtype=jnp.float32) -> float:
    """The relative tolerance every fixed-point test applies: ``tolerance``, raised to
    ``_PRECISION_FLOOR`` machine epsilons of ``dtype`` (a relative change below a few
    rounding errors is not reachable in that precision, and such a test ran its loop to
    the cap)."""
    return max(float(tolerance), _PRECISION_FLOOR * float(jnp.finfo(dtype).eps))


def converged(new, old, tolerance):
    """The fixed-point test: max |new - old| <= tolerance * max(1, max |new|)."""
    tolerance = fixed_point_tolerance(tolerance, new.dtype)
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(new)))
    return jnp.max(jnp.abs(new - old)) <= tolerance * scale


#: The smallest relative tolerance a fixed-point test uses, in units of the machine epsilon
#: (about 3.8e-6 in float32): soft values carry rounding errors of a few eps times their
#: scale, so a finer test never passes.
_PRECISION_FLOOR = 32


def fixed_point_loop(step, start, tolerance, max_iterations):
    """Iterate ``x <- step(x)`` from ``start`` until a relative change <= tolerance.

    Returns (x, converged, sweeps). (One sweep per loop iteration: unrolling several sweeps
    per convergence test ran 2x slower under XLA on the CPU.)
    """

    def body(carry):
        x, _, i = carry
        new = step(x)
        return new, converged(new, x, tolerance), i + 1

    def cond(carry):
        _, done, i = carry
        return ~done & (i < max_iterations)

    return jax.lax.while_loop(cond, body, (start, jnp.bool_(False), jnp.int32(0)))


def fixed_point(step, start, tolerance, max_iterations):
    """`fixed_point_loop`'s iterate only."""
    return fixed_point_loop(step, start, tolerance, max_iterations)[0]


# Sweeps per loop iteration of `blocked_sweeps`: a power of 2 (powers are found by doubling).
BLOCK_SWEEPS = 32


def blocked_sweeps(config, mdp, pi, source, sweep, occupancy, done, sweeps):
    """Continue ``D <- source + M D`` (``sweep``) from ``occupancy`` after ``sweeps`` sweeps
    (returned as it is if ``done``, the plain loop's test, holds).

    The same loop with the same test, but ``BLOCK_SWEEPS`` sweeps per loop iteration: one
    ordinary sweep D_{n+1}, tested exactly as in `fixed_point_loop` (and returned if it
    passes), then a jump to D_{n+m} = D_n + (sum_{t<m} M^t) (D_{n+1} - D_n), with the
    dense float[K, S, S] sum of powers found by doubling (written on the increment, the
    jump rounds like m plain sweeps do; applied to D_n itself, a rounded M^m compounds
    over the blocks). So the test is applied every ``BLOCK_SWEEPS`` sweeps: the loop may
    stop up to ``BLOCK_SWEEPS - 1`` sweeps later than the plain loop (nearer the fixed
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
        # sweep; returns sum_{t<m} M^t for m = BLOCK_SWEEPS. (The scatter adds into the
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
        doublings = BLOCK_SWEEPS.bit_length() - 1
        for d in range(doublings):
            total = total + jnp.matmul(power, total)
            if d + 1 < doublings:
                power = jnp.matmul(power, power)
        return total, jnp.bool_(True)

    empty = jnp.zeros((batch, num_states, num_states), dtype)
    total, _ = jax.lax.while_loop(lambda carry: ~carry[1] & ~done, build, (empty, jnp.bool_(False)))

    def body(carry):
        x, _, i = carry
        new = sweep(x)
        done = converged(new, x, config.tolerance)
        jump = ~done & (i + BLOCK_SWEEPS <= config.max_iterations)
        jumped = x + jnp.einsum("kxs,sk->xk", total, new - x)
        return (
            jnp.where(jump, jumped, new),
            done,
            i + jnp.where(jump, BLOCK_SWEEPS, 1).astype(i.dtype),
        )

    def cond(carry):
        _, done, i = carry
        return ~done & (i < config.max_iterations)

    return jax.lax.while_loop(cond, body, (occupancy, done, sweeps))[0]


def bicgstab_columns(operator, b, x0, tolerance, max_iterations):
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
