"""Split-merge of skills: one Metropolis-Hastings move that changes K+ by one for many
trajectories at once (after Hughes, Fox & Sudderth 2012, here with explicit modes and
non-conjugate MaxEnt-IRL emissions).

Birth/death creates a skill for one trajectory at a time, which at N in the hundreds
cannot pay the IBP's price of a unique feature; a split proposes the new skill already
shared by every trajectory that used the skill it splits.

**Anchors.** Two distinct (trajectory, step) positions drawn uniformly among the real steps
of the free rows, (i, t_i) first, (j, t_j) second. The choice does not depend on the state,
so it is the same in a move and its reverse. If z_i,t_i = z_j,t_j = k the move proposes a
split of k, otherwise the merge of a = z_i,t_i and b = z_j,t_j.

**Split** of k into a = k (same slot, same reward) and a free slot b chosen uniformly among
the K_max - K+ free ones, with reward w_b: the slot's own weights under the ``"prior"``
birth proposal (product space); under ``"data"`` a draw from

    q(w_b) = 1/2 p0(w_b) + 1/2 N(w_b; m, s^2 I),   s = ``data_proposal_std``,

whose centre m comes from a *launch* (Jain & Neal 2004's device for non-conjugate
split-merge): starting from a birth-pool fit of one of anchor j's windows, the merged
state's k-steps are split once by the restricted passes below, and m is that many
MaxEnt-IRL steps (`LAUNCH_STEPS`) on the steps that went to b. The launch is drawn afresh
from the merged state whichever way the move goes (it reads F_m, z_m, w_a, eta and the
anchors, never w_b), so it is an auxiliary variable whose density cancels: the ratio needs
q(w_b) given the launch only. The prior component keeps a merge's reverse term
log q(w_b) - log p0(w_b) >= -log 2. Then, independently for every trajectory l that
holds k (the set S):

- an allocation c_l in {a, b, ab} (which of the two slots its row keeps), drawn with
  probability proportional to L_l(c) (below), and
- its modes, by restricted forward filtering and backward sampling: the steps where
  z_l = k become a or b (among the slots c_l keeps), the anchors pinned (t_i to a, t_j to
  b), every other step keeping its mode.

L_l(c) = sum over those relabellings of p(z_l' | f_l', eta_l) p(a_l | z_l', w) is the
restricted forward algorithm's marginal, so the proposal density of (c_l, z_l') is
p(z_l' | f_l', eta_l) p(a_l | z_l', w) / sum_c L_l(c).

**Merge** of a and b is deterministic: every row holding a or b holds a, modes b -> a, slot b
freed (its weights stay, read by no move under ``"data"``, the product space's value under
``"prior"``). It is the unique reverse of the split that produced the state, since merging
undoes exactly the relabelling and the column split.

**Acceptance.** With (F_m, z_m) the merged state and (F_s, z_s) the split one, and J_l the
joint p(z_m,l | f_m,l, eta_l) p(a_l | z_m,l, w) of the merged state, the joint terms of the
split state cancel against the proposal density, leaving

    log R = log p(F_s) - log p(F_m) + log(K_max - K+_m)
            + sum_{l in S} [log sum_c L_l(c) - log J_l]
            + log p0(w_b) - log q(w_b)                         ("data" only),

accepted with probability min(1, R) for a split and min(1, 1/R) for a merge. The transition
weights are not changed (a product-space slot's eta entries are prior draws that the new
column starts to use), nor are the hyperparameters.

A move is not proposed when a frozen row holds k (or a or b): frozen rows do not move, and
the condition is the same in the merged and the split state. A split finding no free slot
is blocked.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp
from jax.typing import ArrayLike

from npbrs.bphmm.hmm import emission_weights, sample_backward, scaled_forward
from npbrs.bphmm.ibp import ibp_log_prob
from npbrs.bphmm.likelihood import (
    reward_weights_log_prior,
    rows_initial,
    rows_log_likelihoods,
    rows_transitions,
    skill_tables,
    step_counts,
)
from npbrs.bphmm.moves.reward_proposal import draw_proposals, pool_log_densities
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState
from npbrs.irl.maxent import maxent_steps

__all__ = ["split_merge", "split_merge_log_ratio"]

#: MaxEnt-IRL steps from the launch's start to the centre of a data-driven w_b proposal.
LAUNCH_STEPS = 10

# The allocations c of a trajectory in S, in this order: keeps a only, b only, both.
_ALLOCATIONS = ((True, False), (False, True), (True, True))


def _anchors(key, data: NPBRSData):
    """(positions int[2] into ``data.free_rows``, steps int[2], ok bool[]): two distinct
    real steps of the free rows, uniformly and in order; ok is False with fewer than two."""
    lengths = data.lengths[data.free_rows]
    num_steps = data.max_length
    real = jnp.arange(num_steps)[None, :] < lengths[:, None]
    scores = jnp.where(
        real, jax.random.gumbel(key, real.shape, data.reward_features.dtype), -jnp.inf
    )
    _, flat = jax.lax.top_k(scores.ravel(), 2)
    return flat // num_steps, flat % num_steps, jnp.sum(real) >= 2


def _merge(features, modes, a, b):
    """(F_m, z_m): b merged into a."""
    merged = features.at[:, a].set(features[:, a] | features[:, b]).at[:, b].set(False)
    return merged, jnp.where(modes == b, a, modes)


def _restricted_passes(
    state: NPBRSState, data: NPBRSData, table, features, modes, a, b, positions, steps
):
    """The restricted forward passes over the free rows (batch B) in the merged state
    (``features``, ``modes``; b unused), with emission table ``table`` (slot b: w_b's).

    Returns (log L float[3, B] per allocation, log J float[B], and for drawing the split's
    modes: filtered float[T, K, 3, B], transitions float[K, K, 3, B], active bool[K, 3, B]).
    """
    rows = data.free_rows
    num_rows = rows.shape[0]
    num_skills = features.shape[1]
    lengths = data.lengths[rows]
    slots = jnp.arange(num_skills)
    z = modes[rows].T  # [T, B]
    padding = jnp.arange(z.shape[0])[:, None] >= lengths[None, :]
    point = (z[..., None] == slots) | padding[..., None]  # [T, B, K]: z_m itself
    pair = (slots == a) | (slots == b)
    relabel = jnp.where((z == a)[..., None], pair, point)
    relabel = relabel.at[steps[0], positions[0]].set(slots == a)  # the anchors are pinned
    relabel = relabel.at[steps[1], positions[1]].set(slots == b)
    base = features[rows].T  # [K, B]: rows of S hold a, no row holds b
    holds = base[a]
    options = [
        base.at[a].set(keeps_a & holds).at[b].set(keeps_b & holds)
        for keeps_a, keeps_b in _ALLOCATIONS
    ]
    active = jnp.concatenate(options + [base], axis=1)  # [K, 4B]
    allowed = jnp.concatenate([relabel] * 3 + [point], axis=1)  # [T, 4B, K]
    log_likelihoods = rows_log_likelihoods(table, data.states[rows], data.actions[rows])
    log_likelihoods = jnp.where(allowed, jnp.tile(log_likelihoods, (1, 4, 1)), -jnp.inf)
    all_lengths = jnp.tile(lengths, 4)
    weights, shift = emission_weights(log_likelihoods, active, all_lengths)
    transitions = rows_transitions(jnp.tile(state.transition_weights[rows], (4, 1, 1)), active)
    log_marginals, filtered = scaled_forward(weights, shift, transitions, rows_initial(active))
    split_axes = lambda x: x[..., : 3 * num_rows].reshape(*x.shape[:-1], 3, num_rows)  # noqa: E731
    return (
        log_marginals[: 3 * num_rows].reshape(3, num_rows),
        log_marginals[3 * num_rows :],
        split_axes(filtered),
        split_axes(transitions),
        split_axes(active),
    )


def split_merge_log_ratio(
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    a: ArrayLike,
    b: ArrayLike,
    table: jax.Array,
    w_b: jax.Array,
    positions: jax.Array,
    steps: jax.Array,
    split_features: jax.Array,
    centre: jax.Array | None = None,
) -> jax.Array:
    """log R of the module docstring between the split state (F = ``split_features``) and
    the merged one (``state``'s F and z with b merged into a; ``state`` itself when b is
    unused), with the emission table ``table`` (slot b: w_b's column), the anchors
    (``positions`` into the free rows, ``steps``) and, under the data-driven proposal, the
    launch's centre m of q(w_b).

    Shapes: ``a``, ``b`` int[]; ``table`` float[S, A, K]; ``w_b``, ``centre`` float[d];
    ``positions``, ``steps`` int[2] (anchor i, anchor j); ``split_features`` bool[N, K].
    """
    merged, modes = _merge(state.features, state.modes, a, b)
    log_l, log_j, *_ = _restricted_passes(state, data, table, merged, modes, a, b, positions, steps)
    return _ibp_difference(split_features, merged, state, data, config) + _other_terms(
        merged, data.free_rows, log_l, log_j, config, a, w_b, centre
    )


def _ibp_difference(
    split_features, merged, state: NPBRSState, data: NPBRSData, config: NPBRSConfig
):
    return ibp_log_prob(
        split_features, state.mass, config.concentration, data.num_present
    ) - ibp_log_prob(merged, state.mass, config.concentration, data.num_present)


def _other_terms(merged, rows, log_l, log_j, config: NPBRSConfig, a, w_b, centre):
    """Every term of log R but the IBP's: the slot choice, the allocations (``log_l``,
    ``log_j`` of the free ``rows``) and, under the data-driven proposal, w_b's prior over
    its proposal density."""
    num_skills = merged.shape[1]
    in_s = merged[rows, a]
    terms = jnp.log(num_skills - jnp.sum(jnp.any(merged, axis=0))) + jnp.sum(
        jnp.where(in_s, logsumexp(log_l, axis=0) - log_j, 0.0)
    )
    if config.birth_proposal == "data":
        log_prior = reward_weights_log_prior(w_b, config.reward_prior_std)
        terms = terms + log_prior - proposal_log_density(w_b, centre, config)
    return terms


def proposal_log_density(w: jax.Array, centre: jax.Array, config: NPBRSConfig) -> jax.Array:
    """log q(w) = log(1/2 p0(w) + 1/2 N(w; centre, s^2 I)): the data-driven proposal of
    `npbrs.bphmm.moves.reward_proposal` with the launch's centre as its one mean (``w``,
    ``centre`` float[d])."""
    return pool_log_densities(w[None], centre[None], jnp.zeros((1, 1), jnp.int32), config)[0]


def _pick(x, allocation):
    """x[..., allocation[l], l] of an array float[..., 3, B]."""
    index = allocation.reshape((1,) * (x.ndim - 1) + (-1,))
    return jnp.take_along_axis(x, index, axis=-2)[..., 0, :]


def _draw_split(key, passes, merged, merged_modes, data: NPBRSData, a, b):
    """(F_s, z_s): allocations drawn with probability proportional to L_l(c) and the
    restricted modes given them, from `_restricted_passes`' output."""
    log_l, _, filtered, transitions, active = passes
    rows = data.free_rows
    key_allocate, key_modes = jax.random.split(key)
    # draws in the likelihoods' dtype (the default float is float64 under x64)
    allocation = jnp.argmax(
        log_l + jax.random.gumbel(key_allocate, log_l.shape, log_l.dtype), axis=0
    )
    uniforms = jax.random.uniform(key_modes, (data.max_length, rows.shape[0]), filtered.dtype)
    drawn = sample_backward(
        uniforms,
        _pick(filtered, allocation),
        _pick(transitions, allocation),
        _pick(active, allocation),
        data.lengths[rows],
    ).T
    in_s = merged[rows, a]
    keeps = jnp.array(_ALLOCATIONS)[allocation]  # [B, 2]
    features = merged.at[rows, a].set(jnp.where(in_s, keeps[:, 0], merged[rows, a]))
    features = features.at[rows, b].set(in_s & keeps[:, 1])
    modes = merged_modes.at[rows].set(jnp.where(in_s[:, None], drawn, merged_modes[rows]))
    return features, modes


