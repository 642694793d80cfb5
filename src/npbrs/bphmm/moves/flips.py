"""Shared-feature flips: Metropolis-Hastings on F with the modes summed out.

For each skill k (random order) and each trajectory i (random order) with k used by other
trajectories (m_{-i,k} > 0), propose f_ik -> 1 - f_ik. The transition weights of a newly
enabled skill are already in the state as prior draws (product space), so they cancel, and

    log rho = log p(a_i | f_i', eta_i, w) - log p(a_i | f_i, eta_i, w)
              + log p(F') - log p(F),

with the IBP ratio m / (N - 1 + c - m) for 0 -> 1 (its inverse for 1 -> 0). A flip that
would leave trajectory i without any skill is not proposed. Frozen trajectories are skipped
(the pass visits the free rows, `NPBRSData.free_rows`, only).

Skills are the outer loop: within the round of skill k, trajectory i's row changes only by
its own flip of f_ik, so the candidate marginals of all trajectories come from one batched
forward pass at the start of the round, and the sequential part is a scan over scalars
(the column count m_k, the only quantity one trajectory's flip changes for the next). Each
step is the same single-site MH update as in an i-outer scan; only the order of the
systematic scan differs. Rounds run for the active skills only: a shared flip can neither
activate an unused slot nor empty a used one, so the round of an unused skill proposes
nothing (skipping it leaves the move unchanged), and the active skills keep the random
order they have in a uniformly random permutation of all slots.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from npbrs.bphmm.hmm import emission_weights
from npbrs.bphmm.ibp import shared_flip_log_prior_ratio
from npbrs.bphmm.likelihood import (
    rows_log_likelihoods,
    rows_log_marginals,
    rows_transitions,
    trajectory_log_marginal,
)
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState

__all__ = ["shared_feature_flips", "flip_log_ratio", "flip_terms"]


def flip_log_ratio(
    features: jax.Array,
    transition_weights_i: jax.Array,
    log_likelihoods_i: jax.Array,
    length: ArrayLike,
    i: ArrayLike,
    k: ArrayLike,
    concentration: ArrayLike,
    current: jax.Array | None = None,
    num_trajectories: ArrayLike | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Log acceptance ratio of flipping f_ik, and whether the flip may be proposed.

    Args:
        features: bool[N, K], the current F.
        transition_weights_i: float[K, K], eta_i; log_likelihoods_i: float[T, K] of trajectory i.
        length: int[], its length; i, k: int[], the entry f_ik; concentration: float[], c.
        current: float[], log p(a_i | f_i, ...) if already known (saves one forward pass).
        num_trajectories: N of the IBP (default: the rows of ``features``).

    Returns:
        (log_ratio, eligible, candidate log marginal likelihood of trajectory i).
    """
    row = features[i]
    if current is None:
        current = trajectory_log_marginal(log_likelihoods_i, transition_weights_i, row, length)
    candidate = trajectory_log_marginal(
        log_likelihoods_i, transition_weights_i, row.at[k].set(~row[k]), length
    )
    n = features.shape[0] if num_trajectories is None else num_trajectories
    log_ratio, eligible = flip_terms(
        row[k], jnp.sum(row), jnp.sum(features[:, k]), candidate - current, concentration, n
    )
    return log_ratio, eligible, jnp.where(eligible, candidate, -jnp.inf)


def flip_terms(
    has_skill: ArrayLike,
    row_size: ArrayLike,
    column_count: ArrayLike,
    log_likelihood_ratio: ArrayLike,
    concentration: ArrayLike,
    num_trajectories: ArrayLike,
) -> tuple[jax.Array, jax.Array]:
    """(log rho, eligible) of flipping f_ik of a row that has (``has_skill``) or lacks skill
    k, with ``row_size`` skills, m_k = ``column_count`` and the given likelihood ratio
    (``has_skill`` bool[...], the counts int[...], the ratio float[...], broadcast together;
    c = ``concentration``, N = ``num_trajectories``)."""
    others = column_count - has_skill
    eligible = (others > 0) & ~(has_skill & (row_size == 1))
    prior = shared_flip_log_prior_ratio(others, concentration, num_trajectories)
    log_ratio = log_likelihood_ratio + jnp.where(has_skill, -prior, prior)
    return jnp.where(eligible, log_ratio, -jnp.inf), eligible


