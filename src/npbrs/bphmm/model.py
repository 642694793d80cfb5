"""The beta-process HMM with MaxEnt-IRL emissions as a NumPyro model (DESIGN §7).

    gamma, alpha, kappa ~ Gamma hyperpriors (or fixed values)
    F ~ IndianBuffet(gamma, c) on K_max slots
    eta_i[j, k] ~ Gamma(alpha + kappa [j = k], 1)            every slot (product space)
    w_k ~ N(0, sigma_w^2 I)                                   every slot
    z_i ~ ModeSequences(f_i, eta_i): uniform start over f_i, pi_i = eta_i | f_i normalised
    factor: sum_{i,t} log pi_{z_it}(a_it | s_it), pi_k the soft-VI policy of R_k = phi w_k

The state dynamics are known and independent of z, so they cancel and are left out. The
model serves three purposes: prior-predictive simulation (`simulate`), the log joint of a
state through `numpyro.infer.util.log_density` (`model_log_joint`), and the reference that
the sampler's fast ratios are tested against. `NPBRSKernel` exposes it as its ``model``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from numpyro.distributions import constraints
from numpyro.infer.util import log_density

from npbrs.bphmm.ibp import IndianBuffet
from npbrs.bphmm.likelihood import (
    emissions_log_likelihood,
    log_initial_distribution,
    log_transition_matrix,
    modes_log_prob,
    skill_log_policies,
)
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState
from npbrs.envs.tabular import TabularMDP
from npbrs.rl.trajectories import Trajectories

__all__ = ["ModeSequences", "npbrs_model", "model_log_joint", "state_to_sites", "simulate"]


class ModeSequences(dist.Distribution):
    """Markov mode sequences z[N, T] given features F[N, K] and transition weights eta[N, K, K].

    z_i0 is uniform over f_i; z_it | z_i,t-1 = j ~ eta_i[j] restricted to f_i, normalised.
    Steps t >= lengths[i] are padding and hold -1.
    """

    arg_constraints = {}
    support = constraints.independent(constraints.integer_greater_than(-2), 2)  # -1 = padding
    pytree_data_fields = ("features", "transition_weights", "lengths")
    pytree_aux_fields = ("max_length",)

    def __init__(self, features, transition_weights, lengths, max_length: int,
                 validate_args=None):
        self.features = jnp.asarray(features, bool)
        self.transition_weights = jnp.asarray(transition_weights)
        self.lengths = jnp.asarray(lengths, jnp.int32)
        self.max_length = int(max_length)
        super().__init__(event_shape=(self.features.shape[0], self.max_length),
                         validate_args=validate_args)

    def log_prob(self, value):
        return jnp.sum(modes_log_prob(value, self.features, self.transition_weights,
                                      self.lengths))

    def sample(self, key, sample_shape=()):
        if sample_shape:
            keys = jax.random.split(key, int(jnp.prod(jnp.array(sample_shape))))
            draws = jax.vmap(lambda k: self.sample(k))(keys)
            return draws.reshape(*sample_shape, *self.event_shape)
        keys = jax.random.split(key, self.features.shape[0])
        return jax.vmap(self._sample_one)(keys, self.features, self.transition_weights,
                                          self.lengths)

    def _sample_one(self, key, active, weights, length):
        log_pi = log_transition_matrix(weights, active)
        key_first, key_rest = jax.random.split(key)
        first = jax.random.categorical(key_first, log_initial_distribution(active))

        def step(previous, key_t):
            nxt = jax.random.categorical(key_t, log_pi[previous])
            return nxt, nxt

        _, rest = jax.lax.scan(step, first, jax.random.split(key_rest, self.max_length - 1))
        z = jnp.concatenate([first[None], rest]).astype(jnp.int32)
        return jnp.where(jnp.arange(self.max_length) < length, z, -1)


def _hyperparameter(name, fixed, prior):
    if fixed is not None:
        return jnp.float32(fixed)
    return numpyro.sample(name, dist.Gamma(prior.shape, prior.rate))


def npbrs_model(data: NPBRSData, config: NPBRSConfig):
    """The NPBRS generative model; the actions enter through one ``numpyro.factor``."""
    num_trajectories = data.states.shape[0]
    num_skills, dim = config.max_skills, data.reward_features.shape[1]
    mass = _hyperparameter("mass", config.fixed_mass, config.mass_prior)
    alpha = _hyperparameter("alpha", config.fixed_alpha, config.alpha_prior)
    kappa = _hyperparameter("kappa", config.fixed_kappa, config.kappa_prior)
    features = numpyro.sample(
        "features", IndianBuffet(mass, config.concentration, num_trajectories, num_skills)
    )
    shape = alpha + kappa * jnp.eye(num_skills)
    eta = numpyro.sample(
        "transition_weights",
        dist.Gamma(jnp.broadcast_to(shape, (num_trajectories, num_skills, num_skills)), 1.0)
        .to_event(3),
    )
    weights = numpyro.sample(
        "reward_weights",
        dist.Normal(jnp.zeros((num_skills, dim)), config.reward_prior_std).to_event(2),
    )
    modes = numpyro.sample(
        "modes", ModeSequences(features, eta, data.lengths, data.actions.shape[1])
    )
    table = skill_log_policies(data, weights, config)
    numpyro.factor("emissions", jnp.sum(emissions_log_likelihood(table, data, modes)))


def state_to_sites(state: NPBRSState, config: NPBRSConfig) -> dict:
    """The model's sample sites of a sampler state (fixed hyperparameters are not sites)."""
    sites = {
        "features": state.features,
        "transition_weights": state.transition_weights,
        "reward_weights": state.reward_weights,
        "modes": state.modes,
    }
    for name, fixed in (("mass", config.fixed_mass), ("alpha", config.fixed_alpha),
                        ("kappa", config.fixed_kappa)):
        if fixed is None:
            sites[name] = getattr(state, name)
    return sites


