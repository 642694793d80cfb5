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
from npbrs.bphmm.state import MOVES, NPBRSConfig, NPBRSData, NPBRSState, SweepInfo

__all__ = ["sweep"]


def sweep(key, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    """``(key, state, data, config) -> (state, SweepInfo)``; pure, jit-able.

    The modes' sufficient statistics (`npbrs.bphmm.likelihood.sweep_statistics`) are
    counted once, after the modes are drawn, and shared by every later move (none of which
    changes the modes or F) and by the recorded log joint, which the new state carries in
    ``log_joint`` (`collapsed_log_joint`).
    """
    keys = jax.random.split(key, 8)
    state, flips = shared_feature_flips(keys[0], state, data, config)
    state, (bd_proposed, bd_accepted, blocked) = birth_death(keys[1], state, data, config)
    state, modes = sample_modes(keys[2], state, data, config)
    splits = merges = (jnp.int32(0), jnp.int32(0))
    if config.split_merge_per_sweep:  # its own key: without it every other draw is as before
        state, (proposed, accepted) = split_merge(jax.random.fold_in(key, 8), state, data,
                                                  config)
        splits, merges = (proposed[0], accepted[0]), (proposed[1], accepted[1])
    statistics = sweep_statistics(state, data)
    state, rewards = update_rewards(keys[4], state, data, config, statistics)
    state, _ = update_mass(keys[5], state, data, config)
    state, alpha = update_alpha(keys[6], state, data, config, statistics)
    state, kappa = update_kappa(keys[7], state, data, config, statistics)
    state, transitions = sample_transition_weights(keys[3], state, data, config, statistics)
    state = state._replace(log_joint=collapsed_log_joint(state, data, config, statistics))
    proposed = jnp.stack([flips[0], bd_proposed[0], bd_proposed[1], modes[0], transitions[0],
                          rewards[0], alpha[0], kappa[0], splits[0], merges[0]]
                         ).astype(jnp.int32)
    accepted = jnp.stack([flips[1], bd_accepted[0], bd_accepted[1], modes[1], transitions[1],
                          rewards[1], alpha[1], kappa[1], splits[1], merges[1]]
                         ).astype(jnp.int32)
    assert len(MOVES) == proposed.shape[0]
    return state, SweepInfo(proposed, accepted, blocked)
