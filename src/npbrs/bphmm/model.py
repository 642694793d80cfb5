"""The beta-process HMM with MaxEnt-IRL emissions as a NumPyro model (docs/design.md §7).

    gamma, alpha, kappa ~ Gamma hyperpriors (or fixed values)
    F ~ IndianBuffet(gamma, c) on K_max slots
    eta_i[j, k] ~ Gamma(alpha + kappa [j = k], 1)            every slot (product space)
    w_k ~ N(0, sigma_w^2 I)                                   every slot
    z_i ~ ModeSequences(f_i, eta_i): uniform start over f_i, pi_i = eta_i | f_i normalised
    a_it ~ pi_{z_it}(. | s_it), pi_k the soft-VI policy of R_k = phi w_k

`npbrs_model` writes the same joint in two orders:

- **observed** (the default): the demonstrations are data. Per trajectory, the observed
  site ``actions`` (plate ``trajectory``) holds log p(a_i | s_i, f_i, eta_i, w), the modes
  summed out by the forward filter (also the deterministic site ``log_likelihood``); then
  ``modes`` ~ `ModePosterior`, p(z | a, s, F, eta, w), drawn by FFBS. The product of the
  two is the complete-data density p(z | F, eta) p(a | s, z, w), so the log density is
  unchanged, and ArviZ's log-likelihood of a trajectory is the marginal one.
- **predictive** (``predictive=True``): ``modes`` ~ `ModeSequences`, then every
  trajectory is rolled out from its demonstrated start state for its length
  (`Demonstrations`: a_t ~ pi_{z_t}(. | s_t), s_{t+1} ~ P(. | s_t, a_t)); the sites
  ``states`` and ``actions`` are the simulated demonstrations, so
  `numpyro.infer.Predictive` gives prior- and posterior-predictive demonstrations.

The state dynamics are known and independent of every parameter, so the observed branch
leaves them out. The model serves prior- and posterior-predictive simulation
(`Predictive`, `simulate`), the log joint of a state through
`numpyro.infer.util.log_density` (`model_log_joint`), and the reference that the sampler's
fast ratios are tested against. `NPBRSKernel` exposes it as its ``model``.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from jax.typing import ArrayLike
from numpyro.distributions import constraints
from numpyro.infer.util import log_density

from npbrs.bphmm.hmm import ffbs_batch
from npbrs.bphmm.ibp import IndianBuffet
from npbrs.bphmm.likelihood import (
    emission_log_likelihoods,
    log_initial_distribution,
    log_transition_matrix,
    modes_log_prob,
    skill_log_policies,
    trajectory_log_likelihoods,
)
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState
from npbrs.envs.tabular import TabularMDP
from npbrs.rl.trajectories import Trajectories

__all__ = [
    "Demonstrations",
    "ModePosterior",
    "ObservedActions",
    "ModeSequences",
    "npbrs_model",
    "model_log_joint",
    "state_to_sites",
    "simulate",
]


def _sample_many(distribution, key, sample_shape):
    """``sample_shape`` independent draws of ``distribution``, one key each."""
    keys = jax.random.split(key, math.prod(sample_shape))
    draws = jax.vmap(distribution.sample)(keys)
    return draws.reshape(*sample_shape, *distribution.batch_shape, *distribution.event_shape)


class ModeSequences(dist.Distribution):
    """Markov mode sequences z[N, T] given features F[N, K] and transition weights eta[N, K, K].

    z_i0 is uniform over f_i; z_it | z_i,t-1 = j ~ eta_i[j] restricted to f_i, normalised.
    Steps t >= lengths[i] are padding and hold -1. A row with no skill has no mode sequence
    (probability 0 under the model): its draw is all -1.
    """

    arg_constraints = {}
    support = constraints.independent(constraints.integer_greater_than(-2), 2)  # -1 = padding
    pytree_data_fields = ("features", "transition_weights", "lengths")
    pytree_aux_fields = ("max_length",)

    def __init__(
        self,
        features: ArrayLike,
        transition_weights: ArrayLike,
        lengths: ArrayLike,
        max_length: int,
        validate_args: bool | None = None,
    ):
        self.features = jnp.asarray(features, bool)
        self.transition_weights = jnp.asarray(transition_weights)
        self.lengths = jnp.asarray(lengths, jnp.int32)
        self.max_length = int(max_length)
        super().__init__(
            event_shape=(self.features.shape[0], self.max_length), validate_args=validate_args
        )

    def log_prob(self, value: jax.Array) -> jax.Array:
        """float[]: log p(z | F, eta) of ``value`` int[N, T]."""
        return jnp.sum(modes_log_prob(value, self.features, self.transition_weights, self.lengths))

    def sample(self, key: jax.Array, sample_shape: tuple[int, ...] = ()) -> jax.Array:
        """int32[sample_shape + (N, T)] mode sequences."""
        if sample_shape:
            return _sample_many(self, key, sample_shape)
        keys = jax.random.split(key, self.features.shape[0])
        return jax.vmap(self._sample_one)(
            keys, self.features, self.transition_weights, self.lengths
        )

    def _sample_one(self, key, active, weights, length):
        log_pi = log_transition_matrix(weights, active)
        key_first, key_rest = jax.random.split(key)
        first = jax.random.categorical(key_first, log_initial_distribution(active))

        def step(previous, key_t):
            nxt = jax.random.categorical(key_t, log_pi[previous])
            return nxt, nxt

        _, rest = jax.lax.scan(step, first, jax.random.split(key_rest, self.max_length - 1))
        z = jnp.concatenate([first[None], rest]).astype(jnp.int32)
        return jnp.where((jnp.arange(self.max_length) < length) & jnp.any(active), z, -1)


class ModePosterior(dist.Distribution):
    """p(z | a, s, F, eta, w): the mode sequences given the demonstrations, drawn by FFBS.

    ``step_log_likelihoods`` float[N, T, K] holds log pi_k(a_it | s_it). log_prob(z) is
    sum_i log p(z_i | f_i, eta_i) + sum_t log pi_{z_it}(a_it | s_it) - log p(a_i | s_i, f_i,
    eta_i, w), so that this site and the marginal ``actions`` site of `npbrs_model` add up to
    the complete-data density.
    """

    arg_constraints = {}
    support = constraints.independent(constraints.integer_greater_than(-2), 2)  # -1 = padding
    pytree_data_fields = (
        "step_log_likelihoods",
        "features",
        "transition_weights",
        "lengths",
        "log_marginals",
    )

    def __init__(
        self,
        step_log_likelihoods: ArrayLike,
        features: ArrayLike,
        transition_weights: ArrayLike,
        lengths: ArrayLike,
        log_marginals: ArrayLike,
        validate_args: bool | None = None,
    ):
        self.step_log_likelihoods = jnp.asarray(step_log_likelihoods)
        self.features = jnp.asarray(features, bool)
        self.transition_weights = jnp.asarray(transition_weights)
        self.lengths = jnp.asarray(lengths, jnp.int32)
        self.log_marginals = jnp.asarray(log_marginals)
        super().__init__(
            event_shape=self.step_log_likelihoods.shape[:2], validate_args=validate_args
        )

    def log_prob(self, value: jax.Array) -> jax.Array:
        """float[]: log p(z | a, s, F, eta, w) of ``value`` int[N, T]."""
        safe = jnp.clip(value, 0, self.features.shape[1] - 1)
        per_step = jnp.take_along_axis(self.step_log_likelihoods, safe[..., None], axis=-1)[..., 0]
        real = jnp.arange(value.shape[-1]) < self.lengths[:, None]
        emissions = jnp.sum(jnp.where(real, per_step, 0.0), axis=-1)
        prior = modes_log_prob(value, self.features, self.transition_weights, self.lengths)
        return jnp.sum(prior + emissions - self.log_marginals)

    def sample(self, key: jax.Array, sample_shape: tuple[int, ...] = ()) -> jax.Array:
        """int32[sample_shape + (N, T)] mode sequences drawn by FFBS."""
        if sample_shape:
            return _sample_many(self, key, sample_shape)
        log_pi = jax.vmap(log_transition_matrix)(self.transition_weights, self.features)
        log_init = jax.vmap(log_initial_distribution)(self.features)
        return ffbs_batch(
            key, self.step_log_likelihoods, log_pi, log_init, self.features, self.lengths
        ).states


class ObservedActions(dist.Distribution):
    """The observed actions of N trajectories (batch N, event T) with the log density
    ``log_likelihood`` float[N], log p(a_i | s_i, f_i, eta_i, w), computed from those
    actions by the forward filter (`npbrs.bphmm.likelihood.trajectory_log_likelihoods`).

    A factor that keeps the observation as its value, so that ArviZ's ``observed_data``
    holds the demonstrations. It is only ever observed (``log_prob`` does not read its
    argument; drawing actions is the predictive branch's `Demonstrations`).
    """

    arg_constraints = {}
    support = constraints.independent(constraints.integer_greater_than(-2), 1)  # -1 = padding
    pytree_data_fields = ("log_likelihood",)
    pytree_aux_fields = ("length",)

    def __init__(self, log_likelihood: ArrayLike, length: int, validate_args: bool | None = None):
        self.log_likelihood = jnp.asarray(log_likelihood)
        self.length = int(length)
        super().__init__(
            batch_shape=self.log_likelihood.shape,
            event_shape=(self.length,),
            validate_args=validate_args,
        )

    def log_prob(self, value: ArrayLike) -> jax.Array:
        """float[N], ``log_likelihood`` (``value``, the observed actions, is not read)."""
        return self.log_likelihood

    def sample(self, key: jax.Array, sample_shape: tuple[int, ...] = ()) -> jax.Array:
        raise NotImplementedError(
            "ObservedActions is only observed; simulate demonstrations "
            "with npbrs_model(..., predictive=True)"
        )


class Demonstrations(dist.Distribution):
    """Rollouts of switching skill policies in a tabular MDP, one per trajectory (batch N).

    From start state s_i0, for t < lengths[i]: a_t ~ pi_{z_it}(. | s_t) (the log-policy
    table float[S, A, K]), s_{t+1} ~ P(. | s_t, a_t). A value is int[T + 1, 2] per
    trajectory: row t is (s_t, a_t); a_T and every entry past the length are -1. A row whose
    modes are all -1 (no skill) is its start state alone. log_prob adds the policy and the
    dynamics terms and is -inf for a value that does not start at s_i0.
    """

    arg_constraints = {}
    support = constraints.independent(constraints.integer_greater_than(-2), 2)
    pytree_data_fields = ("log_policy_table", "next_states", "next_probs", "start_states", "modes")

    def __init__(
        self,
        log_policy_table: ArrayLike,
        next_states: ArrayLike,
        next_probs: ArrayLike,
        start_states: ArrayLike,
        modes: ArrayLike,
        validate_args: bool | None = None,
    ):
        self.log_policy_table = jnp.asarray(log_policy_table)
        self.next_states = jnp.asarray(next_states, jnp.int32)
        self.next_probs = jnp.asarray(next_probs)
        self.start_states = jnp.asarray(start_states, jnp.int32)
        self.modes = jnp.asarray(modes, jnp.int32)
        num_trajectories, length = self.modes.shape
        super().__init__(
            batch_shape=(num_trajectories,),
            event_shape=(length + 1, 2),
            validate_args=validate_args,
        )

    def sample(self, key: jax.Array, sample_shape: tuple[int, ...] = ()) -> jax.Array:
        """int32[sample_shape + (N, T + 1, 2)] rollouts."""
        if sample_shape:
            return _sample_many(self, key, sample_shape)
        keys = jax.random.split(key, self.modes.shape[0])
        return jax.vmap(self._rollout)(keys, self.start_states, self.modes)

    def _rollout(self, key, start, modes):
        def step(s, inputs):
            key_t, z_t = inputs
            key_a, key_b = jax.random.split(key_t)
            real = z_t >= 0
            a = jax.random.categorical(key_a, self.log_policy_table[s, :, jnp.maximum(z_t, 0)])
            branch = jax.random.categorical(key_b, jnp.log(self.next_probs[s, a]))
            s_next = self.next_states[s, a, branch]
            return jnp.where(real, s_next, s), (jnp.where(real, a, -1), jnp.where(real, s_next, -1))

        keys = jax.random.split(key, modes.shape[0])
        _, (actions, successors) = jax.lax.scan(step, start, (keys, modes))
        states = jnp.concatenate([start[None], successors])
        actions = jnp.concatenate([actions, jnp.array([-1], actions.dtype)])
        return jnp.stack([states, actions], axis=-1).astype(jnp.int32)

    def log_prob(self, value: jax.Array) -> jax.Array:
        """float[N] of ``value`` int[..., N, T + 1, 2]."""
        states, actions = value[..., 0], value[..., 1]
        s, a, s_next = states[..., :-1], actions[..., :-1], states[..., 1:]
        real = (self.modes >= 0) & (a >= 0)
        safe_s, safe_a = jnp.maximum(s, 0), jnp.maximum(a, 0)
        z = jnp.maximum(self.modes, 0)
        policy = self.log_policy_table[safe_s, safe_a, z]
        reach = jnp.sum(
            jnp.where(
                self.next_states[safe_s, safe_a] == s_next[..., None],
                self.next_probs[safe_s, safe_a],
                0.0,
            ),
            axis=-1,
        )
        terms = jnp.where(real, policy + jnp.log(reach), 0.0)
        return jnp.where(states[..., 0] == self.start_states, jnp.sum(terms, axis=-1), -jnp.inf)


def _hyperparameter(name, fixed, prior):
    if fixed is not None:
        return jnp.float32(fixed)
    return numpyro.sample(name, dist.Gamma(prior.shape, prior.rate))


def npbrs_model(data: NPBRSData, config: NPBRSConfig, predictive: bool = False):
    """The NPBRS generative model (see the module docstring for its two orders).

    Args:
        data: `NPBRSData`; with ``predictive`` only its start states (``states[:, 0]``),
            lengths, MDP and reward features are read.
        config: `NPBRSConfig`.
        predictive: simulate the demonstrations (sites ``demonstrations``, ``states``,
            ``actions``) instead of conditioning on them.
    """
    num_trajectories = data.states.shape[0]
    num_skills, dim = config.max_skills, data.reward_features.shape[1]
    mass = _hyperparameter("mass", config.fixed_mass, config.mass_prior)
    alpha = _hyperparameter("alpha", config.fixed_alpha, config.alpha_prior)
    kappa = _hyperparameter("kappa", config.fixed_kappa, config.kappa_prior)
    features = numpyro.sample(
        "features", IndianBuffet(mass, config.concentration, num_trajectories, num_skills)
    )
    shape = alpha + kappa * jnp.eye(num_skills, dtype=jnp.result_type(kappa))
    eta = numpyro.sample(
        "transition_weights",
        dist.Gamma(
            jnp.broadcast_to(shape, (num_trajectories, num_skills, num_skills)), 1.0
        ).to_event(3),
    )
    weights = numpyro.sample(
        "reward_weights",
        dist.Normal(
            jnp.zeros((num_skills, dim), data.reward_features.dtype), config.reward_prior_std
        ).to_event(2),
    )
    table = skill_log_policies(data, weights, config)
    if predictive:
        modes = numpyro.sample(
            "modes", ModeSequences(features, eta, data.lengths, data.actions.shape[1])
        )
        with numpyro.plate("trajectory", num_trajectories):
            demonstrations = numpyro.sample(
                "demonstrations",
                Demonstrations(
                    table, data.mdp.next_states, data.mdp.next_probs, data.states[:, 0], modes
                ),
            )
        numpyro.deterministic("states", demonstrations[..., 0])
        numpyro.deterministic("actions", demonstrations[:, :-1, 1])
        return
    log_likelihood = numpyro.deterministic(
        "log_likelihood", trajectory_log_likelihoods(table, data, features, eta)
    )
    with numpyro.plate("trajectory", num_trajectories):
        # the observed site ArviZ reads: its value the actions, its density the marginal
        numpyro.sample(
            "actions", ObservedActions(log_likelihood, data.actions.shape[1]), obs=data.actions
        )
    numpyro.sample(
        "modes",
        ModePosterior(
            emission_log_likelihoods(table, data.states, data.actions),
            features,
            eta,
            data.lengths,
            log_likelihood,
        ),
    )


def state_to_sites(state: NPBRSState, config: NPBRSConfig) -> dict:
    """The model's sample sites of a sampler state (fixed hyperparameters are not sites)."""
    sites = {
        "features": state.features,
        "transition_weights": state.transition_weights,
        "reward_weights": state.reward_weights,
        "modes": state.modes,
    }
    for name, fixed in (
        ("mass", config.fixed_mass),
        ("alpha", config.fixed_alpha),
        ("kappa", config.fixed_kappa),
    ):
        if fixed is None:
            sites[name] = getattr(state, name)
    return sites


def model_log_joint(state: NPBRSState, data: NPBRSData, config: NPBRSConfig) -> jax.Array:
    """log p of a state under `npbrs_model`, via `numpyro.infer.util.log_density`."""
    value, _ = log_density(npbrs_model, (data, config), {}, state_to_sites(state, config))
    return value


@partial(jax.jit, static_argnames="config")
def _predictive_draw(key, stub: NPBRSData, config: NPBRSConfig, sites: dict) -> dict:
    """One draw of the predictive branch of `npbrs_model` (``sites`` pinned): its sample and
    deterministic sites, redrawn until every row of F is non-empty.

    Every trajectory needs a skill (z_i0 ~ Uniform(f_i)), so the model gives an F with an
    empty row probability 0; rejecting such joint draws samples the model exactly.
    """

    def draw(key_draw):
        model = numpyro.handlers.seed(npbrs_model, key_draw)
        if sites:
            model = numpyro.handlers.condition(model, data=sites)
        trace = numpyro.handlers.trace(model).get_trace(stub, config, predictive=True)
        return {
            name: site["value"]
            for name, site in trace.items()
            if site["type"] in ("sample", "deterministic")
        }

    def redraw(carry):
        key_next, key_draw = jax.random.split(carry[0])
        return key_next, draw(key_draw)

    def has_empty_row(carry):
        return ~jnp.all(jnp.any(carry[1]["features"], axis=1))

    if "features" in sites:  # pinned: nothing to reject
        return draw(key)
    empty = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(draw, key))
    return jax.lax.while_loop(has_empty_row, redraw, (key, empty))[1]


