"""The array form every learner in npbrs takes: a `Domain` (dynamics without reward) and a
`TabularMDP` (a domain bound to one task's reward, terminal set and start distribution).

Dynamics are stored sparsely as `num_branches` successor states per (state, action), which
covers deterministic worlds (one branch) and slippery ones (a few branches) alike:

    P(s' | s, a) = sum_b next_probs[s, a, b] * [next_states[s, a, b] == s'].

Planning, soft value iteration and the JAX learners all read these two arrays, and the
Gymnasium wrappers step through the very same ones, so the two can never disagree.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from npbrs.errors import InputError

__all__ = ["Domain", "TabularMDP"]


@dataclass(frozen=True, eq=False)
class Domain:
    """An environment's dynamics and state description, shared by all of its tasks.

    Attributes:
        name: registry name, e.g. ``"four-rooms"``.
        grid: the map as strings, ``"w"`` for wall, ``" "`` for a free cell.
        cells: int[num_cells, 2], the (row, col) of every free cell.
        state_fields: names of the columns of ``state_table``; always starts ``("row", "col")``.
        state_table: int[num_states, num_fields], the observation tuple of every state.
        next_states: int[num_states, num_actions, num_branches] successor states.
        next_probs: float[num_states, num_actions, num_branches], rows sum to 1.
        features: float[num_states, num_features], the state features phi(s) for IRL.
        action_names: one name per action.
        params: the constructor arguments that built it (e.g. ``{"password": "ABC"}``), so a
            saved result can name the exact domain it belongs to.
        decoded: whether ``state_table`` holds the env's own variables; False for an env
            without a known decoder, whose states are only laid out in reading order for
            figures (features built from the table would then mean nothing).
    """

    name: str
    grid: tuple[str, ...]
    cells: np.ndarray
    state_fields: tuple[str, ...]
    state_table: np.ndarray
    next_states: np.ndarray
    next_probs: np.ndarray
    features: np.ndarray
    action_names: tuple[str, ...]
    params: dict = field(default_factory=dict)
    decoded: bool = True
    _index: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        index = {tuple(int(v) for v in row): s for s, row in enumerate(self.state_table)}
        if len(index) != self.num_states:
            raise ValueError(f"{self.name}: state_table rows are not unique")
        object.__setattr__(self, "_index", index)
        if self.next_states.shape != self.next_probs.shape:
            raise ValueError("next_states and next_probs must have the same shape")
        if not np.allclose(self.next_probs.sum(-1), 1.0):
            raise ValueError("next_probs must sum to 1 over branches")

    @property
    def num_states(self) -> int:
        return self.state_table.shape[0]

    @property
    def num_actions(self) -> int:
        return self.next_states.shape[1]

    @property
    def num_features(self) -> int:
        return self.features.shape[1]

    @property
    def positions(self) -> np.ndarray:
        """int[num_states, 2]: the (row, col) cell of every state."""
        return self.state_table[:, :2]

    @property
    def is_deterministic(self) -> bool:
        return self.next_states.shape[2] == 1

    def is_free(self, row: int, col: int) -> bool:
        return (
            0 <= row < len(self.grid)
            and 0 <= col < len(self.grid[0])
            and (self.grid[row][col] != "w")
        )

    def encode(self, observation: ArrayLike) -> int:
        """State index of an observation tuple int[2 + F] (row, col, *flags); raises on unknown
        tuples."""
        key = tuple(int(v) for v in np.asarray(observation).ravel())
        try:
            return self._index[key]
        except KeyError:
            raise InputError(
                f"{self.name}: {key} is not a state; a state is "
                f"({', '.join(self.state_fields)}) with (row, col) a free cell"
            ) from None

    def decode(self, state: int) -> tuple[int, ...]:
        """Observation tuple (row, col, *flags) of a state index."""
        if not 0 <= int(state) < self.num_states:
            raise InputError(f"{self.name}: state id {state} out of range [0, {self.num_states})")
        return tuple(int(v) for v in self.state_table[int(state)])

    def with_features(self, features: np.ndarray) -> Domain:
        """The same domain with other state features phi[num_states, d]."""
        features = np.asarray(features, dtype=np.float32)
        if features.ndim != 2 or features.shape[0] != self.num_states:
            raise InputError(
                f"features must have shape (num_states={self.num_states}, d), got {features.shape}"
            )
        if not np.all(np.isfinite(features)):
            raise InputError("features must be finite")
        return dataclasses.replace(self, features=features)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class TabularMDP:
    """A domain bound to a task: the arrays the planners and learners run on (a JAX pytree).

    Attributes:
        next_states: int32[num_states, num_actions, num_branches].
        next_probs: float32[num_states, num_actions, num_branches].
        rewards: float32[num_states, num_actions, num_branches], r(s, a, s') per branch.
        terminal: bool[num_states]; terminal states are absorbing with value 0.
        start_probs: float32[num_states], the start-state distribution.
        arrivals: int32[num_states, M], the branches that arrive in each state, as flat
            indices into the (state, action, branch) arrays, -1 where a state has fewer
            than M (the largest in-degree); shape (num_states, 0) when some state has more
            than `MAX_ARRIVAL_TABLE` times num_actions x num_branches of them. Computed
            by `create`. It turns sums over predecessors (occupancies, expected arrivals)
            into gathers, several times faster than a scatter on the CPU.
        max_steps: episode cap (static); an episode truncates after this many steps.
    """

    next_states: jax.Array
    next_probs: jax.Array
    rewards: jax.Array
    terminal: jax.Array
    start_probs: jax.Array
    arrivals: jax.Array
    max_steps: int = field(metadata=dict(static=True), default=1000)

    @property
    def num_states(self) -> int:
        return self.next_states.shape[0]

    @property
    def num_actions(self) -> int:
        return self.next_states.shape[1]

    @property
    def expected_rewards(self) -> jax.Array:
        """float32[num_states, num_actions]: E[r(s, a, s')]."""
        return jnp.sum(self.next_probs * self.rewards, axis=-1)

    @classmethod
    def create(
        cls,
        next_states: ArrayLike,
        next_probs: ArrayLike,
        rewards: ArrayLike,
        terminal: ArrayLike,
        start_probs: ArrayLike,
        max_steps: int = 1000,
    ) -> TabularMDP:
        """Validated constructor from array-likes (NumPy or JAX): next_states int[S, A, B],
        next_probs float[S, A, B], rewards float[S, A, B] (or broadcastable to it), terminal
        bool[S], start_probs float[S]."""
        next_states = np.asarray(next_states, dtype=np.int32)
        next_probs = np.asarray(next_probs, dtype=np.float32)
        rewards = np.broadcast_to(np.asarray(rewards, dtype=np.float32), next_states.shape)
        terminal = np.asarray(terminal, dtype=bool)
        start_probs = np.asarray(start_probs, dtype=np.float32)
        num_states = next_states.shape[0]
        if next_states.ndim != 3 or next_probs.shape != next_states.shape:
            raise InputError(
                "next_states and next_probs must both have shape "
                f"(num_states, num_actions, num_branches), got {next_states.shape} "
                f"and {next_probs.shape}"
            )
        if next_states.min() < 0 or next_states.max() >= num_states:
            raise InputError(f"next_states must lie in [0, {num_states})")
        if terminal.shape != (num_states,) or start_probs.shape != (num_states,):
            raise InputError(f"terminal and start_probs must have shape ({num_states},)")
        if not np.isclose(start_probs.sum(), 1.0) or start_probs.min() < 0:
            raise InputError("start_probs must be a probability distribution")
        if int(max_steps) <= 0:
            raise InputError(f"max_steps must be positive, got {max_steps}")
        return cls(
            next_states=jnp.asarray(next_states),
            next_probs=jnp.asarray(next_probs),
            rewards=jnp.asarray(rewards),
            terminal=jnp.asarray(terminal),
            start_probs=jnp.asarray(start_probs),
            arrivals=jnp.asarray(_arrival_table(next_states)),
            max_steps=int(max_steps),
        )


#: `TabularMDP.arrivals` is built when the largest in-degree is at most this many times
#: num_actions x num_branches (a gather of that width stays cheaper than a scatter).
MAX_ARRIVAL_TABLE = 4


def _arrival_table(next_states: np.ndarray) -> np.ndarray:
    """int32[S, M]: for each state the flat indices of the (s, a, b) branches that arrive in
    it, in increasing order, padded with -1 (see `TabularMDP.arrivals`)."""
    num_states = next_states.shape[0]
    targets = next_states.reshape(-1)
    in_degree = np.bincount(targets, minlength=num_states)
    width = int(in_degree.max(initial=0))
    if width > MAX_ARRIVAL_TABLE * next_states.shape[1] * next_states.shape[2]:
        return np.zeros((num_states, 0), np.int32)
    order = np.argsort(targets, kind="stable")
    starts = np.concatenate([[0], np.cumsum(in_degree)[:-1]])
    position = np.arange(targets.size) - np.repeat(starts, in_degree)
    table = np.full((num_states, width), -1, np.int32)
    table[targets[order], position] = order
    return table
