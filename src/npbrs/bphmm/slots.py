"""Growing the number of skill slots K_max of a chain state (a re-pad).

The sampler targets the IBP restricted to K+ <= K_max, with every slot always holding
reward weights and every trajectory a full K_max x K_max block of transition weights
(the product space of docs/decisions.md). Growing K_max to K' keeps every existing value and fills
the new slots and entries with draws from their prior, which is their exact conditional
under the larger model: the new slots are unused, so nothing else depends on them. The
result is a valid state of the K'-slot model; chains keep their F, z, w and eta.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.bphmm.gamma import gamma
from npbrs.bphmm.likelihood import collapsed_log_joint, skill_tables
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState
from npbrs.errors import InputError

__all__ = ["grow_slots", "next_max_skills"]


def next_max_skills(max_skills: int) -> int:
    """The K_max a re-pad grows to: half as many slots again, at least two more."""
    return int(max_skills) + max(2, int(max_skills) // 2)


def grow_slots(
    key: jax.Array, state: NPBRSState, data: NPBRSData, config: NPBRSConfig
) -> NPBRSState:
    """``state`` with ``config.max_skills`` slots (>= its own): new slots unused, prior draws.

    The log-policies of the new slots are computed and the log joint is that of the larger
    model (its IBP slot factor changes with K_max). The frozen statistics of ``data`` are
    per slot: compute them again for the grown state (`npbrs.bphmm.data.with_frozen_statistics`).
    """
    num_trajectories, old = state.features.shape
    new = int(config.max_skills)
    if new < old:
        raise InputError(f"cannot shrink K_max from {old} to {new} slots by re-padding")
    if new == old:
        return state
    extra = new - old
    dim = state.reward_weights.shape[1]
    key_w, key_eta = jax.random.split(key)
    new_weights = config.reward_prior_std * jax.random.normal(
        key_w, (extra, dim), state.reward_weights.dtype
    )
    shape = state.alpha + state.kappa * jnp.eye(new, dtype=state.kappa.dtype)
    eta = gamma(key_eta, jnp.broadcast_to(shape, (num_trajectories, new, new)))
    eta = jnp.maximum(eta, jnp.finfo(jnp.float32).tiny)
    eta = eta.at[:, :old, :old].set(state.transition_weights)
    new_table, new_values = skill_tables(data, new_weights, config)
    grown = NPBRSState(
        features=jnp.pad(state.features, ((0, 0), (0, extra))),
        transition_weights=eta,
        modes=state.modes,
        reward_weights=jnp.concatenate([state.reward_weights, new_weights]),
        log_policies=jnp.concatenate([state.log_policies, new_table], axis=-1),
        soft_values=jnp.concatenate([state.soft_values, new_values], axis=-1),
        mass=state.mass,
        alpha=state.alpha,
        kappa=state.kappa,
        log_joint=state.log_joint,
    )
    if data.frozen_steps is not None and data.frozen_steps.shape[-1] != new:
        data = data._replace(frozen_modes=None, frozen_steps=None)  # counted for the old K
    return grown._replace(log_joint=collapsed_log_joint(grown, data, config))
