"""Exact Gibbs draw of the transition weights eta given the modes.

With eta_i[j, k] ~ Gamma(alpha + kappa [j = k], 1) and pi_i[j] = eta_i[j] | f_i normalised,
for each row j in f_i the direction and the scale of eta_i[j] | f_i are independent:
pi_i[j] | z ~ Dir(alpha + kappa e_j + n_i[j]) over f_i (n_i the transition counts of z_i),
and sum_{k in f_i} eta_i[j, k] ~ Gamma(|f_i| alpha + kappa, 1), untouched by the data. The
entries outside f_i x f_i do not enter the likelihood and are redrawn from their prior.

Only the free rows (`NPBRSData.free_rows`) are drawn. A frozen trajectory's eta_i is read by
no move (its modes and features never change, and alpha and kappa are updated with eta
integrated out), so leaving it is the same chain as integrating it out.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.bphmm.gamma import gamma
from npbrs.bphmm.likelihood import SweepStatistics, transition_counts
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState

__all__ = ["sample_transition_weights"]


def sample_transition_weights(
    key: jax.Array,
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    statistics: SweepStatistics | None = None,
):
    """``statistics``: `sweep_statistics` of ``state`` (its free rows' transition counts;
    counted here if not given)."""
    del config
    rows = data.free_rows
    features = state.features[rows]
    num_trajectories, num_skills = features.shape
    if statistics is None:
        counts = transition_counts(state.modes[rows], data.lengths[rows], num_skills)
    else:
        counts = statistics.transition_counts
    eye = jnp.eye(num_skills, dtype=jnp.float32)
    prior_shape = state.alpha + state.kappa * eye  # [K, K]
    shape = (num_trajectories, num_skills, num_skills)
    row_size = jnp.sum(features, axis=1).astype(jnp.float32)  # |f_i|
    scale_shape = jnp.broadcast_to(
        (row_size * state.alpha + state.kappa)[:, None], (num_trajectories, num_skills)
    )
    both = features[:, :, None] & features[:, None, :]
    # One Gamma call for all draws (`npbrs.bphmm.gamma`): an entry in f_i x f_i gets its
    # posterior direction's shape, any other its prior's.
    entry_shapes = prior_shape + jnp.where(both, counts, 0.0)
    draws = gamma(key, jnp.concatenate([entry_shapes.ravel(), scale_shape.ravel()]))
    size = num_trajectories * num_skills * num_skills
    entries = draws[:size].reshape(shape)
    scale = draws[size:].reshape(scale_shape.shape)
    direction = jnp.where(both, entries, 0.0)
    pi = direction / jnp.maximum(jnp.sum(direction, axis=2, keepdims=True), 1e-30)
    posterior = scale[:, :, None] * pi
    # Guard the (measure-zero) underflow of a Gamma draw to 0, whose log would be -inf.
    eta = jnp.maximum(jnp.where(both, posterior, entries), jnp.finfo(jnp.float32).tiny)
    eta = state.transition_weights.at[rows].set(eta)
    return state._replace(transition_weights=eta), (jnp.int32(num_trajectories),) * 2
