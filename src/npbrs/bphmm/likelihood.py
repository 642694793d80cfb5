"""The pieces of the NPBRS log joint, computed from a state's cached arrays.

Every move's acceptance ratio is a difference of these terms, and `log_joint` adds them
all up; `npbrs.bphmm.model` is the same density written as a NumPyro model, and the tests
check the two agree.

    log p = log p(gamma, alpha, kappa)                       Gamma hyperpriors (sampled ones)
          + log IBP(F | gamma, c)                            slot-labelled, K+ <= K_max
          + sum_{i,j,k} log Gamma(eta_ijk | alpha + kappa [j = k], 1)
          + sum_k log N(w_k | 0, sigma_w^2 I)
          + sum_i log p(z_i | f_i, eta_i)                    uniform start, pi_i = eta_i | f_i
          + sum_{i,t} log pi_{z_it}(a_it | s_it)             the MaxEnt-IRL emission
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln, logsumexp
from jax.typing import ArrayLike

from npbrs.bphmm.hmm import (
    emission_weights,
    forward_filter,
    mask_weights,
    scaled_forward,
)
from npbrs.bphmm.ibp import ibp_log_prob
from npbrs.bphmm.state import GammaPrior, NPBRSConfig, NPBRSData, NPBRSState
from npbrs.rl.soft import log_policies, log_policies_and_values

__all__ = [
    "emission_log_likelihoods",
    "log_transition_matrix",
    "log_initial_distribution",
    "trajectory_log_marginal",
    "rows_log_likelihoods",
    "rows_transitions",
    "rows_initial",
    "rows_log_marginals",
    "trajectory_log_likelihoods",
    "skill_log_policies",
    "skill_tables",
    "gamma_log_density",
    "transition_weights_log_prior",
    "reward_weights_log_prior",
    "modes_log_prob",
    "emissions_log_likelihood",
    "hyperparameters_log_prior",
    "log_joint",
    "modes_log_marginal",
    "transition_counts",
    "ModeStatistics",
    "mode_statistics",
    "add_mode_statistics",
    "mode_statistics_log_marginal",
    "mode_statistics_log_ratio",
    "step_counts",
    "SweepStatistics",
    "frozen_statistics",
    "sweep_statistics",
    "collapsed_log_joint",
]


def skill_log_policies(
    data: NPBRSData, reward_weights: ArrayLike, config: NPBRSConfig
) -> jax.Array:
    """float[S, A, K]: log pi_k(a | s) of R_k = phi w_k by soft value iteration
    (``reward_weights`` float[K, d])."""
    return log_policies(data.mdp, data.reward_features, reward_weights, config.soft_vi)


def skill_tables(
    data: NPBRSData,
    reward_weights: ArrayLike,
    config: NPBRSConfig,
    initial_values: ArrayLike | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(log-policies float[S, A, K], soft values float[S, K]) of the skills' rewards, soft
    value iteration warm-started from ``initial_values`` float[S, K] (e.g. the state's cached
    values); ``reward_weights`` float[K, d]."""
    return log_policies_and_values(
        data.mdp, data.reward_features, reward_weights, config.soft_vi, initial_values
    )


def emission_log_likelihoods(
    log_policy_table: jax.Array, states: jax.Array, actions: jax.Array
) -> jax.Array:
    """float[N, T, K]: log pi_k(a_t | s_t) for every step and skill (padding included), of
    the table float[S, A, K], ``states`` int[N, T + 1] and ``actions`` int[N, T]."""
    return log_policy_table[states[:, :-1], actions]


def log_transition_matrix(transition_weights: jax.Array, active: jax.Array) -> jax.Array:
    """float[K, K]: log pi[j, k] = log(eta[j, k] / sum_{k' active} eta[j, k']), -inf off f
    (eta float[K, K], ``active`` bool[K])."""
    both = active[:, None] & active[None, :]
    log_eta = jnp.where(both, jnp.log(transition_weights), -jnp.inf)
    norm = logsumexp(log_eta, axis=1, keepdims=True)
    return jnp.where(both, log_eta - jnp.where(jnp.isfinite(norm), norm, 0.0), -jnp.inf)


def log_initial_distribution(active: jax.Array) -> jax.Array:
    """float[K]: uniform over the active slots (bool[K])."""
    count = jnp.maximum(jnp.sum(active), 1)
    return jnp.where(active, -jnp.log(count.astype(jnp.float32)), -jnp.inf)


