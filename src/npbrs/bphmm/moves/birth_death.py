"""Unique features: reversible-jump birth and death of skills used by one trajectory only.

For each proposing trajectory i (random order; all of them, or a random subset of
``birth_death_per_sweep`` non-frozen ones on large data sets) with u unique skills (used
by i alone):
propose a *birth* with probability p_birth(i) (1 when no death is possible, else 1/2) or a
*death* otherwise. A death is possible when u >= 1 and i keeps at least one skill.

Birth: a free slot chosen uniformly among the K_max - K+ free ones (none free: the move is
blocked and counted), with reward weights w*:
- ``"prior"`` proposal: the slot's own weights, already a prior draw (product space), so
  the value does not change and the prior terms cancel;
- ``"data"`` proposal: w* ~ q_i = 1/2 p0 + 1/2 (1/W) sum_w N(mu_iw, s^2 I), mu_iw MAP
  MaxEnt-IRL fits to W windows of the demonstrations (trajectory i's own, or a shared pool)
  computed once before sampling, so q_i is a fixed, real density and the move stays exact.
  The reverse death redraws the dying slot from p0.

    log rho_birth = [log p(a_i | f_i') - log p(a_i | f_i)] + [log p(F') - log p(F)]
                    + log(K_max - K+) - log(u + 1)          slot choice vs dying-skill choice
                    + log p_death(i') - log p_birth(i)      move-type choice
                    + log p0(w*) - log q_i(w*)              ("data" only)

with log p(F') - log p(F) = log lambda - log(K_max - K+), lambda = gamma c / (c + N - 1), so
the slot terms cancel and log lambda - log(u + 1) remains (DESIGN §7). Death is the inverse.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from npbrs.bphmm.ibp import birth_log_prior_ratio
from npbrs.bphmm.likelihood import (
    reward_weights_log_prior,
    skill_tables,
    trajectory_log_marginal,
)
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState

__all__ = [
    "birth_death",
    "birth_death_log_ratio",
    "birth_death_terms",
    "birth_proposal_log_density",
    "move_type_log_probability",
]


def birth_proposal_log_density(weights, means, config: NPBRSConfig):
    """log q_i(w) of the data-driven proposal; ``means`` float[W, d] of trajectory i."""
    std = config.data_proposal_std
    d = weights.shape[-1]
    log_gauss = (
        -0.5 * jnp.sum(((weights[None, :] - means) / std) ** 2, axis=1)
        - d * jnp.log(std) - 0.5 * d * jnp.log(2.0 * jnp.pi)
    )  # fmt: skip
    log_data = logsumexp(log_gauss) - jnp.log(means.shape[0])
    log_prior = reward_weights_log_prior(weights, config.reward_prior_std)
    return jnp.logaddexp(log_prior, log_data) - jnp.log(2.0)


def _death_possible(num_unique, row_size):
    return (num_unique >= 1) & (row_size >= 2)


def move_type_log_probability(is_birth, num_unique, row_size):
    """log p(birth) or log p(death) for a row with ``num_unique`` unique of ``row_size`` skills."""
    possible = _death_possible(num_unique, row_size)
    p_birth = jnp.where(possible, 0.5, 1.0)
    return jnp.where(is_birth, jnp.log(p_birth), jnp.log(1.0 - p_birth))


def _draw_proposal(key, means, config: NPBRSConfig):
    key_mix, key_mean, key_noise = jax.random.split(key, 3)
    d = means.shape[1]
    noise = jax.random.normal(key_noise, (d,))
    component = jax.random.randint(key_mean, (), 0, means.shape[0])
    from_data = means[component] + config.data_proposal_std * noise
    from_prior = config.reward_prior_std * noise
    return jnp.where(jax.random.uniform(key_mix) < 0.5, from_prior, from_data)


def birth_death_log_ratio(state: NPBRSState, data: NPBRSData, config: NPBRSConfig, i,
                          is_birth, slot, slot_weights, slot_column):
    """Log acceptance ratio of a birth into free ``slot`` or the death of unique ``slot``.

    Args:
        state, data, config: the chain.
        i: the trajectory; is_birth: bool[]; slot: int[].
        slot_weights: float[d], the slot's reward weights after the move (w* for a birth; a
            fresh prior draw for a death under the ``"data"`` proposal; unchanged otherwise).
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
    return candidate - current + birth_death_terms(state, data, config, i, is_birth, slot,
                                                   slot_weights)


