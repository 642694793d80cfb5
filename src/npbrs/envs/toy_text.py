"""Gymnasium's tabular environments as npbrs domains: any env that publishes its model.

Gymnasium's toy-text environments (FrozenLake, CliffWalking, Taxi) and any other env
whose ``env.unwrapped.P[s][a]`` lists ``(prob, next_state, reward, terminated)`` branches
carry their whole model. `from_gymnasium` turns one into a `GymnasiumModel`:

- ``domain``: the dynamics (every branch kept, so slippery FrozenLake stays stochastic),
  with a state table from the env's own decoder where npbrs knows it (FrozenLake and
  CliffWalking: (row, col); Taxi: (row, col, passenger, destination), as ``env.decode``;
  npbrs's own envs of `npbrs.envs.gym`: their domain's);
- ``mdp``: the env's own task as a `TabularMDP`: its rewards per branch, its terminal
  states, its start distribution (``initial_state_distrib``, or the older ``isd``) and
  its time limit (``spec.max_episode_steps``; `DEFAULT_MAX_STEPS` when it has none).

The CLI and saved files name such a domain ``gymnasium:ID`` (``gymnasium:Taxi-v4``) with
the keyword arguments of ``gymnasium.make`` as its parameters, e.g.
``make_domain("gymnasium:FrozenLake-v1", is_slippery=False)``.

Terminal states: Gymnasium marks termination on a transition, npbrs on a state (absorbing,
value 0). A state is terminal when a branch enters it with ``terminated=True``; a model where an
episode can enter the same state both terminating and not (from a state reachable from
the start) is refused, as no per-state terminal set can express it. Branches out of terminal states
are kept in ``domain`` (a skill's policy is defined everywhere) and ignored by ``mdp``.
"""

from __future__ import annotations

import json
import math
import numbers
import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from npbrs.envs.tabular import Domain, TabularMDP
from npbrs.errors import InputError

if TYPE_CHECKING:
    import gymnasium

__all__ = [
    "PREFIX",
    "DEFAULT_MAX_STEPS",
    "GymnasiumModel",
    "from_gymnasium",
    "gymnasium_model",
    "is_gymnasium_name",
]

#: Names of Gymnasium domains start with this, e.g. ``gymnasium:Taxi-v4``.
PREFIX = "gymnasium:"

#: Episode cap of an env whose spec has no ``max_episode_steps`` (CliffWalking).
DEFAULT_MAX_STEPS = 1000

#: Keyword arguments that change how an env is shown or whose dynamics ``P`` does not hold.
_REFUSED_KWARGS = {
    "render_mode": "rendering is not part of the model",
    "fickle_passenger": "Taxi's fickle passenger changes destination inside step(), "
    "outside P, so P is not the env's model",
}


@dataclass(frozen=True, eq=False)
class GymnasiumModel:
    """A Gymnasium env's model: its dynamics as a `Domain` and its own task as a `TabularMDP`.

    Attributes:
        env_id: the registered id, e.g. ``"Taxi-v4"``.
        kwargs: the keyword arguments it was made with.
        domain: dynamics and state table (``domain.name`` is ``"gymnasium:" + env_id``).
        mdp: the env's rewards, terminal states, start distribution and time limit.
    """

    env_id: str
    kwargs: dict
    domain: Domain
    mdp: TabularMDP


def is_gymnasium_name(name: object) -> bool:
    """Whether ``name`` names a Gymnasium domain (``gymnasium:ID``)."""
    return isinstance(name, str) and name.startswith(PREFIX)


def gymnasium_model(name: str, **kwargs: object) -> GymnasiumModel:
    """The model of env ``gymnasium:ID`` made with ``kwargs`` (cached: one build per setting)."""
    if not is_gymnasium_name(name) or not name[len(PREFIX) :]:
        raise InputError(f"{name!r} is not gymnasium:ID (e.g. gymnasium:Taxi-v4)")
    try:
        key = json.dumps(kwargs, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError):
        raise InputError(
            f"the keyword arguments of {name} must be JSON values, got {kwargs!r}"
        ) from None
    return _cached_model(name[len(PREFIX) :], key)


@lru_cache(maxsize=16)
def _cached_model(env_id: str, kwargs_json: str) -> GymnasiumModel:
    return from_gymnasium(env_id, **json.loads(kwargs_json))