def trajectory_log_marginal(
    log_likelihoods: jax.Array, transition_weights: jax.Array, active: jax.Array, length: ArrayLike
) -> jax.Array:
    """float[]: log p(a_i | s_i, f_i, eta_i, w) with the modes summed out (forward algorithm),
    of ``log_likelihoods`` float[T, K], eta_i float[K, K], f_i bool[K], ``length`` int[]."""
    return forward_filter(
        log_likelihoods,
        log_transition_matrix(transition_weights, active),
        log_initial_distribution(active),
        active,
        length,
    ).log_marginal_likelihood


def rows_log_likelihoods(
    log_policy_table: jax.Array, states: jax.Array, actions: jax.Array
) -> jax.Array:
    """float[T, B, K]: log pi_k(a_t | s_t) of B trajectories, time-major (the input layout of
    the HMM core's `npbrs.bphmm.hmm.emission_weights`) of the table float[S, A, K];
    ``states`` int[B, T + 1],
    ``actions`` int[B, T]. One gather of table rows with time-major indices."""
    num_states, num_actions, num_skills = log_policy_table.shape
    rows = log_policy_table.reshape(num_states * num_actions, num_skills)
    return rows[(states[:, :-1] * num_actions + actions).T]


def rows_transitions(transition_weights: jax.Array, active: jax.Array) -> jax.Array:
    """float[K, K, B]: pi[j, k] = eta[j, k] / sum_{k' active} eta[j, k'] for j, k active, 0
    elsewhere, of B trajectories (``transition_weights`` float[B, K, K], ``active``
    bool[K, B])."""
    eta = jnp.transpose(transition_weights, (1, 2, 0))  # [K, K, B]
    both = active[:, None, :] & active[None, :, :]
    eta = jnp.where(both, eta, 0.0)
    row_sums = eta[:, 0]
    for k in range(1, eta.shape[1]):  # a reduction over a middle axis is slow on the CPU
        row_sums = row_sums + eta[:, k]
    return eta / jnp.where(row_sums > 0, row_sums, 1.0)[:, None, :]


def rows_initial(active: jax.Array) -> jax.Array:
    """float[K, B]: z_0 uniform over each trajectory's active slots (bool[K, B])."""
    count = jnp.sum(active, axis=0)
    return jnp.where(active, 1.0 / jnp.maximum(count, 1).astype(jnp.float32), 0.0)


def rows_log_marginals(
    log_likelihoods: jax.Array,
    transitions: jax.Array,
    active: jax.Array,
    lengths: jax.Array,
    weights: jax.Array | None = None,
    shift: jax.Array | None = None,
) -> jax.Array:
    """float[B]: log p(a_i | s_i, f_i, eta_i, w) with the modes summed out, for B
    trajectories at once (batch last: `rows_log_likelihoods` float[T, B, K],
    `rows_transitions` float[K, K, B], active bool[K, B], lengths int[B]); z_i0 is uniform
    on f_i. ``weights`` float[T, B, K], ``shift`` float[T, B]: emission weights already
    exponentiated over all slots (`npbrs.bphmm.hmm.emission_weights` with
    every slot in ``shift_slots``), masked here to ``active``."""
    if weights is None:
        weights, shift = emission_weights(log_likelihoods, active, lengths)
    else:
        weights = mask_weights(weights, active)
    return scaled_forward(weights, shift, transitions, rows_initial(active), keep_filtered=False)[0]


def trajectory_log_likelihoods(
    log_policy_table: jax.Array, data: NPBRSData, features: ArrayLike, transition_weights: jax.Array
) -> jax.Array:
    """float[N]: log p(a_i | s_i, f_i, eta_i, w) of every trajectory, the modes summed out by
    the forward filter (z_i0 uniform on f_i); 0 for rows without steps (padding rows).
    The table float[S, A, K], ``features`` bool[N, K], ``transition_weights`` float[N, K, K].

    This is the per-trajectory log-likelihood that the kernel records at every draw and
    that the model's observed site ``actions`` holds: the density of the demonstrated
    actions given the demonstrated states. The dynamics log P(s' | s, a) are left out: they
    do not depend on any parameter."""
    active = jnp.asarray(features, bool).T
    log_likelihoods = rows_log_likelihoods(log_policy_table, data.states, data.actions)
    marginals = rows_log_marginals(
        log_likelihoods, rows_transitions(transition_weights, active), active, data.lengths
    )
    return jnp.where(data.lengths > 0, marginals, 0.0)