#: The predictive branch's sites that are not demonstrations.
LATENT_SITES = (
    "mass",
    "alpha",
    "kappa",
    "features",
    "transition_weights",
    "reward_weights",
    "modes",
)


def simulate(
    key: jax.Array,
    mdp: TabularMDP,
    reward_features: ArrayLike,
    config: NPBRSConfig,
    num_trajectories: int,
    length: int,
    start_probs: ArrayLike | None = None,
    sites: dict | None = None,
) -> tuple[Trajectories, dict[str, jax.Array]]:
    """Prior-predictive demonstrations: one draw of `npbrs_model` with ``predictive=True``.

    The start states are drawn from ``start_probs`` float[S] (default ``mdp.start_probs``),
    with ``reward_features`` float[S, d] and key: a JAX PRNG key; then
    (gamma, alpha, kappa, F, eta, w, z) and the rollouts of ``length`` steps come from the
    model. Any latent site can be pinned through ``sites`` (e.g. ``{"features": F}``);
    unless F is pinned, joint draws with an empty row of F, which the model gives
    probability 0, are rejected.

    Returns:
        (Trajectories, truth) with truth the dict of the model's latent sites.
    """
    from npbrs.bphmm.state import NPBRSData

    key_start, key_model = jax.random.split(key)
    n, t = int(num_trajectories), int(length)
    reward_features = jnp.asarray(reward_features, jnp.float32)
    start = mdp.start_probs if start_probs is None else jnp.asarray(start_probs)
    starts = jax.random.choice(key_start, mdp.num_states, shape=(n,), p=start)
    stub = NPBRSData(
        states=jnp.zeros((n, t + 1), jnp.int32).at[:, 0].set(starts.astype(jnp.int32)),
        actions=jnp.zeros((n, t), jnp.int32),
        lengths=jnp.full(n, t, jnp.int32),
        frozen=jnp.zeros(n, bool),
        birth_pool=jnp.zeros((1, reward_features.shape[1])),
        birth_sets=jnp.zeros((n, 1), jnp.int32),
        mdp=mdp,
        reward_features=reward_features,
    )
    draw = _predictive_draw(key_model, stub, config, dict(sites or {}))
    trajectories = Trajectories(
        draw["states"],
        draw["actions"],
        jnp.zeros((n, t), jnp.float32),
        jnp.full(n, t, jnp.int32),
        jnp.full((n, t), -1, jnp.int32),
    )
    return trajectories, {name: draw[name] for name in LATENT_SITES if name in draw}
