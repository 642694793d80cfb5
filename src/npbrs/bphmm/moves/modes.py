"""Blocked Gibbs draw of the mode sequences: forward filtering, backward sampling per trajectory.

z_i ~ p(z_i | a_i, s_i, f_i, eta_i, w) exactly; frozen trajectories keep their modes (only
the free rows, `NPBRSData.free_rows`, are filtered, all at once in the batch-last layout
of `npbrs.bphmm.hmm`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.bphmm.hmm import emission_weights, sample_backward, scaled_forward
from npbrs.bphmm.likelihood import rows_initial, rows_log_likelihoods, rows_transitions
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState

__all__ = ["sample_modes"]


def sample_modes(key: jax.Array, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    del config
    rows = data.free_rows
    active = state.features[rows].T  # [K, B]
    lengths = data.lengths[rows]
    weights, shift = emission_weights(
        rows_log_likelihoods(state.log_policies, data.states[rows], data.actions[rows]),
        active,
        lengths,
    )
    transitions = rows_transitions(state.transition_weights[rows], active)
    _, filtered = scaled_forward(weights, shift, transitions, rows_initial(active))
    uniforms = jax.random.uniform(
        key, (weights.shape[0], lengths.shape[0]), filtered.dtype
    )  # [T, B]
    draw = sample_backward(uniforms, filtered, transitions, active, lengths).T  # [B, T]
    kept = state.modes[rows]
    modes = state.modes.at[rows].set(jnp.where(data.frozen[rows, None], kept, draw))
    num = jnp.sum(~data.frozen[rows]).astype(jnp.int32)
    return state._replace(modes=modes), (num, num)