def _launch_centre(
    key,
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    merged,
    merged_modes,
    a,
    b,
    positions,
    steps,
):
    """(m float[d], its soft values float[S]): the launch of the module docstring, from the
    merged state only: a pool fit of one of anchor j's windows, one split of the merged
    state with it, then `LAUNCH_STEPS` MaxEnt-IRL steps on the steps that went to b."""
    key_window, key_split = jax.random.split(key)
    sets = data.birth_sets[data.free_rows[positions[1]]]
    row = sets[jax.random.randint(key_window, (), 0, sets.shape[0])]
    start = data.birth_pool[row]
    initial = None if data.birth_pool_values is None else data.birth_pool_values[:, row, None]
    column, values = skill_tables(data, start[None], config, initial)
    table = state.log_policies.at[..., b].set(column[..., 0])
    passes = _restricted_passes(state, data, table, merged, merged_modes, a, b, positions, steps)
    _, launch_modes = _draw_split(key_split, passes, merged, merged_modes, data, a, b)
    on_b = jnp.where(launch_modes == b, 0, -1)
    counts = step_counts(
        data.states, data.actions, data.lengths, on_b, data.mdp.num_states, data.mdp.num_actions, 1
    )
    uses = jnp.maximum(jnp.sum(jnp.any(on_b == 0, axis=1)), 1).astype(jnp.float32)[None]
    fit = maxent_steps(
        data.mdp,
        data.reward_features,
        counts,
        uses,
        start[None],
        column,
        values,
        config.map_config(),
        LAUNCH_STEPS,
    )
    return fit.weights[0], fit.values[:, 0]