def gamma_log_density(value: ArrayLike, shape: ArrayLike, rate: ArrayLike) -> jax.Array:
    """log Gamma(value; shape, rate), elementwise (the arguments broadcast together)."""
    # a Python-float rate in the dtype of value and shape (its log would be float64 under x64)
    rate = jnp.asarray(rate, jnp.result_type(value, shape, rate))
    return shape * jnp.log(rate) - gammaln(shape) + (shape - 1.0) * jnp.log(value) - rate * value


def transition_weights_log_prior(
    transition_weights: jax.Array, alpha: ArrayLike, kappa: ArrayLike
) -> jax.Array:
    """sum_{i,j,k} log Gamma(eta_ijk; alpha + kappa [j = k], 1), every slot (product space),
    of eta float[N, K, K] (any leading axes) and float[] ``alpha``, ``kappa``."""
    num_skills = transition_weights.shape[-1]
    shape = alpha + kappa * jnp.eye(num_skills, dtype=transition_weights.dtype)
    return jnp.sum(gamma_log_density(transition_weights, shape, 1.0))


def reward_weights_log_prior(reward_weights: jax.Array, std: ArrayLike) -> jax.Array:
    """float[]: sum of log N(w; 0, std^2) over every entry of ``reward_weights`` (float[d],
    or float[K, d])."""
    # the constants in the weights' dtype (a Python float's log is float64 under x64)
    dtype = reward_weights.dtype
    std = jnp.asarray(std, dtype)
    return jnp.sum(
        -0.5 * (reward_weights / std) ** 2
        - jnp.log(std)
        - 0.5 * jnp.log(jnp.asarray(2.0 * jnp.pi, dtype))
    )


def modes_log_prob(
    modes: jax.Array, features: jax.Array, transition_weights: jax.Array, lengths: jax.Array
) -> jax.Array:
    """float[N]: log p(z_i | f_i, eta_i); -inf if a mode leaves f_i (``modes`` int[N, T],
    ``features`` bool[N, K], eta float[N, K, K], ``lengths`` int[N])."""

    def one(z, active, weights, length):
        log_pi = log_transition_matrix(weights, active)
        log_init = log_initial_distribution(active)
        t = jnp.arange(z.shape[0])
        safe = jnp.clip(z, 0, active.shape[0] - 1)
        pairs = log_pi[safe[:-1], safe[1:]]
        real_pair = t[1:] < length
        total = log_init[safe[0]] + jnp.sum(jnp.where(real_pair, pairs, 0.0))
        valid = jnp.all(jnp.where(t < length, (z >= 0) & active[safe], True))
        return jnp.where(valid, total, -jnp.inf)

    return jax.vmap(one)(modes, features, transition_weights, lengths)


def emissions_log_likelihood(
    log_policy_table: jax.Array, data: NPBRSData, modes: jax.Array
) -> jax.Array:
    """float[N]: sum_t log pi_{z_t}(a_t | s_t) over the real steps (table float[S, A, K],
    ``modes`` int[N, T])."""
    safe = jnp.clip(modes, 0, log_policy_table.shape[2] - 1)
    per_step = log_policy_table[data.states[:, :-1], data.actions, safe]
    real = jnp.arange(data.max_length)[None, :] < data.lengths[:, None]
    return jnp.sum(jnp.where(real, per_step, 0.0), axis=1)


def hyperparameters_log_prior(
    mass: ArrayLike, alpha: ArrayLike, kappa: ArrayLike, config: NPBRSConfig
) -> jax.Array:
    """float[]: the Gamma hyperpriors of the float[] hyperparameters that are not fixed."""
    total = jnp.float32(0.0)
    for value, prior, fixed in (
        (mass, config.mass_prior, config.fixed_mass),
        (alpha, config.alpha_prior, config.fixed_alpha),
        (kappa, config.kappa_prior, config.fixed_kappa),
    ):
        if fixed is None:
            total = total + _gamma_prior(value, prior)
    return total


def _gamma_prior(value, prior: GammaPrior):
    return gamma_log_density(value, prior.shape, prior.rate)


