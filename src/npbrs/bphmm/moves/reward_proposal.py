"""The data-driven proposal of a new skill's reward weights, shared by births and splits.

    q_i(w) = 1/2 p0(w) + 1/2 (1/W) sum_w N(w; mu_iw, s^2 I),

p0 = N(0, sigma^2 I) the reward prior and mu_iw the means: for a birth the MAP MaxEnt-IRL
fits to W windows of the demonstrations (`npbrs.bphmm.data`), computed once before
sampling, so q_i is a fixed density; for a split one mean, the centre of its launch
(`npbrs.bphmm.moves.split_merge`). Either way a move that draws from it stays exact. The
prior component keeps log p0(w) - log q_i(w) <= log 2, so the reverse of a move that
proposed w (a death, a merge) is never penalised by more than that.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from npbrs.bphmm.likelihood import reward_weights_log_prior
from npbrs.bphmm.state import NPBRSConfig

__all__ = ["draw_proposals", "pool_log_densities", "proposal_log_density"]


def proposal_log_density(
    weights: jax.Array,
    means: jax.Array,
    config: NPBRSConfig,
) -> jax.Array:
    """float[]: log q_i(w) of the data-driven proposal at ``weights`` float[d]; ``means``
    float[W, d] of trajectory i."""
    every_mean = jnp.arange(means.shape[0])[None, :]
    return pool_log_densities(weights[None], means, every_mean, config)[0]


def pool_log_densities(
    weights: jax.Array, pool: jax.Array, sets: jax.Array, config: NPBRSConfig
) -> jax.Array:
    """log q_i(w_p) for proposers p with weights float[P, d] and proposal sets int[P, W]
    into the pool float[M, d]: `proposal_log_density` without gathering a [P, W, d]
    array of means (with a shared pool every proposer's set is the whole pool)."""
    std = config.data_proposal_std
    d = weights.shape[-1]
    squared = jnp.sum(((weights[:, None, :] - pool[None, :, :]) / std) ** 2, axis=-1)  # [P, M]
    log_gauss = (
        -0.5 * jnp.take_along_axis(squared, sets, axis=1)
        - d * jnp.log(std)
        - 0.5 * d * jnp.log(2.0 * jnp.pi)
    )  # [P, W]
    log_data = logsumexp(log_gauss, axis=1) - jnp.log(sets.shape[1])
    log_prior = jax.vmap(reward_weights_log_prior, in_axes=(0, None))(
        weights, config.reward_prior_std
    )
    return jnp.logaddexp(log_prior, log_data) - jnp.log(2.0)


def draw_proposals(
    key: jax.Array,
    pool: jax.Array,
    sets: jax.Array,
    config: NPBRSConfig,
) -> tuple[jax.Array, jax.Array]:
    """(w* float[P, d], pool row int[P] or -1): w*_p ~ q_p = 1/2 p0 + 1/2 (1/W) sum_w
    N(pool[sets[p, w]], s^2 I), and the pool row it was drawn around (-1: from the prior
    component); ``pool`` float[M, d], ``sets`` int[P, W] into it, key: a JAX PRNG key."""
    num_proposing, num_windows = sets.shape
    key_mix, key_mean, key_noise = jax.random.split(key, 3)
    noise = jax.random.normal(key_noise, (num_proposing, pool.shape[1]), pool.dtype)
    component = jax.random.randint(key_mean, (num_proposing,), 0, num_windows)
    row = sets[jnp.arange(num_proposing), component]
    from_data = pool[row] + config.data_proposal_std * noise
    from_prior = config.reward_prior_std * noise
    use_prior = jax.random.uniform(key_mix, (num_proposing,), pool.dtype) < 0.5
    return (jnp.where(use_prior[:, None], from_prior, from_data), jnp.where(use_prior, -1, row))
