"""Hyperparameters: the IBP mass gamma by Gibbs, alpha and kappa by random-walk MH.

gamma | F ~ Gamma(a + K+, b + H), H = sum_{n=1..N} c / (c + n - 1). This ignores the
truncation K+ <= K_max, whose normaliser depends on gamma: exact only while P(K+ > K_max)
is negligible (use a generous K_max, or fix gamma with ``fixed_mass``).

alpha, kappa: log-scale random walks on their marginal given the modes, with the
transition weights integrated out: row j of trajectory i has pi_ij ~ Dir(alpha + kappa e_j)
over f_i and multinomial transition counts n_ij, so

    p(alpha, kappa | z, F) ∝ p(alpha) p(kappa)
        prod_i prod_{j in f_i} Gamma(A_ij) / Gamma(A_ij + n_ij.)
                               prod_{k in f_i} Gamma(a_jk + n_ijk) / Gamma(a_jk),

a_jk = alpha + kappa [j = k], A_ij = sum_{k in f_i} a_jk (Dirichlet-multinomial). The sweep
draws the transition weights from their exact conditional right after these two moves
(partially collapsed Gibbs: nothing in between reads them). Conditioning on the weights
instead would pin alpha and kappa to the K_max^2 N weights (most of them prior draws of the
product space), a random walk with steps of about 1 / sqrt(N K_max^2): R-hat of alpha and
kappa near 2 after hundreds of sweeps on the paper protocol.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.bphmm.ibp import ibp_harmonic_sum
from npbrs.bphmm.likelihood import (
    SweepStatistics,
    gamma_log_density,
    mode_statistics_log_ratio,
    modes_log_marginal,
    sweep_statistics,
)
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState

__all__ = ["update_mass", "update_alpha", "update_kappa", "modes_log_marginal"]


def update_mass(key: jax.Array, state: NPBRSState, data: NPBRSData, config: NPBRSConfig):
    if config.fixed_mass is not None:
        return state, (jnp.int32(0), jnp.int32(0))
    num_active = jnp.sum(jnp.any(state.features, axis=0)).astype(jnp.float32)
    # c and the draw in the state's dtype (the default float is float64 under x64)
    harmonic = ibp_harmonic_sum(
        jnp.asarray(config.concentration, state.mass.dtype),
        data.num_present,
        state.features.shape[0],
    )
    shape = config.mass_prior.shape + num_active
    rate = config.mass_prior.rate + harmonic
    mass = jax.random.gamma(key, shape, dtype=state.mass.dtype) / rate
    return state._replace(mass=mass.astype(jnp.float32)), (jnp.int32(1), jnp.int32(1))


def _random_walk(key, value, log_ratio, step_size):
    """One log-scale random-walk MH step; ``log_ratio(proposal)`` = log target(proposal) -
    log target(value)."""
    key_step, key_accept = jax.random.split(key)
    proposal = value * jnp.exp(step_size * jax.random.normal(key_step, dtype=value.dtype))
    # log-scale walk: the Jacobian adds log(proposal) - log(value)
    ratio = log_ratio(proposal) + jnp.log(proposal) - jnp.log(value)
    accept = jnp.log(jax.random.uniform(key_accept, dtype=value.dtype)) < ratio
    return jnp.where(accept, proposal, value), accept


def update_alpha(
    key: jax.Array,
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    statistics: SweepStatistics | None = None,
):
    """alpha | z, F, kappa (transition weights integrated out; redraw them afterwards).
    ``statistics``: `sweep_statistics` of ``state`` (computed if not given)."""
    return _update_transition_hyperparameter("alpha", key, state, data, config, statistics)


def update_kappa(
    key: jax.Array,
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    statistics: SweepStatistics | None = None,
):
    """kappa | z, F, alpha (transition weights integrated out; redraw them afterwards)."""
    return _update_transition_hyperparameter("kappa", key, state, data, config, statistics)


def _update_transition_hyperparameter(
    name: str,
    key,
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    statistics: SweepStatistics | None,
):
    """One random-walk MH step of ``name`` (``"alpha"`` or ``"kappa"``) given the modes and
    the other one, unless ``config.fixed_<name>`` fixes it."""
    if getattr(config, f"fixed_{name}") is not None:
        return state, (jnp.int32(0), jnp.int32(0))
    modes = (sweep_statistics(state, data) if statistics is None else statistics).modes
    prior = getattr(config, f"{name}_prior")
    value = getattr(state, name)

    def log_ratio(proposal):
        new = {"alpha": state.alpha, "kappa": state.kappa, name: proposal}
        return (
            gamma_log_density(proposal, prior.shape, prior.rate)
            - gamma_log_density(value, prior.shape, prior.rate)
            + mode_statistics_log_ratio(modes, state.alpha, state.kappa, new["alpha"], new["kappa"])
        )

    value, accept = _random_walk(key, value, log_ratio, config.hyper_step_size)
    return state._replace(**{name: value}), (jnp.int32(1), accept.astype(jnp.int32))