def log_joint(state: NPBRSState, data: NPBRSData, config: NPBRSConfig) -> jax.Array:
    """The full log joint of `state` (uses the cached ``log_policies``)."""
    return (
        hyperparameters_log_prior(state.mass, state.alpha, state.kappa, config)
        + ibp_log_prob(state.features, state.mass, config.concentration)
        + transition_weights_log_prior(state.transition_weights, state.alpha, state.kappa)
        + reward_weights_log_prior(state.reward_weights, config.reward_prior_std)
        + jnp.sum(
            modes_log_prob(state.modes, state.features, state.transition_weights, data.lengths)
        )
        + jnp.sum(emissions_log_likelihood(state.log_policies, data, state.modes))
    )


def transition_counts(modes: jax.Array, lengths: jax.Array, num_skills: int) -> jax.Array:
    """float[N, K, K]: N_ijk = #{t : t + 1 < length_i, z_it = j, z_i,t+1 = k} (one scatter-add
    for all rows) of ``modes`` int[N, T] and ``lengths`` int[N]."""
    num_rows, num_steps = modes.shape
    pair = (jnp.arange(num_steps - 1)[None, :] + 1) < lengths[:, None]
    flat = jnp.clip(modes[:, :-1], 0) * num_skills + jnp.clip(modes[:, 1:], 0)
    flat = flat + (jnp.arange(num_rows) * num_skills * num_skills)[:, None]
    counts = jnp.bincount(
        flat.ravel(),
        weights=pair.ravel().astype(jnp.float32),
        length=num_rows * num_skills * num_skills,
    )
    return counts.reshape(num_rows, num_skills, num_skills)


class ModeStatistics(NamedTuple):
    """What log p(z | F, alpha, kappa) (eta integrated out) depends on, for a set of rows;
    additive over rows, so the frozen rows' part is computed once per run.

    With n_ijk the transition counts of z_i and a_jk = alpha + kappa [j = k] (see
    `modes_log_marginal`):

    Attributes:
        rows: float[K + 1, L], rows[f, n] = #{(i, j) : j in f_i, |f_i| = f, n_ij. = n}.
        diagonal: float[L], #{(i, j) : j in f_i, n_ijj = n}.
        off_diagonal: float[L], #{(i, j, k) : j != k both in f_i, n_ijk = n}.
        log_row_sizes: float[], sum of log |f_i| over the rows with a real step.

    L (the bins of n) is at least the longest trajectory.
    """

    rows: jax.Array
    diagonal: jax.Array
    off_diagonal: jax.Array
    log_row_sizes: jax.Array


def mode_statistics(
    counts: jax.Array, features: jax.Array, lengths: jax.Array, num_bins: int
) -> ModeStatistics:
    """`ModeStatistics` of rows with transition counts float[N, K, K] (`transition_counts`),
    feature rows bool[N, K] and lengths int[N]; ``num_bins`` > the largest count."""
    num_skills = features.shape[1]
    both = features[:, :, None] & features[:, None, :]
    counts = jnp.where(both, counts, 0.0).astype(jnp.int32)
    diagonal_mask = jnp.eye(num_skills, dtype=bool)[None]
    size = jnp.sum(features, axis=1)  # [N]
    out_of_row = jnp.sum(counts, axis=2)  # n_ij., [N, K]
    rows = jnp.bincount(
        (size[:, None] * num_bins + out_of_row).ravel(),
        weights=features.ravel().astype(jnp.float32),
        length=(num_skills + 1) * num_bins,
    ).reshape(num_skills + 1, num_bins)
    diagonal = jnp.bincount(
        jnp.diagonal(counts, axis1=1, axis2=2).ravel(),
        weights=features.ravel().astype(jnp.float32),
        length=num_bins,
    )
    off = (both & ~diagonal_mask).ravel().astype(jnp.float32)
    off_diagonal = jnp.bincount(counts.ravel(), weights=off, length=num_bins)
    real = lengths > 0
    log_sizes = jnp.sum(
        jnp.where(real & (size > 0), jnp.log(jnp.maximum(size, 1).astype(jnp.float32)), 0.0)
    )
    return ModeStatistics(rows, diagonal, off_diagonal, log_sizes)


def add_mode_statistics(a: ModeStatistics, b: ModeStatistics) -> ModeStatistics:
    return ModeStatistics(*(x + y for x, y in zip(a, b, strict=True)))


