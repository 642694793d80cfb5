"""Demonstrations as (state, action) counts, the only way they enter causal MaxEnt IRL.

The counts are n[s, a] = sum_{i,t} m_{i,t} [s_{i,t} = s, a_{i,t} = a], with m the mask of
real steps times optional per-problem step weights (NPBRS passes one 0/1 weight row per
skill), one column per problem: float[S, A, K].
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.rl.checks import check_mdp, is_concrete
from npbrs.rl.trajectories import Trajectories, concatenate_trajectories

__all__ = ["state_action_counts", "combine_demonstrations"]


def _check_trajectories(mdp: TabularMDP, trajectories) -> Trajectories:
    if not isinstance(trajectories, Trajectories):
        raise InputError(
            f"demonstrations must be a Trajectories, got {type(trajectories).__name__} "
            "(build one with npbrs.rl.trajectories_from_lists)"
        )
    if is_concrete(*trajectories):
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
    if is_concrete(step_weights):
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


def check_counts(mdp: TabularMDP, counts: ArrayLike) -> jax.Array:
    """float[S, A, K] counts, finite, non-negative and none at terminal states."""
    counts = jnp.asarray(counts)
    if not jnp.issubdtype(counts.dtype, jnp.floating):
        counts = counts.astype(jnp.float32)
    expected = (mdp.num_states, mdp.num_actions)
    if counts.ndim != 3 or counts.shape[:2] != expected:
        raise InputError(
            f"counts must have shape (num_states={expected[0]}, num_actions={expected[1]}, "
            f"num_problems), got {tuple(counts.shape)}"
        )
    if is_concrete(counts, mdp.terminal):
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
    mdp: TabularMDP, trajectories: Trajectories, step_weights: ArrayLike | None = None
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
    check_mdp(mdp)
    trajectories = _check_trajectories(mdp, trajectories)
    if step_weights is not None:  # None: one problem, weight 1 on every real step
        step_weights = _check_step_weights(trajectories, step_weights)
    states, actions = trajectories.states, trajectories.actions
    if is_concrete(trajectories.lengths):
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
        states,
        actions,
        trajectories.lengths,
        step_weights,
        mdp.num_states,
        mdp.num_actions,
        np.dtype(mdp.next_probs.dtype),
    )
    return check_counts(mdp, counts), demos


def combine_demonstrations(
    demonstrations: Iterable[Trajectories],
) -> tuple[Trajectories, jax.Array]:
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
