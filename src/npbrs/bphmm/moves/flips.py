"""Shared-feature flips: Metropolis-Hastings on F with the modes summed out.

For each skill k (random order) and each trajectory i (random order) with k used by other
trajectories (m_{-i,k} > 0), propose f_ik -> 1 - f_ik. The transition weights of a newly
enabled skill are already in the state as prior draws (product space), so they cancel, and

    log rho = log p(a_i | f_i', eta_i, w) - log p(a_i | f_i, eta_i, w)
              + log p(F') - log p(F),

with the IBP ratio m / (N - 1 + c - m) for 0 -> 1 (its inverse for 1 -> 0). A flip that
would leave trajectory i without any skill is not proposed. Frozen trajectories are skipped
(the scan visits the free rows, `NPBRSData.free_rows`, only).

Skills are the outer loop: within the round of skill k, trajectory i's row changes only by
its own flip of f_ik, so the candidate marginals of all N trajectories come from one
batched forward pass at the start of the round, and the sequential part is scalar
bookkeeping (K forward passes per sweep instead of N K, with no data-dependent control
flow, so vectorized chains stay cheap). Each step is the same single-site MH update as in
an i-outer scan; only the order of the systematic scan differs.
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
    row = features[i]
    if current is None:
        current = trajectory_log_marginal(log_likelihoods_i, transition_weights_i, row, length)
    candidate = trajectory_log_marginal(log_likelihoods_i, transition_weights_i,
                                        row.at[k].set(~row[k]), length)
    log_ratio, eligible = flip_terms(features, i, k, candidate, current, concentration)
    return log_ratio, eligible, jnp.where(eligible, candidate, -jnp.inf)


def flip_terms(features, i, k, candidate, current, concentration, column_count=None):
    """(log rho, eligible) of flipping f_ik given the candidate and current log marginals
    (``column_count``: m_k = sum_i f_ik when the caller keeps it, else it is summed)."""
    num_trajectories = features.shape[0]
    row = features[i]
    if column_count is None:
        column_count = jnp.sum(features[:, k])
    others = column_count - row[k]
    eligible = (others > 0) & ~(row[k] & (jnp.sum(row) == 1))
    prior = shared_flip_log_prior_ratio(others, concentration, num_trajectories)
    log_ratio = candidate - current + jnp.where(row[k], -prior, prior)
    return jnp.where(eligible, log_ratio, -jnp.inf), eligible


_marginals = jax.vmap(trajectory_log_marginal)  # over trajectories


def shared_feature_flips(key, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    num_skills = state.features.shape[1]
    rows = data.free_rows  # position j of the scan is trajectory rows[j]
    num_free = rows.shape[0]
    lengths = data.lengths[rows]
    log_likelihoods = emission_log_likelihoods(state.log_policies, data.states[rows],
                                               data.actions[rows])
    eta = state.transition_weights[rows]
    key_skills, key_order, key_accept = jax.random.split(key, 3)
    skills = jax.random.permutation(key_skills, num_skills)
    orders = jax.vmap(lambda k: jax.random.permutation(k, num_free))(
        jax.random.split(key_order, num_skills)
    )
    uniforms = jax.random.uniform(key_accept, (num_skills, num_free))
    current = _marginals(log_likelihoods, eta, state.features[rows], lengths)

    def skill_round(carry, inputs):
        features, current, proposed, accepted = carry
        k, order, u = inputs
        flipped = features[rows].at[:, k].set(~features[rows, k])
        candidates = _marginals(log_likelihoods, eta, flipped, lengths)

        def trajectory(inner, j):
            # m_k is carried, not summed over all N rows at every step
            features, count, current, proposed, accepted = inner
            i = rows[j]
            log_ratio, eligible = flip_terms(features, i, k, candidates[j], current[j],
                                             config.concentration, count)
            eligible = eligible & ~data.frozen[i]
            accept = eligible & (jnp.log(u[j]) < log_ratio)
            count = count + jnp.where(accept, jnp.where(features[i, k], -1, 1), 0)
            features = features.at[i, k].set(features[i, k] ^ accept)
            current = current.at[j].set(jnp.where(accept, candidates[j], current[j]))
            return (features, count, current, proposed + eligible, accepted + accept), None

        count = jnp.sum(features[:, k]).astype(jnp.int32)
        (features, _, current, proposed, accepted), _ = jax.lax.scan(
            trajectory, (features, count, current, proposed, accepted), order)
        return (features, current, proposed, accepted), None

    zero = jnp.int32(0)
    (features, _, proposed, accepted), _ = jax.lax.scan(
        skill_round, (state.features, current, zero, zero), (skills, orders, uniforms)
    )
    return state._replace(features=features), (proposed, accepted)