def _rising_log(a, num_bins: int):
    """float[..., L]: log Gamma(a + n) - log Gamma(a) = sum_{m < n} log(a + m), n = 0..L-1."""
    steps = jnp.log(a[..., None] + jnp.arange(num_bins - 1, dtype=jnp.float32))
    return jnp.concatenate([jnp.zeros_like(steps[..., :1]), jnp.cumsum(steps, axis=-1)], axis=-1)


def _rising_log_ratio(a, a_new, num_bins: int):
    """float[..., L]: [log Gamma(a' + n) - log Gamma(a')] - [log Gamma(a + n) - log Gamma(a)]
    = sum_{m < n} log1p((a' - a) / (a + m)), accurate when a' is near a."""
    m = jnp.arange(num_bins - 1, dtype=jnp.float32)
    steps = jnp.log1p((a_new - a)[..., None] / (a[..., None] + m))
    return jnp.concatenate([jnp.zeros_like(steps[..., :1]), jnp.cumsum(steps, axis=-1)], axis=-1)


def _row_sizes(statistics: ModeStatistics):
    return jnp.arange(statistics.rows.shape[0], dtype=jnp.float32)


def mode_statistics_log_marginal(
    statistics: ModeStatistics, alpha: ArrayLike, kappa: ArrayLike
) -> jax.Array:
    """log p(z | F, alpha, kappa) with eta integrated out, from `ModeStatistics` (float[]
    ``alpha``, ``kappa``)."""
    num_bins = statistics.diagonal.shape[0]
    row_prior = _row_sizes(statistics) * alpha + kappa  # A = |f| alpha + kappa, [K + 1]
    return (
        -jnp.sum(statistics.rows * _rising_log(row_prior, num_bins))
        + jnp.sum(statistics.diagonal * _rising_log(alpha + kappa, num_bins))
        + jnp.sum(statistics.off_diagonal * _rising_log(alpha, num_bins))
        - statistics.log_row_sizes
    )


def mode_statistics_log_ratio(
    statistics: ModeStatistics,
    alpha: ArrayLike,
    kappa: ArrayLike,
    alpha_new: ArrayLike,
    kappa_new: ArrayLike,
) -> jax.Array:
    """log p(z | F, alpha', kappa') - log p(z | F, alpha, kappa), summed term by term as
    log1p of small numbers (a difference of two float32 sums of tens of thousands of terms
    would lose the few nats an MH step needs); all four float[]."""
    num_bins = statistics.diagonal.shape[0]
    sizes = _row_sizes(statistics)
    return (
        -jnp.sum(
            statistics.rows
            * _rising_log_ratio(sizes * alpha + kappa, sizes * alpha_new + kappa_new, num_bins)
        )
        + jnp.sum(
            statistics.diagonal * _rising_log_ratio(alpha + kappa, alpha_new + kappa_new, num_bins)
        )
        + jnp.sum(statistics.off_diagonal * _rising_log_ratio(alpha, alpha_new, num_bins))
    )


def modes_log_marginal(
    modes: jax.Array, features: jax.Array, lengths: jax.Array, alpha: ArrayLike, kappa: ArrayLike
) -> jax.Array:
    """log p(z | F, alpha, kappa) with the transition weights integrated out: per row i and
    j in f_i a Dirichlet-multinomial,

        Gamma(A_i) / Gamma(A_i + n_ij.) prod_{k in f_i} Gamma(a_jk + n_ijk) / Gamma(a_jk),

    a_jk = alpha + kappa [j = k], A_i = |f_i| alpha + kappa, times 1 / |f_i| for the uniform
    first mode (computed through `ModeStatistics`). ``modes`` int[N, T], ``features``
    bool[N, K], ``lengths`` int[N], ``alpha``, ``kappa`` float[]."""
    counts = transition_counts(modes, lengths, features.shape[1])
    statistics = mode_statistics(counts, features, lengths, modes.shape[1] + 1)
    return mode_statistics_log_marginal(statistics, alpha, kappa)