def birth_death_terms(state: NPBRSState, data: NPBRSData, config: NPBRSConfig, i, is_birth,
                      slot, slot_weights):
    """Everything in log rho but the likelihood ratio: IBP, slot and move-type choices, and
    the data-driven proposal's density (see the module docstring)."""
    num_trajectories, num_skills = state.features.shape
    features = state.features
    row = features[i]
    counts = jnp.sum(features, axis=0)
    unique = row & (counts == 1)
    num_unique, row_size = jnp.sum(unique), jnp.sum(row)
    num_active = jnp.sum(counts > 0)
    num_free = num_skills - num_active
    ibp_terms = (state.mass, config.concentration, num_trajectories, num_skills)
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
    proposal = 0.0
    if config.birth_proposal == "data":
        means_i = data.birth_pool[data.birth_sets[i]]
        std = config.reward_prior_std
        w_born, w_dying = slot_weights, state.reward_weights[slot]
        birth_proposal = reward_weights_log_prior(w_born, std) - birth_proposal_log_density(
            w_born, means_i, config
        )
        death_proposal = birth_proposal_log_density(
            w_dying, means_i, config
        ) - reward_weights_log_prior(w_dying, std)
        proposal = jnp.where(is_birth, birth_proposal, death_proposal)
    return jnp.where(is_birth, birth_terms, death_terms) + proposal


_marginals = jax.vmap(trajectory_log_marginal)  # over trajectories


def _candidate_marginals(state: NPBRSState, data: NPBRSData, proposers, born_columns, dying):
    """Log marginals of the trajectories ``proposers`` (int[P]) now, after a birth
    into each slot j, and after the death of ``dying[p]``: float[P], float[P, K], float[P].

    They stay valid through the pass until trajectory i's own move: its row changes only
    then, its unique skills stay unique (others only add fresh slots or drop their own
    unique ones), and the born skill's column does not depend on the slot (``"data"``: w*
    drawn up front, ``born_columns[..., p]``; ``"prior"``: the slot's own weights, which no
    move of the pass changes).
    """
    num_skills = state.features.shape[1]
    states, actions = data.states[proposers, :-1], data.actions[proposers]
    ll = state.log_policies[states, actions]  # [P, T, K]
    eta, rows = state.transition_weights[proposers], state.features[proposers]
    lengths = data.lengths[proposers]
    num_proposing = proposers.shape[0]
    current = _marginals(ll, eta, rows, lengths)
    slots = jnp.arange(num_skills)

    def births_of(ll_i, eta_i, row_i, length, born_i):  # born_i: float[T] or None
        def one(j):
            column = ll_i[:, j] if born_i is None else born_i
            return trajectory_log_marginal(ll_i.at[:, j].set(column), eta_i,
                                           row_i.at[j].set(True), length)

        return jax.vmap(one)(slots)

    born_steps = None
    if born_columns is not None:  # float[S, A, P] -> each proposer's own born column
        born_steps = jax.vmap(lambda s, a, p: born_columns[s, a, p])(
            states, actions, jnp.arange(num_proposing)
        )  # [P, T]
    births = jax.vmap(births_of, in_axes=(0, 0, 0, 0, None if born_steps is None else 0))(
        ll, eta, rows, lengths, born_steps
    )
    deaths = _marginals(ll, eta, rows.at[jnp.arange(num_proposing), dying].set(False),
                        lengths)
    return current, births, deaths


def _proposing_trajectories(key, data: NPBRSData, config: NPBRSConfig, num_trajectories: int):
    """(proposers int[P], visit int[P]): which trajectories propose this sweep, and the
    random order in which the pass visits them (positions into ``proposers``).

    All of them when there are at most ``config.birth_death_per_sweep``, else that many
    drawn uniformly without replacement among the non-frozen ones (frozen rows never move,
    so drawing them would waste the pass). The subset does not depend on the chain's state,
    so each sweep is a mixture of exact moves.
    """
    if num_trajectories <= config.birth_death_per_sweep:
        return jnp.arange(num_trajectories), jax.random.permutation(key, num_trajectories)
    scores = jnp.where(data.frozen, -jnp.inf, jax.random.gumbel(key, (num_trajectories,)))
    proposers = jax.lax.top_k(scores, config.birth_death_per_sweep)[1]
    return proposers, jnp.arange(config.birth_death_per_sweep)


