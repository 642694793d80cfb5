"""Synthetic demonstrations with a known segmentation, as in the NPBRS paper's experiments.

K expert skills, each the Boltzmann (soft-VI) policy of its own reward; every trajectory
starts in a uniformly random state with a uniformly random skill and, at each step, switches
to a uniformly chosen *other* skill with probability ``switch_prob``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from numpy.typing import ArrayLike as NumpyArrayLike

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.limits import MAX_LENGTH, MAX_TOTAL_STEPS, MAX_TRAJECTORIES, check_int
from npbrs.rl.soft import SoftVIConfig, soft_value_iteration
from npbrs.rl.trajectories import Trajectories

__all__ = ["SyntheticDemonstrations", "goal_rewards", "synthetic_demonstrations"]


class SyntheticDemonstrations(NamedTuple):
    """trajectories; true_modes: int32[N, T] (the skill behind each action); rewards: [K, S]."""

    trajectories: Trajectories
    true_modes: jax.Array
    rewards: jax.Array


def goal_rewards(
    num_states: int, goal_states: NumpyArrayLike, magnitude: float = 5.0
) -> np.ndarray:
    """float[K, S]: skill k earns ``magnitude`` on arriving at ``goal_states[k]`` (int[K],
    distinct), else 0."""
    goal_states = np.asarray(goal_states, int)
    if len(set(goal_states.tolist())) != len(goal_states):
        raise InputError("skills need distinct goal states")
    rewards = np.zeros((len(goal_states), num_states), np.float32)
    rewards[np.arange(len(goal_states)), goal_states] = magnitude
    return rewards


def synthetic_demonstrations(
    key: jax.Array,
    mdp: TabularMDP,
    rewards: ArrayLike,
    num_trajectories: int,
    length: int,
    switch_prob: float,
    soft_vi: SoftVIConfig | None = None,
) -> SyntheticDemonstrations:
    """Demonstrations of K skills (``rewards`` float[K, S]) with Markov skill switches.

    The skills' policies use ``soft_vi`` (default `SoftVIConfig()`: discount 0.9, tau 1),
    the same emission model NPBRS fits.
    """
    soft_vi = SoftVIConfig() if soft_vi is None else soft_vi
    rewards = jnp.asarray(rewards, jnp.float32)
    if rewards.ndim != 2 or rewards.shape[1] != mdp.num_states or rewards.shape[0] < 1:
        raise InputError(f"rewards must have shape (K, num_states={mdp.num_states})")
    if not 0.0 <= switch_prob <= 1.0:
        raise InputError(f"switch_prob must lie in [0, 1], got {switch_prob}")
    check_int("num_trajectories", num_trajectories, 1, MAX_TRAJECTORIES)
    check_int("length", length, 1, MAX_LENGTH)
    if num_trajectories * length > MAX_TOTAL_STEPS:  # each step holds a key and 3 ids
        raise InputError(
            f"num_trajectories x length must be at most {MAX_TOTAL_STEPS:,} "
            f"steps, got {num_trajectories:,} x {length:,}"
        )
    num_skills = rewards.shape[0]
    log_policy = soft_value_iteration(mdp, rewards.T, soft_vi).log_policy  # [S, A, K]

    def one(key_i):
        key_s, key_z, key_steps = jax.random.split(key_i, 3)
        # the carry's ints are the MDP's state ids' and int32 modes (a default-int draw would
        # be int64 under x64); the uniforms are the policies' dtype
        s0 = jax.random.randint(key_s, (), 0, mdp.num_states, mdp.next_states.dtype)
        z0 = jax.random.randint(key_z, (), 0, num_skills, jnp.int32)

        def step(carry, key_t):
            s, z = carry
            key_a, key_b, key_switch, key_other = jax.random.split(key_t, 4)
            a = jax.random.categorical(key_a, log_policy[s, :, z])
            b = jax.random.categorical(key_b, jnp.log(mdp.next_probs[s, a]))
            s_next = mdp.next_states[s, a, b]
            shift = jax.random.randint(key_other, (), 1, max(num_skills, 2), z.dtype)
            switch = (jax.random.uniform(key_switch, dtype=log_policy.dtype) < switch_prob) & (
                num_skills > 1
            )
            z_next = jnp.where(switch, (z + shift) % num_skills, z)
            return (s_next, z_next), (s, a, z)

        (last, _), (states, actions, modes) = jax.lax.scan(
            step, (s0, z0), jax.random.split(key_steps, length)
        )
        return jnp.concatenate([states, last[None]]), actions, modes

    states, actions, modes = jax.vmap(one)(jax.random.split(key, num_trajectories))
    trajectories = Trajectories(
        states.astype(jnp.int32),
        actions.astype(jnp.int32),
        jnp.zeros((num_trajectories, length), jnp.float32),
        jnp.full(num_trajectories, length, jnp.int32),
        jnp.full((num_trajectories, length), -1, jnp.int32),
    )
    return SyntheticDemonstrations(trajectories, modes.astype(jnp.int32), rewards)
