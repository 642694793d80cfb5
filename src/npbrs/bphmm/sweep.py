"""One NPBRS sweep: every move once, in order, then the log joint of the new state.

Order: shared-feature flips and unique-feature birth/death (modes summed out), then the
modes by FFBS (which must follow moves that summed them out), split-merge (which moves F
and z together, so it needs z drawn for the current F), the skill rewards
given the segments, the hyperparameters (alpha and kappa with the transition weights
integrated out), and last the transition weights given the modes, which must follow the
moves that integrated them out.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.bphmm.likelihood import collapsed_log_joint, sweep_statistics
from npbrs.bphmm.moves import (
    birth_death,
    sample_modes,
    sample_transition_weights,
    shared_feature_flips,
    split_merge,
    update_alpha,
    update_kappa,
    update_mass,
    update_rewards,
)
from npbrs.bphmm.state import MoveInfo, NPBRSConfig, NPBRSData, NPBRSState, SweepInfo, SweepKeys

__all__ = ["sweep"]


def _counts(proposed, accepted) -> MoveInfo:
    """A move's (proposed, accepted) counts as int32 scalars."""
    return MoveInfo(
        jnp.asarray(proposed).astype(jnp.int32), jnp.asarray(accepted).astype(jnp.int32)
    )


def sweep(
    key: jax.Array, state: NPBRSState, data: NPBRSData, config: NPBRSConfig
) -> tuple[NPBRSState, SweepInfo]:
    """``(key, state, data, config) -> (state, SweepInfo)``; pure, jit-able.

    Each move draws from its own subkey (`SweepKeys`), split-merge from
    ``jax.random.fold_in(key, 8)``. The modes' sufficient statistics
    (`npbrs.bphmm.likelihood.sweep_statistics`) are counted once, after the modes are drawn,
    and shared by every later move (none of which changes the modes or F) and by the
    recorded log joint, which the new state carries in ``log_joint`` (`collapsed_log_joint`).
    """
    keys = SweepKeys.split(key)
    state, flip = shared_feature_flips(keys.flips, state, data, config)
    state, (bd_proposed, bd_accepted, blocked) = birth_death(keys.birth_death, state, data, config)
    state, modes = sample_modes(keys.modes, state, data, config)
    split = merge = (jnp.int32(0), jnp.int32(0))
    if config.split_merge_per_sweep:  # its own key: without it every other draw is as before
        state, (proposed, accepted) = split_merge(jax.random.fold_in(key, 8), state, data, config)
        split, merge = (proposed[0], accepted[0]), (proposed[1], accepted[1])
    statistics = sweep_statistics(state, data)
    state, rewards = update_rewards(keys.rewards, state, data, config, statistics)
    state, _ = update_mass(keys.mass, state, data, config)
    state, alpha = update_alpha(keys.alpha, state, data, config, statistics)
    state, kappa = update_kappa(keys.kappa, state, data, config, statistics)
    state, transitions = sample_transition_weights(
        keys.transitions, state, data, config, statistics
    )
    state = state._replace(log_joint=collapsed_log_joint(state, data, config, statistics))
    return state, SweepInfo(
        flip=_counts(*flip),
        birth=_counts(bd_proposed[0], bd_accepted[0]),
        death=_counts(bd_proposed[1], bd_accepted[1]),
        modes=_counts(*modes),
        transitions=_counts(*transitions),
        rewards=_counts(*rewards),
        alpha=_counts(*alpha),
        kappa=_counts(*kappa),
        split=_counts(*split),
        merge=_counts(*merge),
        births_blocked=blocked,
    )