def step_counts(
    states: jax.Array,
    actions: jax.Array,
    lengths: jax.Array,
    modes: jax.Array,
    num_states: int,
    num_actions: int,
    num_skills: int,
) -> jax.Array:
    """float[S, A, K]: how often skill k took action a in state s over the real steps of the
    rows ``states`` int[B, T + 1], ``actions`` int[B, T], ``lengths`` int[B], ``modes``
    int[B, T] (a step with mode -1 belongs to no skill)."""
    real = (jnp.arange(actions.shape[1])[None, :] < lengths[:, None]) & (modes >= 0)
    flat = (states[:, :-1] * num_actions + actions) * num_skills + jnp.clip(modes, 0)
    table = jnp.bincount(
        flat.ravel(),
        weights=real.ravel().astype(jnp.float32),
        length=num_states * num_actions * num_skills,
    )
    return table.reshape(num_states, num_actions, num_skills)


class SweepStatistics(NamedTuple):
    """Sufficient statistics of the modes, computed once after they are drawn and shared by
    the moves that follow them in a sweep (and by the recorded log joint).

    Attributes:
        transition_counts: float[N_free, K, K] of the free rows (`NPBRSData.free_rows`).
        modes: `ModeStatistics` of every row.
        step_counts: float[S, A, K] of every row (`step_counts`).
    """

    transition_counts: jax.Array
    modes: ModeStatistics
    step_counts: jax.Array


def frozen_statistics(state: NPBRSState, data: NPBRSData) -> tuple[ModeStatistics, jax.Array]:
    """(`ModeStatistics`, step counts float[S, A, K]) of the frozen rows, which no move
    changes: `segment` stores them in `NPBRSData` (``frozen_modes``, ``frozen_steps``) so
    that a sweep only counts the free rows."""
    num_skills = state.features.shape[1]
    lengths = jnp.where(data.frozen, data.lengths, 0)
    features = state.features & data.frozen[:, None]
    counts = transition_counts(state.modes, lengths, num_skills)
    modes = mode_statistics(counts, features, lengths, data.max_length + 1)
    steps = step_counts(
        data.states,
        data.actions,
        lengths,
        state.modes,
        data.mdp.num_states,
        data.mdp.num_actions,
        num_skills,
    )
    return modes, steps


def sweep_statistics(state: NPBRSState, data: NPBRSData) -> SweepStatistics:
    """`SweepStatistics` of ``state``: the free rows counted now, the frozen ones taken from
    ``data`` when it holds them (else counted too)."""
    num_skills = state.features.shape[1]
    rows = data.free_rows
    lengths = data.lengths[rows]
    counts = transition_counts(state.modes[rows], lengths, num_skills)
    modes = mode_statistics(counts, state.features[rows], lengths, data.max_length + 1)
    steps = step_counts(
        data.states[rows],
        data.actions[rows],
        lengths,
        state.modes[rows],
        data.mdp.num_states,
        data.mdp.num_actions,
        num_skills,
    )
    if rows.shape[0] == data.states.shape[0]:  # no frozen row
        return SweepStatistics(counts, modes, steps)
    if data.frozen_modes is None:
        frozen_modes, frozen_steps = frozen_statistics(state, data)
    else:
        frozen_modes, frozen_steps = data.frozen_modes, data.frozen_steps
    return SweepStatistics(counts, add_mode_statistics(modes, frozen_modes), steps + frozen_steps)


def collapsed_log_joint(
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    statistics: SweepStatistics | None = None,
) -> jax.Array:
    """log p(F, z, used w, hyperparameters, actions | states) with the transition weights
    integrated out (`modes_log_marginal`) and the product-space padding left out.

    This is what the sampler records and what picks the chosen state. The joint with the
    transition weights is a poor score: eta is a nuisance whose density is unbounded when
    alpha < 1 (a Gamma(alpha) density at 0), so near-zero draws of rarely used switches
    would outweigh the fit to the data. ``statistics`` (`sweep_statistics` of this state)
    saves counting the modes again.
    """
    if statistics is None:
        statistics = sweep_statistics(state, data)
    used = jnp.any(state.features, axis=0)
    per_slot = jax.vmap(reward_weights_log_prior, in_axes=(0, None))(
        state.reward_weights, config.reward_prior_std
    )
    weights_prior = jnp.sum(jnp.where(used, per_slot, 0.0))
    return (
        hyperparameters_log_prior(state.mass, state.alpha, state.kappa, config)
        + ibp_log_prob(state.features, state.mass, config.concentration, data.num_present)
        + weights_prior
        + mode_statistics_log_marginal(statistics.modes, state.alpha, state.kappa)
        + jnp.sum(statistics.step_counts * state.log_policies)
    )