def birth_death(key, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    """One birth-or-death proposal per proposing trajectory (`_proposing_trajectories`).

    The likelihood ratios come from `_candidate_marginals`, one batched forward pass before
    the sequential pass, which then only does the choices and the bookkeeping.

    info: (proposed int32[2], accepted int32[2]) over (birth, death), and the number of
    births blocked because every slot was in use.
    """
    num_trajectories, num_skills = state.features.shape
    data_driven = config.birth_proposal == "data"
    key_order, key_steps, key_born, key_fresh, key_dying = jax.random.split(key, 5)
    proposers, visit = _proposing_trajectories(key_order, data, config, num_trajectories)
    num_proposing = proposers.shape[0]
    step_keys = jax.random.split(key_steps, num_trajectories)
    counts = jnp.sum(state.features, axis=0)
    # The skill trajectory i would lose in a death, drawn up front among its unique skills
    # (that set does not change before i's own move).
    unique = state.features & (counts == 1)[None, :]
    dying_all = jnp.argmax(
        jnp.where(unique, jax.random.gumbel(key_dying, unique.shape), -jnp.inf), axis=1
    )
    born_columns = born = fresh_prior = fresh_columns = born_values = fresh_values = None
    if data_driven:
        # The candidates do not depend on the chain, so they are drawn up front and their
        # log-policies come from one batched soft value iteration instead of one per move.
        means = data.birth_pool[data.birth_sets[proposers]]  # [P, W, d]
        born = jax.vmap(lambda k, m: _draw_proposal(k, m, config))(
            jax.random.split(key_born, num_proposing), means
        )
        fresh_prior = config.reward_prior_std * jax.random.normal(
            key_fresh, (num_proposing, state.reward_weights.shape[1])
        )
        columns, values = skill_tables(data, jnp.concatenate([born, fresh_prior]), config)
        born_columns, born_values = columns[..., :num_proposing], values[:, :num_proposing]
        fresh_columns, fresh_values = columns[..., num_proposing:], values[:, num_proposing:]
    current, births, deaths = _candidate_marginals(state, data, proposers, born_columns,
                                                   dying_all[proposers])

    def trajectory(carry, inputs):
        state, proposed, accepted, blocked = carry
        p, i, key_i = inputs
        key_type, key_slot, key_accept = jax.random.split(key_i, 3)
        row = state.features[i]
        counts = jnp.sum(state.features, axis=0)
        active = counts > 0
        num_unique, num_free = jnp.sum(row & (counts == 1)), num_skills - jnp.sum(active)
        is_birth = jax.random.uniform(key_type) < jnp.exp(
            move_type_log_probability(True, num_unique, jnp.sum(row))
        )
        free_slot = jnp.argmax(jnp.where(~active, jax.random.gumbel(key_slot, (num_skills,)),
                                         -jnp.inf))
        slot = jnp.where(is_birth, free_slot, dying_all[i])
        can_move = ~data.frozen[i] & jnp.where(is_birth, num_free > 0, num_unique > 0)
        if data_driven:
            fresh = jnp.where(is_birth, born[p], fresh_prior[p])
            column = jnp.where(is_birth, born_columns[..., p], fresh_columns[..., p])
            values = jnp.where(is_birth, born_values[:, p], fresh_values[:, p])
        else:  # the slot keeps its weights: an inactive slot's are already a prior draw
            fresh = state.reward_weights[slot]
            column = state.log_policies[..., slot]
            values = state.soft_values[:, slot]
        candidate = jnp.where(is_birth, births[p, slot], deaths[p])
        ratio = candidate - current[p] + birth_death_terms(state, data, config, i, is_birth,
                                                           slot, fresh)
        ratio = jnp.where(can_move, ratio, -jnp.inf)
        accept = can_move & (jnp.log(jax.random.uniform(key_accept)) < ratio)
        features = state.features.at[i, slot].set(jnp.where(accept, is_birth, row[slot]))
        weights = state.reward_weights.at[slot].set(
            jnp.where(accept, fresh, state.reward_weights[slot])
        )
        table = state.log_policies.at[..., slot].set(
            jnp.where(accept, column, state.log_policies[..., slot])
        )
        soft_values = state.soft_values.at[:, slot].set(
            jnp.where(accept, values, state.soft_values[:, slot])
        )
        state = state._replace(features=features, reward_weights=weights, log_policies=table,
                               soft_values=soft_values)
        move = jnp.where(is_birth, 0, 1)
        proposed = proposed.at[move].add(can_move.astype(jnp.int32))
        accepted = accepted.at[move].add(accept.astype(jnp.int32))
        blocked = blocked + (is_birth & (num_free == 0) & ~data.frozen[i])
        return (state, proposed, accepted, blocked), None

    zeros = jnp.zeros(2, jnp.int32)
    (state, proposed, accepted, blocked), _ = jax.lax.scan(
        trajectory, (state, zeros, zeros, jnp.int32(0)),
        (visit, proposers[visit], step_keys[proposers[visit]]),
    )
    return state, (proposed, accepted, blocked)
