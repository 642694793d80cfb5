"""Turning demonstrations into sampler inputs, and the chain's starting state."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.likelihood import log_joint, skill_tables
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState
from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.irl.maxent import MaxEntConfig, maxent_irl_from_counts
from npbrs.rl.trajectories import Trajectories

__all__ = ["prepare_data", "initial_state", "global_skill_weights", "window_counts"]


def window_counts(trajectories: Trajectories, owners, starts, window: int, num_states: int,
                  num_actions: int) -> jax.Array:
    """float[S, A, M]: (state, action) counts of M windows [start, start + window) of rows."""
    t = jnp.arange(trajectories.max_length)
    owners, starts = jnp.asarray(owners), jnp.asarray(starts)
    lengths = trajectories.lengths[owners]
    ends = jnp.minimum(starts + window, lengths)
    inside = (t[None] >= starts[:, None]) & (t[None] < ends[:, None])
    flat = trajectories.states[owners, :-1] * num_actions + trajectories.actions[owners]
    table = jax.vmap(
        lambda f, w: jax.ops.segment_sum(w, f, num_segments=num_states * num_actions)
    )(flat, inside.astype(jnp.float32))  # [M, S*A]
    return table.T.reshape(num_states, num_actions, -1)


def _birth_pool(key, trajectories: Trajectories, mdp, reward_features, config: NPBRSConfig,
                frozen: np.ndarray):
    """MAP fits to windows of the trajectories that can propose births (the non-frozen
    ones: in iterative mode the new skills are in the new demonstrations), and each
    trajectory's set of pool rows. A frozen trajectory never proposes; its set is row 0."""
    n = trajectories.num_trajectories
    movable = np.flatnonzero(~frozen)
    if movable.size == 0:  # nothing can move: any pool will do
        movable = np.arange(n)
    per_trajectory = config.data_windows_per_trajectory
    if movable.size * per_trajectory <= config.data_pool_size:
        owners = np.repeat(movable, per_trajectory)
        sets = np.zeros((n, per_trajectory), np.int64)
        sets[movable] = np.arange(movable.size * per_trajectory).reshape(-1, per_trajectory)
    else:
        key, key_owner = jax.random.split(key)
        picks = np.asarray(jax.random.randint(key_owner, (config.data_pool_size,), 0,
                                              movable.size))
        owners = movable[picks]
        sets = np.broadcast_to(np.arange(config.data_pool_size), (n, config.data_pool_size))
    lengths = np.asarray(trajectories.lengths)[owners]
    span = np.maximum(lengths - config.data_window, 0)
    starts = np.floor(np.asarray(jax.random.uniform(key, (len(owners),))) * (span + 1))
    counts = window_counts(trajectories, owners, starts.astype(np.int32), config.data_window,
                           mdp.num_states, mdp.num_actions)
    fit_config = MaxEntConfig(soft_vi=config.soft_vi, prior_std=config.reward_prior_std,
                              max_iterations=200)
    fits = maxent_irl_from_counts(mdp, reward_features, counts, jnp.ones(len(owners)), fit_config)
    return fits.weights, jnp.asarray(sets, jnp.int32)


def prepare_data(key, trajectories: Trajectories, mdp: TabularMDP, reward_features,
                 config: NPBRSConfig, frozen=None) -> NPBRSData:
    """Validate demonstrations and build `NPBRSData` (fits the data-driven birth pool).

    Args:
        key: PRNG key (window positions of the birth pool).
        trajectories: N padded demonstrations (state and action ids of ``mdp``).
        mdp: the skills' dynamics.
        reward_features: float[S, d], phi.
        config: `NPBRSConfig`.
        frozen: bool[N] trajectories to keep fixed (iterative mode); none by default.
    """
    if not isinstance(trajectories, Trajectories):
        raise InputError(f"trajectories must be a Trajectories, got {type(trajectories).__name__}")
    trajectories.validate(mdp.num_states, mdp.num_actions)
    reward_features = jnp.asarray(reward_features, jnp.float32)
    if reward_features.ndim != 2 or reward_features.shape[0] != mdp.num_states:
        raise InputError(
            f"reward_features must have shape (num_states={mdp.num_states}, d), "
            f"got {tuple(reward_features.shape)}"
        )
    if not bool(jnp.all(jnp.isfinite(reward_features))):
        raise InputError("reward_features must be finite")
    n = trajectories.num_trajectories
    frozen = jnp.zeros(n, bool) if frozen is None else jnp.asarray(frozen, bool)
    if frozen.shape != (n,):
        raise InputError(f"frozen must have shape ({n},), got {tuple(frozen.shape)}")
    if config.birth_proposal == "data":
        pool, sets = _birth_pool(key, trajectories, mdp, reward_features, config,
                                 np.asarray(frozen))
    else:
        pool = jnp.zeros((1, reward_features.shape[1]), jnp.float32)
        sets = jnp.zeros((n, 1), jnp.int32)
    return NPBRSData(
        states=trajectories.states,
        actions=trajectories.actions,
        lengths=trajectories.lengths,
        frozen=frozen,
        free=jnp.asarray(np.flatnonzero(~np.asarray(frozen)), jnp.int32),
        birth_pool=pool,
        birth_sets=sets,
        mdp=mdp,
        reward_features=reward_features,
    )


