"""The linear solvers of soft planning (`npbrs.rl._linear_solve`): blocked occupancy sweeps
against plain ones, and the column BiCGSTAB against JAX's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npbrs.envs import TabularMDP
from npbrs.rl._linear_solve import bicgstab_columns, blocked_sweeps, fixed_point_loop
from npbrs.rl.soft import OccupancySettings, arrival_mass


def ring_mdp(n: int = 30) -> TabularMDP:
    """States 0..n-1 on a ring (actions: forward, back, exit), state n terminal."""
    next_states = np.full((n + 1, 3, 1), n)
    for s in range(n):
        next_states[s, :2, 0] = [(s + 1) % n, (s - 1) % n]
    terminal = np.arange(n + 1) == n
    return TabularMDP.create(next_states, np.ones(next_states.shape), 0.0, terminal,
                             np.arange(n + 1) == 0)  # fmt: skip


def ring_sweeps_float64(n, exit_prob, source, sweeps=None):
    """D after ``sweeps`` sweeps D <- c + M D from D = c (or the fixed point), in float64."""
    move = np.zeros((n + 1, n + 1))
    for s in range(n):
        move[(s + 1) % n, s] += (1 - exit_prob) / 2
        move[(s - 1) % n, s] += (1 - exit_prob) / 2
    if sweeps is None:
        return np.linalg.solve(np.eye(n + 1) - move, source)
    occupancy = source.copy()
    for _ in range(sweeps):
        occupancy = source + move @ occupancy
    return occupancy


@pytest.mark.parametrize("exit_prob, max_iterations", [(0.0, 3000), (0.003, 20_000)])
def test_blocked_occupancy_sweeps_agree_with_plain_sweeps(exit_prob, max_iterations):
    """The blocked loop (small MDPs, once plain sweeps are slow) returns the plain loop's
    answer: the same iterate when the chain never stops (the loop runs to its cap), and an
    answer at least as converged when it stops slowly."""
    n, tolerance = 30, 1e-6
    mdp = ring_mdp(n)
    pi = np.full((n + 1, 3), (1 - exit_prob) / 2)
    pi[:, 2], pi[n] = exit_prob, 0.0
    pi = jnp.asarray(np.repeat(pi[..., None], 2, axis=2), jnp.float32)
    source = np.zeros((n + 1, 2))
    source[0, 0], source[[3, 17], 1] = 1.0, [2.0, 0.5]
    live = ~mdp.terminal[:, None]
    settings = OccupancySettings(1.0, tolerance, max_iterations)

    def sweep(occupancy):
        return source + jnp.where(live, arrival_mass(mdp, pi * occupancy[:, None, :]), 0.0)

    start = jnp.asarray(source, jnp.float32)
    plain, _, plain_sweeps = jax.jit(
        lambda: fixed_point_loop(sweep, start, tolerance, max_iterations)
    )()
    not_done, no_sweeps = jnp.bool_(False), jnp.int32(0)
    blocked = jax.jit(
        lambda: blocked_sweeps(settings, mdp, pi, start, sweep, start, not_done, no_sweeps)
    )()
    if exit_prob == 0.0:  # never stops: both are D after max_iterations sweeps
        assert int(plain_sweeps) == max_iterations
        expected = np.stack(
            [ring_sweeps_float64(n, 0.0, source[:, k], max_iterations) for k in range(2)], 1
        )
        # (float32 sums of 3000 sweeps: good to about 1e-5 either way)
        plain_error = np.max(np.abs(np.asarray(plain) - expected)) / np.max(expected)
        blocked_error = np.max(np.abs(np.asarray(blocked) - expected)) / np.max(expected)
        assert plain_error < 2e-5 and blocked_error < 2e-5, (plain_error, blocked_error)
    else:
        assert 1000 < int(plain_sweeps) < max_iterations
        exact = np.stack([ring_sweeps_float64(n, exit_prob, source[:, k]) for k in range(2)], 1)
        plain_error = np.max(np.abs(np.asarray(plain) - exact))
        blocked_error = np.max(np.abs(np.asarray(blocked) - exact))
        assert plain_error < 1e-3 * np.max(exact)
        assert blocked_error <= plain_error * 1.001 + 1e-5 * np.max(exact)


def test_guarded_bicgstab_is_jax_bicgstab_until_it_diverges():
    from jax.scipy.sparse.linalg import bicgstab

    rng = np.random.default_rng(5)
    matrix = jnp.asarray(np.eye(40) + 0.3 * rng.normal(size=(40, 40)) / np.sqrt(40), jnp.float32)
    b = jnp.asarray(rng.normal(size=40), jnp.float32)

    def operator(x):
        return matrix @ x

    # Two columns solved together (one system twice): each is jax's iteration.
    columns = jnp.stack([b, b], axis=1)
    ours = jax.jit(lambda: bicgstab_columns(operator, columns, columns, 1e-6, 1000))()
    theirs = jax.jit(lambda: bicgstab(operator, b, x0=b, tol=1e-6, maxiter=1000)[0])()
    for column in range(2):  # the same iterates, up to the order of float32 sums
        np.testing.assert_allclose(ours[:, column], theirs, rtol=1e-5, atol=1e-6)
    assert float(jnp.max(jnp.abs(operator(ours) - columns))) < 1e-4
    # A singular system, where the residual grows until it overflows (jax's ends in NaN):
    # stopped while still finite.
    singular = jnp.asarray(np.eye(40) - np.roll(np.eye(40), 1, axis=0), jnp.float32)
    x = jax.jit(
        lambda: bicgstab_columns(lambda v: singular @ v, b[:, None], b[:, None], 1e-6, 10_000)
    )()
    assert bool(jnp.all(jnp.isfinite(x)))
