"""Options (I, pi, beta) as arrays over a library of K options (call-and-return).

An option is available only in its initiation set; primitive actions are always available.
Once called, it picks ``policy[k, s]`` at each state and stops on entering s' with
probability ``termination[k, s']`` (or on a terminal state, or after the learner's
``max_option_steps``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.errors import InputError

__all__ = ["Options", "no_options", "check_options", "concat_options"]


class Options(NamedTuple):
    """initiation: bool[K, S]; policy: int32[K, S] primitive action; termination: float32[K, S]."""

    initiation: jax.Array
    policy: jax.Array
    termination: jax.Array

    @property
    def num_options(self) -> int:
        return self.initiation.shape[0]

    @property
    def num_states(self) -> int:
        return self.initiation.shape[1]


def no_options(num_states: int) -> Options:
    """The empty library: learning over primitives only."""
    return Options(
        jnp.zeros((0, num_states), bool),
        jnp.zeros((0, num_states), jnp.int32),
        jnp.ones((0, num_states), jnp.float32),
    )


def check_options(options: Options, num_states: int, num_actions: int) -> Options:
    """Validate shapes and ranges against an MDP; returns the options as JAX arrays."""
    initiation = np.asarray(options.initiation)
    policy = np.asarray(options.policy)
    termination = np.asarray(options.termination)
    k = initiation.shape[0] if initiation.ndim == 2 else -1
    for name, arr in (("initiation", initiation), ("policy", policy), ("termination", termination)):
        if arr.shape != (k, num_states):
            raise InputError(
                f"options.{name} must have shape (num_options, num_states={num_states}), "
                f"got {arr.shape}"
            )
    if k and (policy.min() < 0 or policy.max() >= num_actions):
        raise InputError(f"options.policy must hold actions in [0, {num_actions})")
    if not np.all(np.isfinite(termination)) or (
        k and (termination.min() < 0 or termination.max() > 1)
    ):
        raise InputError("options.termination must be probabilities in [0, 1] (no NaN)")
    return Options(
        jnp.asarray(initiation, bool),
        jnp.asarray(policy, jnp.int32),
        jnp.asarray(termination, jnp.float32),
    )


def concat_options(*libraries: Options) -> Options:
    """Stack several option arrays into one library, in order."""
    return Options(*(jnp.concatenate(parts, axis=0) for parts in zip(*libraries, strict=True)))