def from_gymnasium(env: str | gymnasium.Env, **kwargs: object) -> GymnasiumModel:
    """The model of a Gymnasium env: an env instance, or a registered id made with ``kwargs``.

    Raises `InputError` for an unknown id, kwargs the env rejects, an env without ``P``,
    and a ``P`` that is not a model (probabilities that do not sum to 1 or are negative,
    states outside ``[0, num_states)``, termination that depends on more than the state).
    """
    if isinstance(env, str):
        env_id = env
        for key, why in _REFUSED_KWARGS.items():
            if kwargs.get(key):
                raise InputError(
                    f"gymnasium:{env_id}: {key}={kwargs[key]!r} is not supported ({why})"
                )
        env = _make(env_id, kwargs)
    else:
        if kwargs:
            raise InputError("keyword arguments go with an env id, not with an env instance")
        env_id = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
        kwargs = dict(env.spec.kwargs) if env.spec is not None else {}
    name = PREFIX + env_id
    unwrapped = env.unwrapped
    model = getattr(unwrapped, "P", None)
    if not isinstance(model, dict) or not model:
        raise InputError(
            f"{name} publishes no tabular model: it needs env.unwrapped.P[s][a] = "
            "[(prob, next_state, reward, terminated), ...] (the toy-text envs "
            "FrozenLake, CliffWalking and Taxi have one)"
        )
    num_states, num_actions = (
        _space_size(env.observation_space, name, "observation"),
        (_space_size(env.action_space, name, "action")),
    )
    next_states, next_probs, rewards, terminated = _branches(model, num_states, num_actions, name)
    start = _start_distribution(unwrapped, num_states, name)
    terminal = _terminal_states(next_states, next_probs, terminated, start, name)
    fields, table, grid, decoded = _state_table(unwrapped, num_states)
    domain = Domain(
        name=name,
        grid=grid,
        cells=_cells(grid),
        state_fields=fields,
        state_table=table,
        next_states=next_states,
        next_probs=next_probs,
        features=np.eye(num_states, dtype=np.float32),
        action_names=_action_names(unwrapped, num_actions),
        params=dict(kwargs),
        decoded=decoded,
    )
    limit = env.spec.max_episode_steps if env.spec is not None else None
    mdp = TabularMDP.create(
        next_states, next_probs, rewards, terminal, start, max_steps=limit or DEFAULT_MAX_STEPS
    )
    return GymnasiumModel(env_id, dict(kwargs), domain, mdp)


def _make(env_id: str, kwargs: dict):
    import gymnasium

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # deprecation notices; the error says it instead
            return gymnasium.make(env_id, **kwargs)
    except gymnasium.error.Error as err:  # unknown id, unknown version, deprecated version
        raise InputError(f"gymnasium:{env_id}: {err}") from None
    except (TypeError, ValueError, KeyError, AssertionError) as err:  # kwargs it rejects
        reason = str(err).split(" was raised from the environment creator")[0]
        reason = f"unknown key {reason}" if isinstance(err, KeyError) else reason
        raise InputError(
            f"gymnasium:{env_id} rejects the keyword arguments {kwargs}: {reason}"
        ) from None


def _space_size(space, name: str, what: str) -> int:
    size = getattr(space, "n", None)
    if size is None or getattr(space, "start", 0) != 0:
        raise InputError(f"{name}: the {what} space {space} is not Discrete(n) starting at 0")
    return int(size)


def _branches(model: dict, num_states: int, num_actions: int, name: str):
    """P as padded arrays [S, A, B] (B the most branches of any (s, a)) and terminated flags."""
    if sorted(model) != list(range(num_states)):
        raise InputError(f"{name}: P must have one entry for every state 0..{num_states - 1}")
    width = 1
    for s in range(num_states):
        if not isinstance(model[s], dict) or sorted(model[s]) != list(range(num_actions)):
            raise InputError(
                f"{name}: P[{s}] must have one entry for every action 0..{num_actions - 1}"
            )
        width = max([width] + [len(model[s][a]) for a in range(num_actions)])
    shape = (num_states, num_actions, width)
    next_states = np.tile(
        np.arange(num_states, dtype=np.int32)[:, None, None], (1, num_actions, width)
    )  # padding: a self-loop of probability 0
    next_probs, rewards = np.zeros(shape, np.float64), np.zeros(shape, np.float32)
    terminated = np.zeros(shape, bool)
    for s in range(num_states):
        for a in range(num_actions):
            branches = model[s][a]
            if not branches:
                raise InputError(f"{name}: P[{s}][{a}] has no branch")
            for b, branch in enumerate(branches):
                if not isinstance(branch, tuple | list) or len(branch) != 4:
                    raise InputError(
                        f"{name}: P[{s}][{a}][{b}] = {branch!r} is not (prob, "
                        "next_state, reward, terminated)"
                    )
                prob, nxt, reward, done = branch
                if not isinstance(prob, numbers.Real) or not 0 <= prob <= 1:
                    raise InputError(
                        f"{name}: P[{s}][{a}][{b}] has probability {prob!r}, not a number in [0, 1]"
                    )
                if not isinstance(nxt, numbers.Integral) or not 0 <= nxt < num_states:
                    raise InputError(
                        f"{name}: P[{s}][{a}][{b}] goes to state {nxt!r}, not in [0, {num_states})"
                    )
                if not isinstance(reward, numbers.Real) or not math.isfinite(reward):
                    raise InputError(
                        f"{name}: P[{s}][{a}][{b}] has reward {reward!r}, not a finite number"
                    )
                next_states[s, a, b], next_probs[s, a, b] = int(nxt), float(prob)
                rewards[s, a, b], terminated[s, a, b] = float(reward), bool(done)
            total = next_probs[s, a].sum()
            if abs(total - 1.0) > 1e-6:
                raise InputError(
                    f"{name}: the probabilities of P[{s}][{a}] sum to {total:.6g}, not 1"
                )
    return next_states, next_probs.astype(np.float32), rewards, terminated


