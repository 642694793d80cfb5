"""Blocked Gibbs draw of the mode sequences: forward filtering, backward sampling per trajectory.

z_i ~ p(z_i | a_i, s_i, f_i, eta_i, w) exactly; frozen trajectories keep their modes (only
the free rows, `NPBRSData.free_rows`, are filtered).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.bphmm.hmm import ffbs_batch
from npbrs.bphmm.likelihood import (
    emission_log_likelihoods,
    log_initial_distribution,
    log_transition_matrix,
)
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState

__all__ = ["sample_modes"]


def sample_modes(key, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    del config
    rows = data.free_rows
    features = state.features[rows]
    log_likelihoods = emission_log_likelihoods(state.log_policies, data.states[rows],
                                               data.actions[rows])
    draw = ffbs_batch(
        key,
        log_likelihoods,
        jax.vmap(log_transition_matrix)(state.transition_weights[rows], features),
        jax.vmap(log_initial_distribution)(features),
        features,
        data.lengths[rows],
    )
    kept = state.modes[rows]
    modes = state.modes.at[rows].set(jnp.where(data.frozen[rows, None], kept, draw.states))
    num = jnp.sum(~data.frozen).astype(jnp.int32)
    return state._replace(modes=modes), (num, num)
