"""Demonstrations as padded arrays: the one trajectory type of npbrs (rollouts, IRL, NPBRS)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from npbrs.errors import InputError

__all__ = ["Trajectories", "concatenate_trajectories", "trajectories_from_lists"]


class Trajectories(NamedTuple):
    """N trajectories padded to a common length T.

    Attributes:
        states: int32[N, T + 1]; states[i, :lengths[i] + 1] are visited (padding repeats
            the last state).
        actions: int32[N, T]; actions[i, :lengths[i]] are taken (padding is 0).
        rewards: float32[N, T]; 0 in the padding.
        lengths: int32[N], the number of actions of each trajectory.
        decisions: int32[N, T], what the agent had chosen when it took each action: the
            action itself (< num_actions) or ``num_actions + k`` while option k ran; -1 in
            the padding and where unknown.
    """

    states: jax.Array
    actions: jax.Array
    rewards: jax.Array
    lengths: jax.Array
    decisions: jax.Array

    @property
    def num_trajectories(self) -> int:
        return self.states.shape[0]

    @property
    def max_length(self) -> int:
        return self.actions.shape[1]

    @property
    def mask(self) -> jax.Array:
        """bool[N, T]: which action slots are real."""
        return jnp.arange(self.max_length)[None, :] < self.lengths[:, None]

    def select(self, indices: ArrayLike) -> Trajectories:
        """The trajectories at ``indices`` (int[M], in that order), padded to the longest."""
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        lengths = np.asarray(self.lengths)[indices]
        longest = max(int(lengths.max()), 1) if indices.size else 1
        return Trajectories(
            jnp.asarray(np.asarray(self.states)[indices, : longest + 1]),
            jnp.asarray(np.asarray(self.actions)[indices, :longest]),
            jnp.asarray(np.asarray(self.rewards)[indices, :longest]),
            jnp.asarray(lengths),
            jnp.asarray(np.asarray(self.decisions)[indices, :longest]),
        )

    def to_lists(self) -> list[dict[str, np.ndarray]]:
        """Unpadded NumPy arrays (states, actions, rewards, decisions), a dict per trajectory."""
        out = []
        for i, n in enumerate(np.asarray(self.lengths)):
            n = int(n)
            out.append(
                {
                    "states": np.asarray(self.states[i, : n + 1]),
                    "actions": np.asarray(self.actions[i, :n]),
                    "rewards": np.asarray(self.rewards[i, :n]),
                    "decisions": np.asarray(self.decisions[i, :n]),
                }
            )
        return out

    def validate(self, num_states: int, num_actions: int) -> Trajectories:
        """Raise `InputError` if ids are out of range or a trajectory is empty."""
        lengths = np.asarray(self.lengths)
        if lengths.size == 0:
            raise InputError("no trajectories given")
        if lengths.min() < 1:
            raise InputError(
                f"trajectory {int(np.argmin(lengths))} is empty; every trajectory needs an action"
            )
        states, actions = np.asarray(self.states), np.asarray(self.actions)
        if states.min() < 0 or states.max() >= num_states:
            raise InputError(
                f"state ids must lie in [0, {num_states}), got {states.min()}..{states.max()}"
            )
        valid = np.asarray(self.mask)
        used = actions[valid]
        if used.min() < 0 or used.max() >= num_actions:
            raise InputError(
                f"action ids must lie in [0, {num_actions}), got {used.min()}..{used.max()}"
            )
        return self


def _check_int32(ids: np.ndarray, where: str) -> None:
    """Raise `InputError` unless ``ids`` are integers that int32 holds (a cast would wrap
    larger ones and truncate floats without a word)."""
    if ids.dtype.kind not in "iu":
        raise InputError(f"{where} must be integers, got dtype {ids.dtype}")
    info = np.iinfo(np.int32)
    if ids.min() < info.min or ids.max() > info.max:
        raise InputError(f"{where} must fit in int32, got values {ids.min()}..{ids.max()}")


def trajectories_from_lists(
    states_list: Sequence[ArrayLike],
    actions_list: Sequence[ArrayLike],
    rewards_list: Sequence[ArrayLike] | None = None,
) -> Trajectories:
    """Pad lists of per-trajectory arrays (states int[T + 1], actions int[T], rewards
    float[T]: states has one more entry than actions); ids must be integers that fit in
    int32."""
    if len(states_list) == 0:
        raise InputError("no trajectories given")
    if len(states_list) != len(actions_list):
        raise InputError(
            f"got {len(states_list)} state sequences but {len(actions_list)} action sequences"
        )
    lengths = []
    for i, (s, a) in enumerate(zip(states_list, actions_list, strict=True)):
        s, a = np.asarray(s), np.asarray(a)
        if s.ndim != 1 or a.ndim != 1 or len(s) != len(a) + 1:
            raise InputError(
                f"trajectory {i}: states must be one longer than actions (s_0..s_T, a_0..a_T-1), "
                f"got {len(s)} states and {len(a)} actions"
            )
        if len(a) == 0:
            raise InputError(f"trajectory {i} is empty; every trajectory needs an action")
        for name, ids in (("states", s), ("actions", a)):
            _check_int32(ids, f"trajectory {i}: {name}")
        lengths.append(len(a))
    n, t = len(lengths), max(lengths)
    states = np.zeros((n, t + 1), np.int32)
    actions = np.zeros((n, t), np.int32)
    rewards = np.zeros((n, t), np.float32)
    decisions = np.full((n, t), -1, np.int32)
    for i, (s, a) in enumerate(zip(states_list, actions_list, strict=True)):
        k = lengths[i]
        states[i, : k + 1] = s
        states[i, k + 1 :] = s[-1]
        actions[i, :k] = a
        if rewards_list is not None:
            rewards[i, :k] = rewards_list[i]
    # device_put, not jnp.asarray: the same arrays, without a program compiled per shape
    # (about 0.1 s each, five per new shape of demonstrations)
    return Trajectories(
        *jax.device_put((states, actions, rewards, np.array(lengths, np.int32), decisions))
    )


def concatenate_trajectories(parts: Iterable[Trajectories]) -> Trajectories:
    """One `Trajectories` with the rows of every part, in order, padded to the longest."""
    parts = list(parts)
    if not parts:
        raise InputError("no trajectories to concatenate")
    for k, part in enumerate(parts):
        if not isinstance(part, Trajectories):
            raise InputError(f"part {k}: expected a Trajectories, got {type(part).__name__}")
    length = max(part.max_length for part in parts)

    def pad(part: Trajectories) -> list[np.ndarray]:
        extra = length - part.max_length
        states = np.asarray(part.states)
        return [
            np.concatenate([states, np.repeat(states[:, -1:], extra, axis=1)], axis=1),
            np.pad(np.asarray(part.actions), ((0, 0), (0, extra))),
            np.pad(np.asarray(part.rewards), ((0, 0), (0, extra))),
            np.asarray(part.lengths),
            np.pad(np.asarray(part.decisions), ((0, 0), (0, extra)), constant_values=-1),
        ]

    columns = zip(*(pad(part) for part in parts), strict=True)
    return Trajectories(*(jnp.asarray(np.concatenate(column)) for column in columns))