def _one_proposal(key, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    num_skills = state.features.shape[1]
    key_anchor, key_slot, key_launch, key_born, key_split, key_accept = jax.random.split(key, 6)
    rows = data.free_rows
    positions, steps, anchored = _anchors(key_anchor, data)
    first, second = rows[positions[0]], rows[positions[1]]
    a = state.modes[first, steps[0]]
    is_split = a == state.modes[second, steps[1]]
    used = jnp.any(state.features, axis=0)
    dtype = state.log_policies.dtype  # of every draw (the default float is float64 under x64)
    slot_scores = jax.random.gumbel(key_slot, (num_skills,), dtype)
    free_slot = jnp.argmax(jnp.where(used, -jnp.inf, slot_scores))
    b = jnp.where(is_split, free_slot, state.modes[second, steps[1]])
    merged, merged_modes = _merge(state.features, state.modes, a, b)
    # w_b and its emission column: under "data" a split's draw from q (around the launch's
    # centre), else the slot's own.
    w_b, column, values = (
        state.reward_weights[b],
        state.log_policies[..., b],
        state.soft_values[:, b],
    )
    centre = None
    if config.birth_proposal == "data":
        centre, centre_values = _launch_centre(
            key_launch, state, data, config, merged, merged_modes, a, b, positions, steps
        )
        born, component = draw_proposals(
            key_born, centre[None], jnp.zeros((1, 1), jnp.int32), config
        )
        born = born[0]
        born_column, born_values = skill_tables(
            data, born[None], config, jnp.where(component >= 0, centre_values[:, None], 0.0)
        )
        w_b = jnp.where(is_split, born, w_b)
        column = jnp.where(is_split, born_column[..., 0], column)
        values = jnp.where(is_split, born_values[:, 0], values)
    table = state.log_policies.at[..., b].set(column)
    passes = _restricted_passes(state, data, table, merged, merged_modes, a, b, positions, steps)
    proposed, proposed_modes = _draw_split(key_split, passes, merged, merged_modes, data, a, b)
    split_features = jnp.where(is_split, proposed, state.features)
    log_l, log_j = passes[:2]
    log_ratio = _ibp_difference(split_features, merged, state, data, config) + _other_terms(
        merged, rows, log_l, log_j, config, a, w_b, centre
    )
    log_ratio = jnp.nan_to_num(jnp.where(is_split, log_ratio, -log_ratio), nan=-jnp.inf)
    possible = (
        anchored & ~jnp.any(merged[:, a] & data.frozen) & (~is_split | (jnp.sum(used) < num_skills))
    )
    accept = possible & (jnp.log(jax.random.uniform(key_accept, dtype=dtype)) < log_ratio)
    born_in = accept & is_split
    state = state._replace(
        features=jnp.where(accept, jnp.where(is_split, proposed, merged), state.features),
        modes=jnp.where(accept, jnp.where(is_split, proposed_modes, merged_modes), state.modes),
        reward_weights=state.reward_weights.at[b].set(
            jnp.where(born_in, w_b, state.reward_weights[b])
        ),
        log_policies=state.log_policies.at[..., b].set(
            jnp.where(born_in, column, state.log_policies[..., b])
        ),
        soft_values=state.soft_values.at[:, b].set(
            jnp.where(born_in, values, state.soft_values[:, b])
        ),
    )
    info = (
        jnp.stack([possible & is_split, possible & ~is_split]).astype(jnp.int32),
        jnp.stack([accept & is_split, accept & ~is_split]).astype(jnp.int32),
    )
    return state, info


def split_merge(key: jax.Array, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    """``config.split_merge_per_sweep`` split-or-merge proposals in turn.

    info: (proposed int32[2], accepted int32[2]) over (split, merge).
    """

    def body(state, key):
        return _one_proposal(key, state, data, config)

    keys = jax.random.split(key, config.split_merge_per_sweep)
    state, (proposed, accepted) = jax.lax.scan(body, state, keys)
    return state, (jnp.sum(proposed, axis=0), jnp.sum(accepted, axis=0))