def model_log_joint(state: NPBRSState, data: NPBRSData, config: NPBRSConfig) -> jax.Array:
    """log p of a state under `npbrs_model`, via `numpyro.infer.util.log_density`."""
    value, _ = log_density(npbrs_model, (data, config), {}, state_to_sites(state, config))
    return value


@partial(jax.jit, static_argnames="config")
def _draw_latents(key, stub: NPBRSData, config: NPBRSConfig, sites: dict) -> dict:
    """The model's sample sites (``sites`` pinned), redrawn until every row of F is non-empty.

    Every trajectory needs a skill (z_i0 ~ Uniform(f_i)), so the model gives an F with an
    empty row probability 0; rejecting such joint draws samples the model exactly.
    """

    def draw(key_draw):
        model = numpyro.handlers.seed(npbrs_model, key_draw)
        if sites:
            model = numpyro.handlers.condition(model, data=sites)
        trace = numpyro.handlers.trace(model).get_trace(stub, config)
        return {name: site["value"] for name, site in trace.items() if site["type"] == "sample"}

    def redraw(carry):
        key_next, key_draw = jax.random.split(carry[0])
        return key_next, draw(key_draw)

    def has_empty_row(carry):
        return ~jnp.all(jnp.any(carry[1]["features"], axis=1))

    if "features" in sites:  # pinned: nothing to reject
        return draw(key)
    empty = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(draw, key))
    return jax.lax.while_loop(has_empty_row, redraw, (key, empty))[1]


def simulate(key, mdp: TabularMDP, reward_features, config: NPBRSConfig,
             num_trajectories: int, length: int, start_probs=None, sites: dict | None = None):
    """Prior-predictive demonstrations: latent variables from the model, then rollouts.

    Draws (gamma, alpha, kappa, F, eta, w, z) from `npbrs_model` (any of them can be pinned
    through ``sites``, e.g. ``{"features": F}``; unless F is pinned, joint draws with an
    empty row of F, which the model gives probability 0, are rejected), then for each
    trajectory s_0 ~ ``start_probs`` (default ``mdp.start_probs``), a_t ~ pi_{z_t}(. | s_t),
    s_{t+1} ~ P(. | s_t, a_t) for ``length`` steps.

    Returns:
        (Trajectories, truth) with truth the dict of the model's sites.
    """
    from npbrs.bphmm.state import NPBRSData

    key_latent, key_roll = jax.random.split(key)
    n, t = int(num_trajectories), int(length)
    reward_features = jnp.asarray(reward_features, jnp.float32)
    stub = NPBRSData(
        states=jnp.zeros((n, t + 1), jnp.int32),
        actions=jnp.zeros((n, t), jnp.int32),
        lengths=jnp.full(n, t, jnp.int32),
        frozen=jnp.zeros(n, bool),
        birth_pool=jnp.zeros((1, reward_features.shape[1])),
        birth_sets=jnp.zeros((n, 1), jnp.int32),
        mdp=mdp,
        reward_features=reward_features,
    )
    truth = _draw_latents(key_latent, stub, config, dict(sites or {}))
    table = skill_log_policies(stub, truth["reward_weights"], config)  # [S, A, K]
    start = mdp.start_probs if start_probs is None else jnp.asarray(start_probs)

    def one(key_i, z):
        key_start, key_steps = jax.random.split(key_i)
        s0 = jax.random.choice(key_start, mdp.num_states, p=start)

        def step(s, inputs):
            key_t, z_t = inputs
            key_a, key_b = jax.random.split(key_t)
            a = jax.random.categorical(key_a, table[s, :, z_t])
            b = jax.random.categorical(key_b, jnp.log(mdp.next_probs[s, a]))
            s_next = mdp.next_states[s, a, b]
            return s_next, (s, a)

        last, (states, actions) = jax.lax.scan(step, s0, (jax.random.split(key_steps, t), z))
        return jnp.concatenate([states, last[None]]), actions

    states, actions = jax.vmap(one)(jax.random.split(key_roll, n), truth["modes"])
    trajectories = Trajectories(
        states.astype(jnp.int32), actions.astype(jnp.int32), jnp.zeros((n, t)),
        jnp.full(n, t, jnp.int32), jnp.full((n, t), -1, jnp.int32),
    )
    return trajectories, truth
