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

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln, logsumexp

from npbrs.bphmm.hmm import forward_filter, segment_counts
from npbrs.bphmm.ibp import ibp_log_prob
from npbrs.bphmm.state import GammaPrior, NPBRSConfig, NPBRSData, NPBRSState
from npbrs.irl.maxent import log_policies, log_policies_and_values

__all__ = [
    "emission_log_likelihoods",
    "log_transition_matrix",
    "log_initial_distribution",
    "trajectory_log_marginal",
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
    "collapsed_log_joint",
]


def skill_log_policies(data: NPBRSData, reward_weights, config: NPBRSConfig) -> jax.Array:
    """float[S, A, K]: log pi_k(a | s) of R_k = phi w_k by soft value iteration."""
    return log_policies(data.mdp, data.reward_features, reward_weights, config.soft_vi)


def skill_tables(data: NPBRSData, reward_weights, config: NPBRSConfig, initial_values=None):
    """(log-policies float[S, A, K], soft values float[S, K]) of the skills' rewards, soft
    value iteration warm-started from ``initial_values`` (e.g. the state's cached values)."""
    return log_policies_and_values(data.mdp, data.reward_features, reward_weights,
                                   config.soft_vi, initial_values)


def emission_log_likelihoods(log_policy_table, states, actions) -> jax.Array:
    """float[N, T, K]: log pi_k(a_t | s_t) for every step and skill (padding included)."""
    return log_policy_table[states[:, :-1], actions]


def log_transition_matrix(transition_weights, active) -> jax.Array:
    """float[K, K]: log pi[j, k] = log(eta[j, k] / sum_{k' active} eta[j, k']), -inf off f."""
    both = active[:, None] & active[None, :]
    log_eta = jnp.where(both, jnp.log(transition_weights), -jnp.inf)
    norm = logsumexp(log_eta, axis=1, keepdims=True)
    return jnp.where(both, log_eta - jnp.where(jnp.isfinite(norm), norm, 0.0), -jnp.inf)


def log_initial_distribution(active) -> jax.Array:
    """float[K]: uniform over the active slots."""
    count = jnp.maximum(jnp.sum(active), 1)
    return jnp.where(active, -jnp.log(count.astype(jnp.float32)), -jnp.inf)


def trajectory_log_marginal(log_likelihoods, transition_weights, active, length) -> jax.Array:
    """log p(a_i | s_i, f_i, eta_i, w) with the modes summed out (forward algorithm)."""
    return forward_filter(
        log_likelihoods,
        log_transition_matrix(transition_weights, active),
        log_initial_distribution(active),
        active,
        length,
    ).log_marginal_likelihood


def gamma_log_density(value, shape, rate):
    return shape * jnp.log(rate) - gammaln(shape) + (shape - 1.0) * jnp.log(value) - rate * value


def transition_weights_log_prior(transition_weights, alpha, kappa) -> jax.Array:
    """sum_{i,j,k} log Gamma(eta_ijk; alpha + kappa [j = k], 1), every slot (product space)."""
    num_skills = transition_weights.shape[-1]
    shape = alpha + kappa * jnp.eye(num_skills, dtype=transition_weights.dtype)
    return jnp.sum(gamma_log_density(transition_weights, shape, 1.0))


def reward_weights_log_prior(reward_weights, std) -> jax.Array:
    return jnp.sum(
        -0.5 * (reward_weights / std) ** 2 - jnp.log(std) - 0.5 * jnp.log(2.0 * jnp.pi)
    )


def modes_log_prob(modes, features, transition_weights, lengths) -> jax.Array:
    """float[N]: log p(z_i | f_i, eta_i); -inf if a mode leaves f_i."""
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


def emissions_log_likelihood(log_policy_table, data: NPBRSData, modes) -> jax.Array:
    """float[N]: sum_t log pi_{z_t}(a_t | s_t) over the real steps."""
    safe = jnp.clip(modes, 0, log_policy_table.shape[2] - 1)
    per_step = log_policy_table[data.states[:, :-1], data.actions, safe]
    real = jnp.arange(data.max_length)[None, :] < data.lengths[:, None]
    return jnp.sum(jnp.where(real, per_step, 0.0), axis=1)


def hyperparameters_log_prior(mass, alpha, kappa, config: NPBRSConfig) -> jax.Array:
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
        + jnp.sum(modes_log_prob(state.modes, state.features, state.transition_weights,
                                 data.lengths))
        + jnp.sum(emissions_log_likelihood(state.log_policies, data, state.modes))
    )


def modes_log_marginal(modes, features, lengths, alpha, kappa) -> jax.Array:
    """log p(z | F, alpha, kappa) with the transition weights integrated out (the
    Dirichlet-multinomial of the module docstring; the uniform first mode included)."""
    num_skills = features.shape[1]
    counts = jax.vmap(segment_counts, in_axes=(0, 0, None))(
        modes, lengths, num_skills
    ).transition_counts.astype(jnp.float32)  # [N, K, K]
    both = features[:, :, None] & features[:, None, :]
    prior = alpha + kappa * jnp.eye(num_skills, dtype=jnp.float32)  # [K, K]
    a = jnp.where(both, prior, 1.0)  # 1.0 keeps gammaln finite where masked
    n = jnp.where(both, counts, 0.0)
    row_a = jnp.where(features, jnp.sum(jnp.where(both, a, 0.0), axis=2), 1.0)
    row_n = jnp.sum(n, axis=2)
    rows = gammaln(row_a) - gammaln(row_a + row_n) + jnp.sum(
        jnp.where(both, gammaln(a + n) - gammaln(a), 0.0), axis=2
    )
    first = -jnp.log(jnp.sum(features, axis=1).astype(jnp.float32))  # z_i0 uniform on f_i
    return jnp.sum(jnp.where(features, rows, 0.0)) + jnp.sum(jnp.where(lengths > 0, first, 0.0))


def collapsed_log_joint(state: NPBRSState, data: NPBRSData, config: NPBRSConfig) -> jax.Array:
    """log p(F, z, used w, hyperparameters, actions | states) with the transition weights
    integrated out (`modes_log_marginal`) and the product-space padding left out.

    This is what the sampler records and what picks the chosen state. The joint with the
    transition weights is a poor score: eta is a nuisance whose density is unbounded when
    alpha < 1 (a Gamma(alpha) density at 0), so near-zero draws of rarely used switches
    would outweigh the fit to the data.
    """
    used = jnp.any(state.features, axis=0)
    per_slot = jax.vmap(reward_weights_log_prior, in_axes=(0, None))(
        state.reward_weights, config.reward_prior_std)
    weights_prior = jnp.sum(jnp.where(used, per_slot, 0.0))
    return (
        hyperparameters_log_prior(state.mass, state.alpha, state.kappa, config)
        + ibp_log_prob(state.features, state.mass, config.concentration)
        + weights_prior
        + modes_log_marginal(state.modes, state.features, data.lengths, state.alpha,
                             state.kappa)
        + jnp.sum(emissions_log_likelihood(state.log_policies, data, state.modes))
    )
