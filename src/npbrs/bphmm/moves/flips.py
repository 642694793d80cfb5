"""Shared-feature flips: Metropolis-Hastings on F with the modes summed out.

For each trajectory i (random order) and each skill k that other trajectories use
(m_{-i,k} > 0), propose f_ik -> 1 - f_ik. The transition weights of a newly enabled skill
are already in the state as prior draws (product space), so they cancel, and

    log rho = log p(a_i | f_i', eta_i, w) - log p(a_i | f_i, eta_i, w)
              + log p(F') - log p(F),

with the IBP ratio m / (N - 1 + c - m) for 0 -> 1 (its inverse for 1 -> 0). A flip that
would leave trajectory i without any skill is not proposed. Frozen trajectories are skipped.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.bphmm.ibp import shared_flip_log_prior_ratio
from npbrs.bphmm.likelihood import emission_log_likelihoods, trajectory_log_marginal
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState

__all__ = ["shared_feature_flips", "flip_log_ratio"]


def flip_log_ratio(features, transition_weights_i, log_likelihoods_i, length, i, k,
                   concentration, current=None):
    """Log acceptance ratio of flipping f_ik, and whether the flip may be proposed.

    Args:
        features: bool[N, K], the current F.
        transition_weights_i: float[K, K], eta_i; log_likelihoods_i: float[T, K] of trajectory i.
        current: log p(a_i | f_i, ...) if already known (saves one forward pass).

    Returns:
        (log_ratio, eligible, candidate log marginal likelihood of trajectory i).
    """
    num_trajectories = features.shape[0]
    row = features[i]
    others = jnp.sum(features[:, k]) - row[k]
    eligible = (others > 0) & ~(row[k] & (jnp.sum(row) == 1))
    new_row = row.at[k].set(~row[k])
    if current is None:
        current = trajectory_log_marginal(log_likelihoods_i, transition_weights_i, row, length)
    candidate = jax.lax.cond(
        eligible,
        lambda: trajectory_log_marginal(log_likelihoods_i, transition_weights_i, new_row, length),
        lambda: jnp.float32(-jnp.inf),
    )
    prior = shared_flip_log_prior_ratio(others, concentration, num_trajectories)
    log_ratio = candidate - current + jnp.where(row[k], -prior, prior)
    return log_ratio, eligible, candidate


def shared_feature_flips(key, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    num_trajectories, num_skills = state.features.shape
    log_likelihoods = emission_log_likelihoods(state.log_policies, data.states, data.actions)
    key_order, key_accept = jax.random.split(key)
    order = jax.random.permutation(key_order, num_trajectories)
    uniforms = jax.random.uniform(key_accept, (num_trajectories, num_skills))

    def trajectory(carry, i):
        features, proposed, accepted = carry
        ll_i, eta_i, length = log_likelihoods[i], state.transition_weights[i], data.lengths[i]
        current = trajectory_log_marginal(ll_i, eta_i, features[i], length)

        def skill(inner, k):
            features, current, proposed, accepted = inner
            log_ratio, eligible, candidate = flip_log_ratio(
                features, eta_i, ll_i, length, i, k, config.concentration, current
            )
            eligible = eligible & ~data.frozen[i]
            accept = eligible & (jnp.log(uniforms[i, k]) < log_ratio)
            row = features[i]
            features = features.at[i].set(jnp.where(accept, row.at[k].set(~row[k]), row))
            current = jnp.where(accept, candidate, current)
            return (features, current, proposed + eligible, accepted + accept), None

        (features, _, proposed, accepted), _ = jax.lax.scan(
            skill, (features, current, proposed, accepted), jnp.arange(num_skills)
        )
        return (features, proposed, accepted), None

    zero = jnp.int32(0)
    (features, proposed, accepted), _ = jax.lax.scan(
        trajectory, (state.features, zero, zero), order
    )
    return state._replace(features=features), (proposed, accepted)
