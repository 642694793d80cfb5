"""Skill reward weights w_k given the segments.

Given z, the emissions factorise over skills: p(w_k | ...) ∝ N(w_k; 0, sigma^2 I)
prod_{(s, a) in skill k's steps} pi_{w_k}(a | s), so every skill is updated in parallel.

- ``"mala"``: one Metropolis-adjusted Langevin step per skill, the gradient of the MaxEnt
  log-likelihood taken exactly through soft value iteration; leaves the conditional
  invariant.
- ``"map"``: NPBRS's own choice, warm-started MaxEnt-IRL gradient steps towards the MAP of
  that conditional. It is *not* an exact MCMC step (it is deterministic): it makes the
  sampler an approximate, stochastic-EM-like scheme, which is what NPBRS ran. Use ``"mala"``
  wherever exactness matters.

Skills no trajectory uses are redrawn from the prior (their exact conditional) when births
propose the slot's own weights (``birth_proposal="prior"``, where fresh values are what
let births explore); under the ``"data"`` proposal nothing reads an unused slot's weights
(a birth draws new ones, a death replaces them), so they are left as they are, which is
also exact and saves their soft value iterations. Every soft value iteration starts from
the state's cached soft values.
``"fixed"`` leaves every reward as it is (for tests against exact posteriors).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.bphmm.likelihood import SweepStatistics, skill_tables, step_counts
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState
from npbrs.irl.maxent import log_likelihood_and_gradient, maxent_steps

__all__ = ["reward_counts", "update_rewards"]


def reward_counts(data: NPBRSData, modes: jax.Array, num_skills: int) -> jax.Array:
    """float[S, A, K]: how often skill k took action a in state s (real steps only), of the
    modes int[N, T]."""
    return step_counts(
        data.states,
        data.actions,
        data.lengths,
        modes,
        data.mdp.num_states,
        data.mdp.num_actions,
        num_skills,
    )


def _log_target(data, weights, counts, config: NPBRSConfig):
    ll, grad = log_likelihood_and_gradient(
        data.mdp, data.reward_features, weights, counts, config.soft_vi
    )
    var = config.reward_prior_std**2
    return ll - 0.5 * jnp.sum(weights**2, axis=1) / var, grad - weights / var


def update_rewards(
    key: jax.Array,
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    statistics: SweepStatistics | None = None,
):
    """``statistics``: `npbrs.bphmm.likelihood.sweep_statistics` of ``state`` (its step
    counts; counted here if not given)."""
    if config.reward_update == "fixed":
        return state, (jnp.int32(0), jnp.int32(0))
    num_skills, dim = state.reward_weights.shape
    if statistics is None:
        counts = reward_counts(data, state.modes, num_skills)
    else:
        counts = statistics.step_counts
    used = jnp.any(state.features, axis=0)
    key_prior, key_noise, key_accept = jax.random.split(key, 3)
    info = (jnp.sum(used).astype(jnp.int32), jnp.sum(used).astype(jnp.int32))
    if config.reward_update == "map":
        uses = jnp.maximum(jnp.sum(state.features, axis=0), 1).astype(jnp.float32)
        steps = maxent_steps(
            data.mdp, data.reward_features, counts, uses, state.reward_weights,
            state.log_policies, state.soft_values, config.map_config(), config.map_steps,
            moving=used)  # fmt: skip
        weights, table, values = steps.weights, steps.log_policy, steps.values
        if config.birth_proposal == "prior":  # unused slots: fresh prior draws, see above
            prior_draw = config.reward_prior_std * jax.random.normal(
                key_prior, (num_skills, dim), state.reward_weights.dtype
            )
            weights = jnp.where(used[:, None], weights, prior_draw)
            table, values = skill_tables(data, weights, config, values)
        return state._replace(reward_weights=weights, log_policies=table, soft_values=values), info
    eps = config.mala_step_size
    current, grad = _log_target(data, state.reward_weights, counts, config)
    noise = jax.random.normal(key_noise, (num_skills, dim), state.reward_weights.dtype)
    proposal = state.reward_weights + 0.5 * eps**2 * grad + eps * noise
    target, grad_new = _log_target(data, proposal, counts, config)

    def log_q(to, frm, g):  # log N(to; frm + eps^2/2 g, eps^2 I), constants cancel
        return -0.5 * jnp.sum((to - frm - 0.5 * eps**2 * g) ** 2, axis=1) / eps**2

    log_ratio = (
        target
        - current
        + log_q(state.reward_weights, proposal, grad_new)
        - log_q(proposal, state.reward_weights, grad)
    )
    uniform = jax.random.uniform(key_accept, (num_skills,), state.reward_weights.dtype)
    accept = used & (jnp.log(uniform) < jnp.nan_to_num(log_ratio, nan=-jnp.inf))
    weights = jnp.where(accept[:, None], proposal, state.reward_weights)
    if config.birth_proposal == "prior":
        prior_draw = config.reward_prior_std * jax.random.normal(
            key_prior, (num_skills, dim), state.reward_weights.dtype
        )
        weights = jnp.where(used[:, None], weights, prior_draw)
    table, values = skill_tables(data, weights, config, state.soft_values)
    info = (jnp.sum(used).astype(jnp.int32), jnp.sum(accept).astype(jnp.int32))
    return state._replace(reward_weights=weights, log_policies=table, soft_values=values), info