def shared_feature_flips(key: jax.Array, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    num_skills = state.features.shape[1]
    rows = data.free_rows  # position j of a round's scan order is trajectory rows[j]
    num_free = rows.shape[0]
    num_trajectories = data.num_present
    lengths = data.lengths[rows]
    log_likelihoods = rows_log_likelihoods(
        state.log_policies, data.states[rows], data.actions[rows]
    )  # [T, B, K]
    eta = state.transition_weights[rows]
    movable = ~data.frozen[rows]
    features = state.features[rows].T  # [K, B]
    counts = jnp.sum(state.features, axis=0).astype(jnp.int32)  # m_k over every row
    # The emissions exponentiated once for every round (shifted by each step's best slot)
    weights, shift = emission_weights(log_likelihoods, jnp.ones_like(features), lengths)
    current = rows_log_marginals(
        log_likelihoods, rows_transitions(eta, features), features, lengths, weights, shift
    )
    key_skills, key_rounds = jax.random.split(key)
    permutation = jax.random.permutation(key_skills, num_skills)
    # The active skills first, in their order in the permutation (a stable sort).
    order = permutation[jnp.argsort(counts[permutation] == 0, stable=True)]
    num_rounds = jnp.sum(counts > 0)

    def skill_round(carry):
        r, features, counts, current, proposed, accepted = carry
        k = order[r]
        key_order, key_accept = jax.random.split(jax.random.fold_in(key_rounds, r))
        visit = jax.random.permutation(key_order, num_free)
        log_uniforms = jnp.log(jax.random.uniform(key_accept, (num_free,), current.dtype))
        flipped = features.at[k].set(~features[k])
        candidates = rows_log_marginals(
            log_likelihoods, rows_transitions(eta, flipped), flipped, lengths, weights, shift
        )
        row_sizes = jnp.sum(features, axis=0)
        # the scan's inputs in visiting order, so that a step reads no array by index
        inputs = (
            features[k][visit],
            row_sizes[visit],
            (candidates - current)[visit],
            movable[visit],
            log_uniforms,
        )

        def trajectory(count, step):
            has_skill, row_size, likelihood_ratio, can_move, log_uniform = step
            # c in the likelihoods' dtype (a Python float makes the IBP terms float64 under
            # x64), made in the loop body, where it stays an inline constant as the Python
            # float was (a constant from outside the loop would become a loop operand)
            concentration = jnp.asarray(config.concentration, current.dtype)
            log_ratio, eligible = flip_terms(
                has_skill, row_size, count, likelihood_ratio, concentration, num_trajectories
            )
            eligible = eligible & can_move
            accept = eligible & (log_uniform < log_ratio)
            count = count + jnp.where(accept, jnp.where(has_skill, -1, 1), 0)
            return count, (accept, eligible)

        count, (accepts, eligibles) = jax.lax.scan(trajectory, counts[k], inputs)
        accept = jnp.zeros(num_free, bool).at[visit].set(accepts)
        features = features.at[k].set(features[k] ^ accept)
        current = jnp.where(accept, candidates, current)
        # the sums in the carry's int32 (a bool sum is the default int, int64 under x64)
        return (
            r + 1,
            features,
            counts.at[k].set(count),
            current,
            proposed + jnp.sum(eligibles, dtype=proposed.dtype),
            accepted + jnp.sum(accepts, dtype=accepted.dtype),
        )

    zero = jnp.int32(0)
    _, features, _, _, proposed, accepted = jax.lax.while_loop(
        lambda carry: carry[0] < num_rounds,
        skill_round,
        (zero, features, counts, current, zero, zero),
    )
    return (state._replace(features=state.features.at[rows].set(features.T)), (proposed, accepted))
