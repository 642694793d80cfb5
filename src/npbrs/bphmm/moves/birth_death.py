"""Unique features: reversible-jump birth and death of skills used by one trajectory only.

For each proposing trajectory i (random order; all non-frozen ones, or a random subset of
``birth_death_per_sweep`` of them on large data sets) with u unique skills (used by i
alone):
propose a *birth* with probability p_birth(i) (1 when no death is possible, else 1/2) or a
*death* otherwise. A death is possible when u >= 1 and i keeps at least one skill.

Birth: a free slot chosen uniformly among the K_max - K+ free ones (none free: the move is
blocked and counted), with reward weights w*:
- ``"prior"`` proposal: the slot's own weights, already a prior draw (product space), so
  the value does not change and the prior terms cancel;
- ``"data"`` proposal: w* ~ q_i = 1/2 p0 + 1/2 (1/W) sum_w N(mu_iw, s^2 I), mu_iw MAP
  MaxEnt-IRL fits to W windows of the demonstrations (trajectory i's own, or a shared pool)
  computed once before sampling, so q_i is a fixed, real density and the move stays exact.
  The weights of an unused slot are then read by no move, so they are not part of the
  chain's state (the reverse death leaves whatever the slot held).

    log rho_birth = [log p(a_i | f_i') - log p(a_i | f_i)] + [log p(F') - log p(F)]
                    + log(K_max - K+) - log(u + 1)          slot choice vs dying-skill choice
                    + log p_death(i') - log p_birth(i)      move-type choice
                    + log p0(w*) - log q_i(w*)              ("data" only)

with log p(F') - log p(F) = log lambda - log(K_max - K+), lambda = gamma c / (c + N - 1), so
the slot terms cancel and log lambda - log(u + 1) remains (docs/design.md §7). Death is the inverse.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from npbrs.bphmm.ibp import birth_log_prior_ratio
from npbrs.bphmm.likelihood import (
    reward_weights_log_prior,
    rows_log_likelihoods,
    rows_log_marginals,
    rows_transitions,
    skill_tables,
    trajectory_log_marginal,
)
from npbrs.bphmm.moves.reward_proposal import (
    draw_proposals,
    pool_log_densities,
    proposal_log_density,
)
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState

__all__ = [
    "birth_death",
    "birth_death_log_ratio",
    "birth_death_terms",
    "move_prior_terms",
    "move_type_log_probability",
    "proposal_terms",
]


def _death_possible(num_unique, row_size):
    return (num_unique >= 1) & (row_size >= 2)


def move_type_log_probability(
    is_birth: ArrayLike, num_unique: ArrayLike, row_size: ArrayLike
) -> jax.Array:
    """log p(birth) or log p(death) for a row with ``num_unique`` unique of ``row_size`` skills
    (``is_birth`` bool[...], ``num_unique``, ``row_size`` int[...], broadcast together)."""
    possible = _death_possible(num_unique, row_size)
    p_birth = jnp.where(possible, 0.5, 1.0)
    return jnp.where(is_birth, jnp.log(p_birth), jnp.log(1.0 - p_birth))


def birth_death_log_ratio(
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    i: ArrayLike,
    is_birth: ArrayLike,
    slot: ArrayLike,
    slot_weights: jax.Array,
    slot_column: jax.Array,
) -> jax.Array:
    """Log acceptance ratio of a birth into free ``slot`` or the death of unique ``slot``.

    Args:
        state, data, config: the chain.
        i: int[], the trajectory; is_birth: bool[]; slot: int[].
        slot_weights: float[d], w* for a birth (under ``"prior"`` the slot's own weights);
            not read for a death.
        slot_column: float[S, A], the log-policy of ``slot_weights``.

    Returns:
        float[]: log rho (finite whenever the move is possible; see the module docstring).
    """
    row = state.features[i]
    ll_i = state.log_policies[data.states[i, :-1], data.actions[i]]  # [T, K]
    birth_ll_i = ll_i.at[:, slot].set(slot_column[data.states[i, :-1], data.actions[i]])
    new_row = row.at[slot].set(is_birth)
    eta_i, length = state.transition_weights[i], data.lengths[i]
    current = trajectory_log_marginal(ll_i, eta_i, row, length)
    candidate = trajectory_log_marginal(
        jnp.where(is_birth, birth_ll_i, ll_i), eta_i, new_row, length
    )
    return (
        candidate
        - current
        + birth_death_terms(state, data, config, i, is_birth, slot, slot_weights)
    )


def move_prior_terms(
    is_birth: ArrayLike,
    num_active: ArrayLike,
    num_unique: ArrayLike,
    row_size: ArrayLike,
    mass: ArrayLike,
    concentration: ArrayLike,
    num_trajectories: ArrayLike,
    num_skills: int,
) -> jax.Array:
    """The IBP, slot-choice and move-type terms of log rho (see the module docstring) for a
    row with ``num_unique`` unique of ``row_size`` skills when ``num_active`` slots are used
    (``is_birth`` bool[...], the counts int[...], broadcast together; ``mass``,
    ``concentration`` float[]; N = ``num_trajectories``, K_max = ``num_skills``)."""
    num_free = num_skills - num_active
    ibp_terms = (mass, concentration, num_trajectories, num_skills)
    birth_terms = (
        birth_log_prior_ratio(num_active, *ibp_terms)
        + jnp.log(num_free) - jnp.log(num_unique + 1)
        + move_type_log_probability(False, num_unique + 1, row_size + 1)
        - move_type_log_probability(True, num_unique, row_size)
    )  # fmt: skip
    death_terms = (
        -birth_log_prior_ratio(num_active - 1, *ibp_terms)
        + jnp.log(num_unique) - jnp.log(num_free + 1)
        + move_type_log_probability(True, num_unique - 1, row_size - 1)
        - move_type_log_probability(False, num_unique, row_size)
    )  # fmt: skip
    return jnp.where(is_birth, birth_terms, death_terms)


def proposal_terms(
    born: jax.Array, dying: jax.Array, means: jax.Array, config: NPBRSConfig
) -> tuple[jax.Array, jax.Array]:
    """(birth, death) terms of the data-driven proposal: log p0(w*) - log q_i(w*) for the
    born weights, log q_i(w) - log p0(w) for the dying skill's (``born``, ``dying`` float[d];
    ``means`` float[W, d], the centres of trajectory i's q_i)."""
    std = config.reward_prior_std
    birth = reward_weights_log_prior(born, std) - proposal_log_density(born, means, config)
    death = proposal_log_density(dying, means, config) - reward_weights_log_prior(dying, std)
    return birth, death


def birth_death_terms(
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    i: ArrayLike,
    is_birth: ArrayLike,
    slot: ArrayLike,
    slot_weights: jax.Array,
) -> jax.Array:
    """Everything in log rho but the likelihood ratio: IBP, slot and move-type choices, and
    the data-driven proposal's density (see the module docstring); ``i``, ``is_birth``,
    ``slot``, ``slot_weights`` as in `birth_death_log_ratio`."""
    num_skills = state.features.shape[1]
    row = state.features[i]
    counts = jnp.sum(state.features, axis=0)
    concentration = jnp.asarray(config.concentration, state.log_policies.dtype)
    terms = move_prior_terms(
        is_birth,
        jnp.sum(counts > 0),
        jnp.sum(row & (counts == 1)),
        jnp.sum(row),
        state.mass,
        concentration,
        data.num_present,
        num_skills,
    )
    if config.birth_proposal != "data":
        return terms
    birth, death = proposal_terms(
        slot_weights, state.reward_weights[slot], data.birth_pool[data.birth_sets[i]], config
    )
    return terms + jnp.where(is_birth, birth, death)


def _candidate_marginals(state: NPBRSState, data: NPBRSData, proposers, born_columns, dying):
    """Log marginals of the trajectories ``proposers`` (int[P]) now, after a birth
    into each slot j, and after the death of ``dying[p]``: float[P], float[P, K], float[P].

    They stay valid through the pass until trajectory i's own move: its row changes only
    then, its unique skills stay unique (others only add fresh slots or drop their own
    unique ones), and the born skill's column does not depend on the slot (``"data"``: w*
    drawn up front, ``born_columns[..., p]``; ``"prior"``: the slot's own weights, which no
    move of the pass changes). All (K + 2) P of them are one batched forward pass.
    """
    num_skills = state.features.shape[1]
    num_proposing = proposers.shape[0]
    log_likelihoods = rows_log_likelihoods(
        state.log_policies, data.states[proposers], data.actions[proposers]
    )  # [T, P, K]
    rows = state.features[proposers].T  # [K, P]
    eta = state.transition_weights[proposers]
    lengths = data.lengths[proposers]
    slots = jnp.arange(num_skills)
    # batch layout: births into slot 0 (P), ..., into slot K-1 (P), deaths (P), current (P)
    born_rows = [rows | (slots[:, None] == j) for j in range(num_skills)]
    dead_rows = rows & (slots[:, None] != dying[None, :])
    active = jnp.concatenate(born_rows + [dead_rows, rows], axis=1)
    if born_columns is None:
        born_likelihoods = [log_likelihoods] * num_skills
    else:
        born_steps = born_columns[
            data.states[proposers, :-1], data.actions[proposers], jnp.arange(num_proposing)[:, None]
        ].T  # [T, P]
        born_likelihoods = [log_likelihoods.at[..., j].set(born_steps) for j in range(num_skills)]
    likelihoods = jnp.concatenate(born_likelihoods + [log_likelihoods] * 2, axis=1)
    copies = num_skills + 2
    marginals = rows_log_marginals(
        likelihoods,
        rows_transitions(jnp.tile(eta, (copies, 1, 1)), active),
        active,
        jnp.tile(lengths, copies),
    )
    births = marginals[: num_skills * num_proposing].reshape(num_skills, num_proposing).T
    deaths = marginals[num_skills * num_proposing : (num_skills + 1) * num_proposing]
    current = marginals[(num_skills + 1) * num_proposing :]
    return current, births, deaths


def _proposing_trajectories(key, data: NPBRSData, config: NPBRSConfig):
    """(proposers int[P], visit int[P]): which trajectories propose this sweep, and the
    random order in which the pass visits them (positions into ``proposers``).

    The non-frozen rows (``data.free_rows``; frozen and padding rows never move, so
    proposing for them would waste the pass): all of them when there are at most
    ``config.birth_death_per_sweep``, else that many drawn uniformly without replacement.
    The subset does not depend on the chain's state, so each sweep is a mixture of exact
    moves.
    """
    free = data.free_rows
    if free.shape[0] <= config.birth_death_per_sweep:
        return free, jax.random.permutation(key, free.shape[0])
    scores = jax.random.gumbel(key, free.shape, data.reward_features.dtype)
    picks = jax.lax.top_k(scores, config.birth_death_per_sweep)[1]
    return free[picks], jnp.arange(config.birth_death_per_sweep)


def birth_death(key: jax.Array, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    """One birth-or-death proposal per proposing trajectory (`_proposing_trajectories`).

    Everything trajectory i's move needs that no earlier move of the pass can change is
    decided up front: the move type (it depends on i's own row: its unique skills stay
    unique and its size changes only by its own move), the skill a death would remove, the
    reward weights w* of a data-driven birth with their log-policies (one batched soft value
    iteration), and every candidate likelihood (`_candidate_marginals`). The sequential pass
    then carries only the column counts m_k, which decide the free slots, K+ and the IBP
    terms, and the accepted moves are written into the state after it.

    Under the ``"data"`` proposal the weights of an unused slot are read by no move (a birth
    draws new ones), so they are not part of the chain's state: a death leaves the dying
    skill's weights in its slot instead of redrawing them from the prior, and its ratio is
    the inverse of the birth's (``log q_i(w) - log p0(w)``). Under ``"prior"`` an unused
    slot's weights are a prior draw of the product space, which a birth takes as w* and a
    death leaves in place.

    info: (proposed int32[2], accepted int32[2]) over (birth, death), and the number of
    births blocked because every slot was in use.
    """
    num_skills = state.features.shape[1]
    data_driven = config.birth_proposal == "data"
    # every draw and term in the state's float dtype (the default float is float64 under x64)
    dtype = state.log_policies.dtype
    key_order, key_type, key_slot, key_born, key_dying, key_accept = jax.random.split(key, 6)
    proposers, visit = _proposing_trajectories(key_order, data, config)
    num_proposing = proposers.shape[0]
    counts = jnp.sum(state.features, axis=0).astype(jnp.int32)
    rows = state.features[proposers]  # [P, K]
    unique = rows & (counts == 1)[None, :]
    num_unique, row_size = jnp.sum(unique, axis=1), jnp.sum(rows, axis=1)
    is_birth = jax.random.uniform(key_type, (num_proposing,), dtype) < jnp.exp(
        move_type_log_probability(True, num_unique, row_size)
    )
    dying = jnp.argmax(
        jnp.where(unique, jax.random.gumbel(key_dying, unique.shape, dtype), -jnp.inf), axis=1
    )
    # A birth takes the free slot of highest score: uniform over the slots free at its turn.
    slot_scores = jax.random.gumbel(key_slot, (num_proposing, num_skills), dtype)
    born_columns = born = born_values = None
    proposal = jnp.zeros((2, num_proposing), dtype)
    if data_driven:
        sets = data.birth_sets[proposers]  # [P, W] into the pool
        born, row = draw_proposals(key_born, data.birth_pool, sets, config)
        start = None  # soft value iteration from the values of the pool row drawn around
        if data.birth_pool_values is not None:
            start = jnp.where(row[None] >= 0, data.birth_pool_values[:, jnp.maximum(row, 0)], 0.0)
        born_columns, born_values = skill_tables(data, born, config, start)
        std = config.reward_prior_std
        log_prior = jax.vmap(reward_weights_log_prior, in_axes=(0, None))
        dying_weights = state.reward_weights[dying]
        proposal = jnp.stack(
            [
                log_prior(born, std) - pool_log_densities(born, data.birth_pool, sets, config),
                pool_log_densities(dying_weights, data.birth_pool, sets, config)
                - log_prior(dying_weights, std),
            ]
        )
    current, births, deaths = _candidate_marginals(state, data, proposers, born_columns, dying)
    movable = ~data.frozen[proposers]
    log_uniforms = jnp.log(jax.random.uniform(key_accept, (num_proposing,), dtype))

    def trajectory(counts, p):
        active = counts > 0
        num_active = jnp.sum(active)
        free_slot = jnp.argmax(jnp.where(active, -jnp.inf, slot_scores[p]))
        slot = jnp.where(is_birth[p], free_slot, dying[p])
        can_move = movable[p] & jnp.where(is_birth[p], num_active < num_skills, True)
        # c in the state's dtype, made in the loop body, where it stays an inline constant
        # as the Python float was (a constant from outside would become a loop operand)
        concentration = jnp.asarray(config.concentration, dtype)
        terms = move_prior_terms(
            is_birth[p],
            num_active,
            num_unique[p],
            row_size[p],
            state.mass,
            concentration,
            data.num_present,
            num_skills,
        )
        terms = terms + jnp.where(is_birth[p], proposal[0, p], proposal[1, p])
        candidate = jnp.where(is_birth[p], births[p, slot], deaths[p])
        ratio = jnp.where(can_move, candidate - current[p] + terms, -jnp.inf)
        accept = can_move & (log_uniforms[p] < ratio)
        counts = counts.at[slot].add(jnp.where(accept, jnp.where(is_birth[p], 1, -1), 0))
        blocked = is_birth[p] & movable[p] & (num_active == num_skills)
        return counts, (slot, accept, can_move, blocked)

    _, (slots_visited, accepted_visited, moved_visited, blocked_visited) = jax.lax.scan(
        trajectory, counts, visit
    )
    slots = (
        jnp.zeros(num_proposing, jnp.int32).at[visit].set(slots_visited.astype(jnp.int32))
    )  # argmax's default int is int64 under x64
    accepted = jnp.zeros(num_proposing, bool).at[visit].set(accepted_visited)
    moved = jnp.zeros(num_proposing, bool).at[visit].set(moved_visited)
    features = state.features.at[proposers, slots].set(
        jnp.where(accepted, is_birth, rows[jnp.arange(num_proposing), slots])
    )
    state = state._replace(features=features)
    if data_driven:
        # Accepted births went into distinct slots (a newborn skill is unique to its
        # trajectory, which moves once, so its slot is never free again in the pass).
        into = accepted & is_birth
        hits = into[:, None] & (slots[:, None] == jnp.arange(num_skills)[None, :])  # [P, K]
        source = jnp.argmax(hits, axis=0)
        born_into = jnp.any(hits, axis=0)
        state = state._replace(
            reward_weights=jnp.where(born_into[:, None], born[source], state.reward_weights),
            log_policies=jnp.where(born_into, born_columns[..., source], state.log_policies),
            soft_values=jnp.where(born_into, born_values[:, source], state.soft_values),
        )
    proposed_counts = jnp.stack([jnp.sum(moved & is_birth), jnp.sum(moved & ~is_birth)])
    accepted_counts = jnp.stack([jnp.sum(accepted & is_birth), jnp.sum(accepted & ~is_birth)])
    return state, (
        proposed_counts.astype(jnp.int32),
        accepted_counts.astype(jnp.int32),
        jnp.sum(blocked_visited).astype(jnp.int32),
    )
