"""Input checks of soft planning and the IRL fits (`npbrs.rl.soft`, `npbrs.irl`).

Values are checked only on concrete arrays (`is_concrete`), so the checked functions also
run under ``jit``, where shapes are still checked.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError

__all__ = ["is_concrete", "check_mdp", "check_features", "check_weights", "check_rewards"]


def is_concrete(*arrays: ArrayLike) -> bool:
    """Whether no array is a tracer (then their values can be checked)."""
    return not any(isinstance(x, jax.core.Tracer) for x in arrays)


def check_mdp(mdp: object) -> TabularMDP:
    """The MDP, if it is a `TabularMDP`."""
    if not isinstance(mdp, TabularMDP):
        raise InputError(f"mdp must be a TabularMDP, got {type(mdp).__name__}")
    return mdp


def check_features(mdp: TabularMDP, features: ArrayLike) -> jax.Array:
    """features float[S, d], checked against the MDP (non-float inputs become float32)."""
    features = jnp.asarray(features)
    if features.ndim != 2 or features.shape[0] != mdp.num_states:
        raise InputError(
            f"features must have shape (num_states={mdp.num_states}, num_features), "
            f"got {tuple(features.shape)}"
        )
    if not jnp.issubdtype(features.dtype, jnp.floating):
        features = features.astype(jnp.float32)
    if is_concrete(features) and not np.all(np.isfinite(np.asarray(features))):
        raise InputError("features must be finite")
    return features


def check_weights(weights: ArrayLike, num_features: int, name: str = "weights") -> jax.Array:
    """float[K, d] (a single float[d] becomes [1, d])."""
    weights = jnp.asarray(weights)
    if not jnp.issubdtype(weights.dtype, jnp.floating):
        weights = weights.astype(jnp.float32)
    if weights.ndim == 1:
        weights = weights[None, :]
    if weights.ndim != 2 or weights.shape[1] != num_features:
        raise InputError(
            f"{name} must have shape (num_features={num_features},) or "
            f"(num_problems, {num_features}), got {tuple(weights.shape)}"
        )
    if is_concrete(weights) and not np.all(np.isfinite(np.asarray(weights))):
        raise InputError(f"{name} must be finite (got NaN or inf)")
    return weights


def check_rewards(mdp: TabularMDP, rewards: ArrayLike) -> jax.Array:
    """float[S] or float[S, B] rewards, checked against the MDP (non-float become float32)."""
    rewards = jnp.asarray(rewards)
    if not jnp.issubdtype(rewards.dtype, jnp.floating):
        rewards = rewards.astype(jnp.float32)
    if rewards.ndim not in (1, 2) or rewards.shape[0] != mdp.num_states:
        raise InputError(
            f"rewards must have shape (num_states={mdp.num_states},) or "
            f"(num_states, batch), got {tuple(rewards.shape)}"
        )
    if is_concrete(rewards) and not np.all(np.isfinite(np.asarray(rewards))):
        raise InputError("rewards must be finite (got NaN or inf)")
    return rewards