def _start_value(fixed, prior):
    return jnp.float32(prior.shape / prior.rate if fixed is None else fixed)


def global_skill_weights(data: NPBRSData, config: NPBRSConfig, rows=None) -> jax.Array:
    """float[d]: the MAP MaxEnt-IRL reward of one skill that takes every step of the
    trajectories ``rows`` (bool[N]; default all of them)."""
    from npbrs.bphmm.moves.rewards import reward_counts

    n = data.states.shape[0]
    rows = jnp.ones(n, bool) if rows is None else jnp.asarray(rows, bool)
    real = jnp.arange(data.max_length)[None, :] < data.lengths[:, None]
    counts = reward_counts(data, jnp.where(real & rows[:, None], 0, -1), 1)
    fit = maxent_irl_from_counts(
        data.mdp, data.reward_features, counts, jnp.ones(1) * jnp.sum(rows),
        MaxEntConfig(soft_vi=config.soft_vi, prior_std=config.reward_prior_std,
                     max_iterations=300),
    )  # fmt: skip
    return fit.weights[0]


def initial_state(key, data: NPBRSData, config: NPBRSConfig, features=None, modes=None,
                  reward_weights=None, fit_global_skill: bool = True) -> NPBRSState:
    """A starting state: by default NPBRS's, one global skill (slot 0) used everywhere.

    The global skill's reward is the MAP MaxEnt-IRL fit to all demonstrations; other slots,
    and the transition weights, are prior draws; hyperparameters start at their fixed value
    or prior mean. ``features`` (bool[N, K]), ``modes`` (int[N, T]) and ``reward_weights``
    (float[K, d]) override the defaults, e.g. to seed the chain from an earlier result.
    """
    n, t = data.states.shape[0], data.actions.shape[1]
    k, d = config.max_skills, data.reward_features.shape[1]
    key_w, key_eta = jax.random.split(key)
    mass = _start_value(config.fixed_mass, config.mass_prior)
    alpha = _start_value(config.fixed_alpha, config.alpha_prior)
    kappa = _start_value(config.fixed_kappa, config.kappa_prior)
    real = jnp.arange(t)[None, :] < data.lengths[:, None]
    if features is None:
        features = jnp.zeros((n, k), bool).at[:, 0].set(True)
    features = jnp.asarray(features, bool)
    if features.shape != (n, k) or not bool(jnp.all(jnp.any(features, axis=1))):
        raise InputError(f"features must be bool[{n}, {k}] with every row non-empty")
    if modes is None:
        modes = jnp.where(real, jnp.argmax(features, axis=1)[:, None], -1)
    modes = jnp.where(real, jnp.asarray(modes, jnp.int32), -1)
    weights = config.reward_prior_std * jax.random.normal(key_w, (k, d))
    if reward_weights is not None:
        weights = jnp.asarray(reward_weights, jnp.float32)
        if weights.shape != (k, d) or not bool(jnp.all(jnp.isfinite(weights))):
            raise InputError(f"reward_weights must be finite float[{k}, {d}]")
    elif fit_global_skill:
        weights = weights.at[0].set(global_skill_weights(data, config))
    shape = alpha + kappa * jnp.eye(k)
    eta = jax.random.gamma(key_eta, jnp.broadcast_to(shape, (n, k, k)))
    eta = jnp.maximum(eta, jnp.finfo(jnp.float32).tiny)
    table, values = skill_tables(data, weights, config)
    state = NPBRSState(
        features=features,
        transition_weights=eta,
        modes=modes,
        reward_weights=weights,
        log_policies=table,
        soft_values=values,
        mass=mass,
        alpha=alpha,
        kappa=kappa,
        log_joint=jnp.float32(0.0),
    )
    return state._replace(log_joint=log_joint(state, data, config))
