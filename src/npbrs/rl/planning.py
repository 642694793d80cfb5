"""Exact planning on a `TabularMDP`: value iteration and optimal step counts."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError

__all__ = ["PlanningResult", "value_iteration", "q_backup", "steps_to_goal", "optimal_steps"]


class PlanningResult(NamedTuple):
    """values: float[S]; q_values: float[S, A]; policy: int[S] (greedy, first maximum)."""

    values: jax.Array
    q_values: jax.Array
    policy: jax.Array


def q_backup(mdp: TabularMDP, values: jax.Array, discount: float) -> jax.Array:
    """Q(s, a) = sum_b p(b|s,a) [r(s,a,b) + discount * V(next(s,a,b))], 0 at terminal s.

    ``values`` may carry trailing batch axes: float[S, ...] -> float[S, A, ...].
    """
    next_values = values[mdp.next_states]  # [S, A, B, ...]
    extra = (None,) * (values.ndim - 1)
    probs = mdp.next_probs[(..., *extra)]
    rewards = mdp.rewards[(..., *extra)]
    q = jnp.sum(probs * (rewards + discount * next_values), axis=2)
    return jnp.where(mdp.terminal[(slice(None), None, *extra)], 0.0, q)


def _check_discount(discount: float, allow_one: bool = False) -> float:
    discount = float(discount)
    upper_ok = discount <= 1.0 if allow_one else discount < 1.0
    if not (0.0 <= discount and upper_ok):
        raise InputError(f"discount must lie in [0, 1{']' if allow_one else ')'}, got {discount}")
    return discount


@partial(jax.jit, static_argnames=("max_iterations",))
def _value_iteration(mdp, discount, tolerance, max_iterations):
    def body(carry):
        values, _, i = carry
        new = jnp.max(q_backup(mdp, values, discount), axis=1)
        return new, jnp.max(jnp.abs(new - values)), i + 1

    def cond(carry):
        _, delta, i = carry
        return (delta > tolerance) & (i < max_iterations)

    dtype = mdp.rewards.dtype
    values0 = jnp.zeros(mdp.num_states, dtype=dtype)
    values, _, _ = jax.lax.while_loop(cond, body, (values0, jnp.asarray(jnp.inf, dtype), 0))
    q = q_backup(mdp, values, discount)
    return PlanningResult(values, q, jnp.argmax(q, axis=1).astype(jnp.int32))


def value_iteration(
    mdp: TabularMDP, discount: float, tolerance: float = 1e-6, max_iterations: int = 10_000
) -> PlanningResult:
    """Optimal values, Q-values and a greedy policy by value iteration (discount < 1)."""
    discount = _check_discount(discount)
    dtype = mdp.rewards.dtype
    return _value_iteration(
        mdp, jnp.asarray(discount, dtype), jnp.asarray(tolerance, dtype), max_iterations
    )


def steps_to_goal(mdp: TabularMDP, max_iterations: int | None = None) -> np.ndarray:
    """float[S]: the least expected number of steps from each state to a terminal state.

    Stochastic-shortest-path value iteration, D(s) = 1 + min_a E[D(s')], D = 0 on terminal
    states; ``inf`` where no policy reaches the terminal set.
    """
    next_states = np.asarray(mdp.next_states)
    probs = np.asarray(mdp.next_probs)
    terminal = np.asarray(mdp.terminal)
    num_states = terminal.shape[0]
    # States that can reach the terminal set at all (backward search on the support graph).
    can_reach = terminal.copy()
    support = probs > 0
    while True:
        grown = can_reach | np.any(can_reach[next_states] & support, axis=(1, 2))
        if np.array_equal(grown, can_reach):
            break
        can_reach = grown
    steps = np.where(can_reach, 0.0, np.inf)
    steps[terminal] = 0.0
    max_iterations = max_iterations or 100 * num_states
    for _ in range(max_iterations):
        expected = np.sum(np.where(support, probs * steps[next_states], 0.0), axis=2)
        new = np.where(terminal, 0.0, 1.0 + expected.min(axis=1))
        new = np.where(can_reach, new, np.inf)
        if np.allclose(new, steps, rtol=0.0, atol=1e-9):
            break
        steps = new
    return steps


def optimal_steps(mdp: TabularMDP) -> float:
    """Expected optimal number of steps to the goal from the task's start distribution."""
    steps = steps_to_goal(mdp)
    start = np.asarray(mdp.start_probs)
    used = start > 0
    if np.any(np.isinf(steps[used])):
        return float("inf")
    return float(np.sum(start[used] * steps[used]))
