"""Turning demonstrations into sampler inputs, and the chain's starting state."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from npbrs.bphmm.gamma import gamma
from npbrs.bphmm.likelihood import (
    collapsed_log_joint,
    frozen_statistics,
    skill_tables,
    step_counts,
)
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState
from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.irl.maxent import MaxEntConfig, maxent_irl_from_counts
from npbrs.rl.trajectories import Trajectories

__all__ = [
    "prepare_data",
    "pad_data",
    "initial_state",
    "global_skill_weights",
    "window_counts",
    "with_frozen_statistics",
]


def window_counts(
    trajectories: Trajectories,
    owners: ArrayLike,
    starts: ArrayLike,
    window: int,
    num_states: int,
    num_actions: int,
) -> jax.Array:
    """float[S, A, M]: (state, action) counts of M windows [start, start + window) of rows
    (``owners`` int[M], the windows' rows; ``starts`` int[M], their first steps)."""
    t = jnp.arange(trajectories.max_length)
    owners, starts = jnp.asarray(owners), jnp.asarray(starts)
    lengths = trajectories.lengths[owners]
    ends = jnp.minimum(starts + window, lengths)
    inside = (t[None] >= starts[:, None]) & (t[None] < ends[:, None])
    flat = trajectories.states[owners, :-1] * num_actions + trajectories.actions[owners]
    table = jax.vmap(lambda f, w: jax.ops.segment_sum(w, f, num_segments=num_states * num_actions))(
        flat, inside.astype(jnp.float32)
    )  # [M, S*A]
    return table.T.reshape(num_states, num_actions, -1)


#: Gradient steps of the MaxEnt-IRL fits `prepare_data` makes (the birth pool's windows and
#: the global skill, together). They need not converge: the pool only centres a proposal
#: (any fixed pool keeps the move exact) and the global skill only starts the chain, whose
#: reward updates go on from there. Under the fits' decaying learning rate lr0 / (1 + k),
#: 100 steps cover 87% of the distance 300 would.
SETUP_FIT_STEPS = 100


def _window_owners(key, trajectories: Trajectories, config: NPBRSConfig, frozen: np.ndarray):
    """(owners, starts, sets) of the birth pool's windows: MAP fits to windows of the
    trajectories that can propose births (the non-frozen ones: in iterative mode the new
    skills are in the new demonstrations), and each trajectory's set of pool rows. A frozen
    trajectory never proposes; its set is row 0."""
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
        picks = np.asarray(jax.random.randint(key_owner, (config.data_pool_size,), 0, movable.size))
        owners = movable[picks]
        sets = np.broadcast_to(np.arange(config.data_pool_size), (n, config.data_pool_size))
    lengths = np.asarray(trajectories.lengths)[owners]
    span = np.maximum(lengths - config.data_window, 0)
    starts = np.floor(np.asarray(jax.random.uniform(key, (len(owners),))) * (span + 1))
    return owners, starts.astype(np.int32), jnp.asarray(sets, jnp.int32)


def _setup_fits(
    key, trajectories: Trajectories, mdp, reward_features, config: NPBRSConfig, frozen: np.ndarray
):
    """One batched MaxEnt-IRL fit of the birth pool's windows (``"data"`` births) and of the
    global skill, which takes every step of the non-frozen trajectories: (pool float[M, d],
    sets int32[N, W], global weights float[d])."""
    n = trajectories.num_trajectories
    moving = _moving_rows(frozen)
    if config.birth_proposal == "data":
        owners, starts, sets = _window_owners(key, trajectories, config, frozen)
        owners, starts = jnp.asarray(owners), jnp.asarray(starts)
    else:
        owners = starts = None
        sets = jnp.zeros((n, 1), jnp.int32)
    weights = _fit_setup_weights(trajectories, moving, owners, starts, mdp, reward_features, config)
    pool = weights[:-1] if config.birth_proposal == "data" else jnp.zeros_like(weights)
    return pool, sets, weights[-1]


def _moving_rows(frozen: np.ndarray) -> jax.Array:
    """bool[N]: the rows the global skill is fitted to: the non-frozen ones, or all."""
    return jnp.asarray(~frozen) if (~frozen).any() else jnp.ones(frozen.shape, bool)


# one compiled program for the counts and the fit (as array operations one by one, their
# compilations took seconds of every new data set's setup)
@partial(jax.jit, static_argnames="config")
def _fit_setup_weights(
    trajectories, moving, owners, starts, mdp, reward_features, config: NPBRSConfig
):
    """float[M + 1, d]: the windows' fits, then the global skill's (``trajectories``:
    anything with their arrays, e.g. `NPBRSData`)."""
    real = jnp.arange(trajectories.max_length)[None, :] < trajectories.lengths[:, None]
    modes = jnp.where(real & moving[:, None], 0, -1)
    counts = step_counts(
        trajectories.states,
        trajectories.actions,
        trajectories.lengths,
        modes,
        mdp.num_states,
        mdp.num_actions,
        1,
    )  # [S, A, 1]
    uses = jnp.sum(moving)[None].astype(jnp.float32)
    if owners is not None:
        windows = window_counts(
            trajectories, owners, starts, config.data_window, mdp.num_states, mdp.num_actions
        )
        counts = jnp.concatenate([windows, counts], axis=2)
        uses = jnp.concatenate([jnp.ones(owners.shape[0], uses.dtype), uses])
    return _map_fits(mdp, reward_features, counts, uses, config)


def _map_fits(mdp, reward_features, counts, uses, config: NPBRSConfig) -> jax.Array:
    """float[M, d]: the setup's MAP MaxEnt-IRL fits of M count tables (``SETUP_FIT_STEPS``
    steps under the model's reward prior), inside the caller's compiled program."""
    fit_config = MaxEntConfig(
        soft_vi=config.soft_vi, prior_std=config.reward_prior_std, max_iterations=SETUP_FIT_STEPS
    )
    return maxent_irl_from_counts(mdp, reward_features, counts, uses, fit_config).weights


def pad_data(data: NPBRSData, num_rows: int, max_length: int) -> NPBRSData:
    """``data`` padded to ``num_rows`` rows of ``max_length`` actions, so that data sets of
    different sizes share one compiled sweep (`npbrs.bphmm.chains` compiles one block per
    array shape).

    Added rows are not demonstrations (``present`` False): length 0, frozen, proposal set
    row 0, never visited by a move and not counted by the model. Steps beyond a row's length
    are already padding. ``present`` is set even when nothing is added, so that the padded
    data of every size has one pytree structure.
    """
    n, t = data.states.shape[0], data.max_length
    if num_rows < n or max_length < t:
        raise InputError(
            f"cannot pad {n} rows of {t} steps to {num_rows} rows of "
            f"{max_length} steps: padding only adds"
        )
    if data.frozen_modes is not None:
        raise InputError("pad the data before storing its frozen statistics")
    rows, steps = num_rows - n, max_length - t

    def pad(x, value, time_axis=True):
        return jnp.pad(x, ((0, rows),) + ((0, steps),) * time_axis, constant_values=value)

    present = jnp.ones(n, bool) if data.present is None else data.present
    return data._replace(
        states=pad(data.states, 0),
        actions=pad(data.actions, 0),
        lengths=pad(data.lengths, 0, False),
        frozen=pad(data.frozen, True, False),
        birth_sets=jnp.pad(data.birth_sets, ((0, rows), (0, 0))),
        free=data.free_rows,
        present=pad(present, False, False),
    )


def prepare_data(
    key: jax.Array,
    trajectories: Trajectories,
    mdp: TabularMDP,
    reward_features: ArrayLike,
    config: NPBRSConfig,
    frozen: ArrayLike | None = None,
    padded_shape: tuple[int, int] | None = None,
) -> NPBRSData:
    """Validate demonstrations and build `NPBRSData`: one batched MaxEnt-IRL fit gives the
    data-driven birth pool and the global skill (`NPBRSData.global_weights`), and the
    pool's soft values are computed for warm starts.

    Args:
        key: a JAX PRNG key (window positions of the birth pool).
        trajectories: N padded demonstrations (state and action ids of ``mdp``).
        mdp: the skills' dynamics.
        reward_features: float[S, d], phi.
        config: `NPBRSConfig`.
        frozen: bool[N] trajectories to keep fixed (iterative mode); none by default.
        padded_shape: (rows, steps) to pad the data to (`pad_data`), or None.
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
    pool, sets, global_weights = _setup_fits(
        key, trajectories, mdp, reward_features, config, np.asarray(frozen)
    )
    data = NPBRSData(
        states=trajectories.states,
        actions=trajectories.actions,
        lengths=trajectories.lengths,
        frozen=frozen,
        free=jnp.asarray(np.flatnonzero(~np.asarray(frozen)), jnp.int32),
        birth_pool=pool,
        birth_sets=sets,
        mdp=mdp,
        reward_features=reward_features,
        global_weights=global_weights,
    )
    if config.birth_proposal == "data":
        data = data._replace(birth_pool_values=skill_tables(data, pool, config)[1])
    if padded_shape is not None:
        data = pad_data(data, *(int(v) for v in padded_shape))
    return data


def global_skill_weights(data: NPBRSData, config: NPBRSConfig) -> jax.Array:
    """float[d]: the MAP MaxEnt-IRL reward of one skill that takes every step of the
    non-frozen demonstrations: ``data.global_weights`` (fitted by `prepare_data`), or the same
    fit made now for data built otherwise."""
    if data.global_weights is not None:
        return data.global_weights
    moving = _moving_rows(np.asarray(data.frozen))
    return _fit_setup_weights(data, moving, None, None, data.mdp, data.reward_features, config)[0]


def own_skills(key: jax.Array, data: NPBRSData, config: NPBRSConfig) -> dict[str, np.ndarray]:
    """`initial_state` keywords for a start with every real trajectory i on skill i alone,
    whose reward is the MAP MaxEnt-IRL fit to trajectory i (padding rows get no skill; the
    slots past the trajectories hold prior draws made with ``key``). Needs
    ``config.max_skills`` >= the number of real trajectories."""
    present = (
        np.ones(data.states.shape[0], bool) if data.present is None else np.asarray(data.present)
    )
    rows = np.flatnonzero(present)
    n, k = present.size, config.max_skills
    if rows.size > k:
        raise InputError(f"a skill per trajectory needs max_skills >= {rows.size}, got {k}")
    features = np.zeros((n, k), bool)
    features[rows, np.arange(rows.size)] = True
    fits = np.asarray(_fit_trajectories(data, jnp.asarray(rows), config))
    weights = np.array(
        config.reward_prior_std * jax.random.normal(key, (k, data.reward_features.shape[1])),
        np.float32,
    )
    weights[: rows.size] = fits  # the fits replace every draw a trajectory's skill uses
    return {"features": features, "reward_weights": weights}


@partial(jax.jit, static_argnames="config")
def _fit_trajectories(data: NPBRSData, rows, config: NPBRSConfig) -> jax.Array:
    """float[R, d]: one MaxEnt-IRL fit per trajectory of ``rows``, all its steps."""
    counts = window_counts(
        data,
        rows,
        jnp.zeros_like(rows),
        data.actions.shape[1],
        data.mdp.num_states,
        data.mdp.num_actions,
    )
    return _map_fits(
        data.mdp, data.reward_features, counts, jnp.ones(rows.shape[0], jnp.float32), config
    )


def _start_value(fixed, prior):
    return jnp.float32(prior.shape / prior.rate if fixed is None else fixed)


def initial_state(
    key: jax.Array,
    data: NPBRSData,
    config: NPBRSConfig,
    features: ArrayLike | None = None,
    modes: ArrayLike | None = None,
    reward_weights: ArrayLike | None = None,
    fit_global_skill: bool = True,
) -> NPBRSState:
    """A starting state: by default NPBRS's, one global skill (slot 0) used everywhere.

    The global skill's reward is the MAP MaxEnt-IRL fit to all demonstrations
    (`NPBRSData.global_weights`, fitted by `prepare_data`); other slots,
    and the transition weights, are prior draws; hyperparameters start at their fixed value
    or prior mean. ``features`` (bool[N, K]), ``modes`` (int[N, T]) and ``reward_weights``
    (float[K, d]) override the defaults, e.g. to seed the chain from an earlier result.
    """
    n, t = data.states.shape[0], data.actions.shape[1]
    k, d = config.max_skills, data.reward_features.shape[1]
    present = np.ones(n, bool) if data.present is None else np.asarray(data.present)
    if features is not None:
        features = np.asarray(features, bool)
        if features.shape != (n, k) or not np.all(
            (features & present[:, None]).any(axis=1) | ~present
        ):
            raise InputError(f"features must be bool[{n}, {k}] with every row non-empty")
    if modes is not None:
        modes = jnp.asarray(modes, jnp.int32)
        if modes.shape != (n, t):
            raise InputError(f"modes must be int[{n}, {t}], got {tuple(modes.shape)}")
    global_weights = None
    if reward_weights is not None:
        reward_weights = jnp.asarray(reward_weights, jnp.float32)
        if reward_weights.shape != (k, d) or not bool(jnp.all(jnp.isfinite(reward_weights))):
            raise InputError(f"reward_weights must be finite float[{k}, {d}]")
    elif fit_global_skill:
        global_weights = global_skill_weights(data, config)
    return _initial_state(key, data, config, features, modes, reward_weights, global_weights)


# one compiled program, not one per array operation (compiling those took seconds)
@partial(jax.jit, static_argnames="config")
def _initial_state(
    key, data: NPBRSData, config: NPBRSConfig, features, modes, reward_weights, global_weights
) -> NPBRSState:
    n, t = data.states.shape[0], data.actions.shape[1]
    k, d = config.max_skills, data.reward_features.shape[1]
    key_w, key_eta = jax.random.split(key)
    mass = _start_value(config.fixed_mass, config.mass_prior)
    alpha = _start_value(config.fixed_alpha, config.alpha_prior)
    kappa = _start_value(config.fixed_kappa, config.kappa_prior)
    real = jnp.arange(t)[None, :] < data.lengths[:, None]
    present = jnp.ones(n, bool) if data.present is None else data.present
    if features is None:
        features = jnp.zeros((n, k), bool).at[:, 0].set(True)
    features = features & present[:, None]
    if modes is None:
        modes = jnp.where(real, jnp.argmax(features, axis=1).astype(jnp.int32)[:, None], -1)
    modes = jnp.where(real, modes, -1)
    weights = config.reward_prior_std * jax.random.normal(key_w, (k, d), data.reward_features.dtype)
    if reward_weights is not None:
        weights = reward_weights
    elif global_weights is not None:
        weights = weights.at[0].set(global_weights)
    shape = alpha + kappa * jnp.eye(k, dtype=kappa.dtype)
    eta = gamma(key_eta, jnp.broadcast_to(shape, (n, k, k)))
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
    return state._replace(log_joint=collapsed_log_joint(state, data, config))


def with_frozen_statistics(data: NPBRSData, state: NPBRSState) -> NPBRSData:
    """``data`` holding the frozen rows' sufficient statistics (their F and z in ``state``,
    which no move changes), so that each sweep counts only the free rows. The statistics
    depend on K_max: compute them again after a re-pad. Padded data always holds them (zero
    when no real row is frozen), so that its pytree structure does not depend on that."""
    if data.present is None and not bool(jnp.any(data.frozen)):
        return data._replace(frozen_modes=None, frozen_steps=None)
    modes, steps = frozen_statistics(state, data)
    return data._replace(frozen_modes=modes, frozen_steps=steps)