def _terminal_states(next_states, next_probs, terminated, start, name: str) -> np.ndarray:
    """bool[S]: the states entered with ``terminated`` (see the module docstring)."""
    num_states = next_states.shape[0]
    terminal = np.zeros(num_states, bool)
    real = next_probs > 0
    terminal[next_states[real & terminated]] = True
    # Only transitions an episode can take matter: out of states reachable from the start
    # without passing a terminal state (Taxi's P also lists states with the passenger at
    # the destination that no episode visits, and moves between them do not terminate).
    reached = start > 0
    frontier = reached.copy()
    while frontier.any():
        live = frontier & ~terminal
        entered = np.zeros(num_states, bool)
        entered[next_states[live][real[live]]] = True
        frontier = entered & ~reached
        reached |= entered
    live = (reached & ~terminal)[:, None, None] & real
    entered_on = next_states[live & ~terminated]
    clash = np.flatnonzero(terminal[entered_on])
    if clash.size:
        state = int(entered_on[clash[0]])
        raise InputError(
            f"{name}: state {state} is entered both with terminated=True and "
            "without; npbrs needs termination to depend on the state entered"
        )
    return terminal


def _start_distribution(unwrapped, num_states: int, name: str) -> np.ndarray:
    start = getattr(unwrapped, "initial_state_distrib", None)
    if start is None:
        start = getattr(unwrapped, "isd", None)
    if start is None:  # no start distribution published: every state is a start
        return np.full(num_states, 1.0 / num_states)
    start = np.asarray(start, np.float64)
    if start.shape != (num_states,) or start.min() < 0 or abs(start.sum() - 1) > 1e-6:
        raise InputError(
            f"{name}: initial_state_distrib is not a distribution over its {num_states} states"
        )
    return start / start.sum()


def _state_table(unwrapped, num_states: int):
    """(fields, table, grid, decoded): the env's own variables where npbrs knows its decoder,
    else the states in reading order on a near-square layout (for figures only)."""
    kind = type(unwrapped).__name__
    states = np.arange(num_states)
    own = getattr(unwrapped, "domain", None)  # npbrs's own Gymnasium envs carry their domain
    if isinstance(own, Domain) and own.num_states == num_states:
        return own.state_fields, np.asarray(own.state_table, np.int32), own.grid, own.decoded
    if kind == "TaxiEnv":
        table = np.array([list(unwrapped.decode(s)) for s in states], np.int32)
        rows, cols = int(table[:, 0].max()) + 1, int(table[:, 1].max()) + 1
        return ("row", "col", "passenger", "destination"), table, (" " * cols,) * rows, True
    if kind == "FrozenLakeEnv":
        rows, cols = int(unwrapped.nrow), int(unwrapped.ncol)
    elif kind == "CliffWalkingEnv":
        rows, cols = (int(v) for v in unwrapped.shape)
    else:
        cols = math.ceil(math.sqrt(num_states))
        rows = math.ceil(num_states / cols)
        table = np.stack([states // cols, states % cols], axis=1).astype(np.int32)
        return ("row", "col"), table, _layout(rows, cols, num_states), False
    if rows * cols != num_states:
        raise InputError(f"gymnasium {kind}: a {rows} x {cols} grid but {num_states} states")
    table = np.stack([states // cols, states % cols], axis=1).astype(np.int32)
    return ("row", "col"), table, (" " * cols,) * rows, True


def _layout(rows: int, cols: int, num_states: int) -> tuple[str, ...]:
    """A rows x cols map whose last cells beyond ``num_states`` are walls."""
    cells = [" "] * num_states + ["w"] * (rows * cols - num_states)
    return tuple("".join(cells[r * cols : (r + 1) * cols]) for r in range(rows))


def _cells(grid: tuple[str, ...]) -> np.ndarray:
    return np.array(
        [(r, c) for r, line in enumerate(grid) for c, x in enumerate(line) if x != "w"], np.int32
    ).reshape(-1, 2)


#: Action names of the toy-text envs, as their documentation gives them.
_ACTION_NAMES = {
    "FrozenLakeEnv": ("left", "down", "right", "up"),
    "CliffWalkingEnv": ("up", "right", "down", "left"),
    "TaxiEnv": ("south", "north", "east", "west", "pickup", "dropoff"),
}


def _action_names(unwrapped, num_actions: int) -> tuple[str, ...]:
    names = _ACTION_NAMES.get(type(unwrapped).__name__)
    if names is not None and len(names) == num_actions:
        return names
    return tuple(f"action {a}" for a in range(num_actions))
