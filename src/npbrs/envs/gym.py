"""Gymnasium environments over the `TabularMDP` arrays, registered by id.

Importing this module registers three ids with Gymnasium (``npbrs.envs`` itself does not
import Gymnasium, so ``import npbrs`` stays cheap)::

    import gymnasium
    import npbrs.envs.gym  # noqa: F401  (registers the ids)

    env = gymnasium.make("npbrs/FourRooms-v0", goal=(7, 9), slip=0.1)
    obs, info = env.reset(seed=0)

or, without the explicit import, ``gymnasium.make("npbrs.envs.gym:npbrs/FourRooms-v0")``.

===========================  ==================================================
id                           keyword arguments
===========================  ==================================================
``npbrs/GridWorld-v0``       ``goal=(11, 11)``, ``slip=0.0``, ``max_steps=1000``
``npbrs/FourRooms-v0``       ``goal=(11, 11)``, ``slip=0.0``, ``max_steps=1000``
``npbrs/CodeGameWorld-v0``   ``task=8``, ``password="ABC"``, ``slip=0.0``,
                             ``max_steps=1000``
===========================  ==================================================

Every environment is a `TabularEnv`: it builds the task's `TabularMDP` with `make_mdp` and
steps through those very arrays (``next_states``, ``next_probs``, ``rewards``,
``terminal``, ``start_probs``), so a Gymnasium agent and the jitted learners of
`npbrs.rl` run on exactly the same MDP; ``env.unwrapped.mdp`` hands that MDP to them.
"""

from __future__ import annotations

import operator
from functools import cached_property
from numbers import Integral, Real
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from npbrs.envs.codegame import check_password, make_code_game_world
from npbrs.envs.gridworld import cell_name, make_four_rooms, make_grid_world
from npbrs.envs.gym_render import rgb_frame, text_frame
from npbrs.envs.tabular import Domain, TabularMDP
from npbrs.envs.tasks import StateSet, Task, curriculum_task, make_mdp
from npbrs.errors import InputError

__all__ = [
    "ENV_IDS",
    "TabularEnv",
    "GridWorldEnv",
    "FourRoomsEnv",
    "CodeGameWorldEnv",
    "register_envs",
]

#: The ids this module registers, mapped to their entry points.
ENV_IDS = {
    "npbrs/GridWorld-v0": "npbrs.envs.gym:GridWorldEnv",
    "npbrs/FourRooms-v0": "npbrs.envs.gym:FourRoomsEnv",
    "npbrs/CodeGameWorld-v0": "npbrs.envs.gym:CodeGameWorldEnv",
}

_RENDER_MODES = ("ansi", "rgb_array")


class TabularEnv(gymnasium.Env[int, int]):
    """A (domain, task) pair as a Gymnasium environment (toy-text style).

    ## Description

    Steps through the `TabularMDP` that `make_mdp(domain, task, max_steps)` builds: the
    successor is ``next_states[s, a, b]`` with the branch ``b`` drawn from
    ``next_probs[s, a]`` by ``self.np_random`` (no draw when the domain is deterministic,
    i.e. has a single branch), the reward is ``rewards[s, a, b]``. The model is exposed as
    in Gymnasium's toy-text environments: ``P[s][a]`` is a list of
    ``(probability, next_state, reward, terminated)``, one entry per branch of positive
    probability, and `encode` / `decode` convert between state indices and observation
    tuples. ``mdp`` is the `TabularMDP` itself, for the JAX learners.

    ## Action Space

    ``Discrete(domain.num_actions)``; the names are ``domain.action_names``
    (0 up, 1 right, 2 down, 3 left; code-game-world adds 4 enter/exit, 5 input-A,
    6 input-B, 7 input-C).

    ## Observation Space

    ``Discrete(domain.num_states)``: the state index. ``info["observation"]`` holds the
    decoded observation tuple ``(row, col, *flags)`` with the fields
    ``domain.state_fields``; ``info["prob"]`` the probability of the sampled branch (of the
    start state on reset).

    ## Rewards

    ``task.step_reward`` (-1) per step, ``task.goal_reward`` (+1) for the step that enters
    the goal set: exactly ``mdp.rewards``.

    ## Starting State

    Drawn from ``mdp.start_probs`` (uniform over the task's start set, goal states
    excluded) with ``self.np_random``. ``reset(options={"state": s})`` starts instead at
    ``s``, a state index or an observation tuple of a non-terminal state.

    ## Episode End

    Terminated on entering a terminal (goal) state. Truncated after ``max_steps`` steps
    (only when not terminated on that step). Stepping an ended episode raises
    ``gymnasium.error.ResetNeeded``.

    ## Arguments

    - ``domain``: a `Domain` (e.g. ``make_four_rooms()``).
    - ``task``: a `Task` on that domain.
    - ``max_steps``: the episode cap; ``None`` takes ``task.max_steps``.
    - ``render_mode``: ``None``, ``"ansi"`` (a text map) or ``"rgb_array"``
      (``uint8[13 * 16, 13 * 16, 3]``).
    """

    metadata = {"render_modes": list(_RENDER_MODES), "render_fps": 4}

    def __init__(
        self,
        domain: Domain,
        task: Task,
        *,
        max_steps: int | None = None,
        render_mode: str | None = None,
    ):
        if not isinstance(domain, Domain):
            raise InputError(f"domain must be an npbrs Domain, got {type(domain).__name__}")
        if not isinstance(task, Task):
            raise InputError(f"task must be an npbrs Task, got {type(task).__name__}")
        if render_mode is not None and render_mode not in _RENDER_MODES:
            raise InputError(
                f"render_mode must be None or one of {', '.join(map(repr, _RENDER_MODES))}, "
                f"got {render_mode!r}"
            )
        if max_steps is not None:
            max_steps = _check_max_steps(max_steps)
        self.domain = domain
        self.task = task
        self.mdp: TabularMDP = make_mdp(domain, task, max_steps)
        self.max_steps = self.mdp.max_steps
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(domain.num_actions)
        self.observation_space = spaces.Discrete(domain.num_states)

        # NumPy views of the MDP's own arrays: the environment steps through these.
        self._next_states = np.asarray(self.mdp.next_states)
        self._next_probs = np.asarray(self.mdp.next_probs)
        self._rewards = np.asarray(self.mdp.rewards)
        self._terminal = np.asarray(self.mdp.terminal)
        self._start_probs = np.asarray(self.mdp.start_probs)
        self._num_branches = self._next_states.shape[2]
        # Cumulative probabilities in float64, renormalised so the last entry is exactly 1:
        # the first index whose cumulative value exceeds u ~ U[0, 1) is then never a
        # zero-probability branch and never past the end. Branch rows are kept as nested
        # lists, since a Python scan of <= 4 floats is several times faster per step than
        # `np.searchsorted` on a tiny array.
        self._branch_cdf = _cdf(self._next_probs).tolist()
        self._start_cdf = _cdf(self._start_probs)
        self._observations = [tuple(int(v) for v in row) for row in domain.state_table]
        self._goal_cells = {
            (int(r), int(c)) for r, c in domain.positions[self._terminal]
        }

        self._state: int | None = None
        self._steps = 0
        self._ended = True
        self._last_action: int | None = None

    # -- the model -------------------------------------------------------------------------

    @cached_property
    def P(self) -> dict[int, dict[int, list[tuple[float, int, float, bool]]]]:  # noqa: N802
        """The model as in toy-text: ``P[s][a] = [(prob, next_state, reward, terminated)]``.

        One entry per branch of ``next_probs[s, a]`` with positive probability, in branch
        order (two branches may lead to the same state, e.g. slipping into a wall).
        """
        next_states = self._next_states.tolist()
        probs = self._next_probs.tolist()
        rewards = self._rewards.tolist()
        terminal = self._terminal.tolist()
        model: dict[int, dict[int, list[tuple[float, int, float, bool]]]] = {}
        for s in range(self.domain.num_states):
            model[s] = {}
            for a in range(self.domain.num_actions):
                model[s][a] = [
                    (p, ns, r, terminal[ns])
                    for p, ns, r in zip(probs[s][a], next_states[s][a], rewards[s][a], strict=True)
                    if p > 0.0
                ]
        return model

    def encode(self, *observation) -> int:
        """State index of an observation: ``encode(row, col, *flags)`` or ``encode(tuple)``."""
        if len(observation) == 1:
            observation = observation[0]
        return self.domain.encode(observation)

    def decode(self, state: int) -> tuple[int, ...]:
        """Observation tuple ``(row, col, *flags)`` of a state index."""
        return self.domain.decode(state)

    # -- the Gymnasium API -----------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        super().reset(seed=seed)
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise InputError(f"options must be a dict or None, got {type(options).__name__}")
        unknown = set(options) - {"state"}
        if unknown:
            raise InputError(
                f"unknown reset option(s) {', '.join(sorted(map(repr, unknown)))}; valid: 'state'"
            )
        if options.get("state") is not None:
            state, prob = self._check_start_state(options["state"]), 1.0
        else:
            u = self.np_random.random()
            state = int(np.searchsorted(self._start_cdf, u, side="right"))
            prob = float(self._start_probs[state])
        self._state = state
        self._steps = 0
        self._ended = False
        self._last_action = None
        return state, {"observation": self._observations[state], "prob": prob}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        if self._ended:
            raise gymnasium.error.ResetNeeded(
                "the episode has ended (or never started): call reset() before step()"
            )
        action = self._check_action(action)
        s = self._state
        if self._num_branches == 1:
            branch = 0
        else:
            u = self.np_random.random()
            cdf = self._branch_cdf[s][action]
            branch = 0
            while u >= cdf[branch]:
                branch += 1
        next_state = int(self._next_states[s, action, branch])
        reward = float(self._rewards[s, action, branch])
        terminated = bool(self._terminal[next_state])
        self._steps += 1
        truncated = (not terminated) and self._steps >= self.max_steps
        self._state = next_state
        self._ended = terminated or truncated
        self._last_action = action
        info = {
            "observation": self._observations[next_state],
            "prob": float(self._next_probs[s, action, branch]),
        }
        return next_state, reward, terminated, truncated, info

    def render(self) -> str | np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() was called without a render_mode; create the environment with "
                f"render_mode set to one of {list(_RENDER_MODES)}"
            )
            return None
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        observation = self._observations[self._state]
        if self.render_mode == "ansi":
            return text_frame(self.domain, observation, self._goal_cells, self._steps,
                              self.max_steps, self._last_action)
        return rgb_frame(self.domain, observation, self._goal_cells)

    # -- helpers ---------------------------------------------------------------------------

    def _check_action(self, action) -> int:
        try:
            a = operator.index(action)
        except TypeError:
            raise InputError(
                f"action must be an integer in [0, {self.domain.num_actions}), got {action!r}"
            ) from None
        if not 0 <= a < self.domain.num_actions:
            raise InputError(f"action must lie in [0, {self.domain.num_actions}), got {a}")
        return a

    def _check_start_state(self, state) -> int:
        if isinstance(state, (tuple, list, np.ndarray)) and np.ndim(state) == 1:
            index = self.domain.encode(state)
        else:
            try:
                index = operator.index(state)
            except TypeError:
                raise InputError(
                    "options['state'] must be a state index or an observation tuple "
                    f"({', '.join(self.domain.state_fields)}), got {state!r}"
                ) from None
            if not 0 <= index < self.domain.num_states:
                raise InputError(
                    f"options['state'] = {index} is out of range [0, {self.domain.num_states})"
                )
        if self._terminal[index]:
            raise InputError(
                f"options['state'] = {index} {self._observations[index]} is a terminal (goal) "
                f"state of {self.task.name!r}; start from a non-terminal state"
            )
        return int(index)

class GridWorldEnv(TabularEnv):
    """The open 11x11 grid-world: reach one goal cell from a uniformly random start.

    ## Description

    An 11x11 room inside a wall border (cells are (row, col) on the 13x13 map, so the
    bottom-right corner is (11, 11)). The agent starts in a uniformly random non-goal cell
    and must reach ``goal``.

    ## Action Space

    ``Discrete(4)``: 0 up, 1 right, 2 down, 3 left. A move into a wall leaves the agent in
    place. With ``slip > 0`` the move goes in a uniformly random direction (the intended
    one included) with probability ``slip``.

    ## Observation Space

    ``Discrete(121)``, the index of the agent's cell; ``info["observation"]`` is
    ``(row, col)``.

    ## Rewards

    -1 per step, +1 for the step that enters the goal.

    ## Starting State

    Uniform over the 120 non-goal cells; ``reset(options={"state": s})`` picks one.

    ## Episode End

    Terminated on reaching the goal; truncated after ``max_steps`` steps.

    ## Arguments

    - ``goal``: the goal cell, a ``(row, col)`` free cell or a corner name such as
      ``"bottom-right"`` (default ``(11, 11)``).
    - ``slip``: slip probability in [0, 1] (default 0, deterministic).
    - ``max_steps``: the episode cap (default 1000).
    - ``render_mode``: ``None``, ``"ansi"`` or ``"rgb_array"``.
    """

    _DOMAIN = staticmethod(make_grid_world)

    def __init__(
        self,
        *,
        goal: tuple[int, int] | str = (11, 11),
        slip: float = 0.0,
        max_steps: int = 1000,
        render_mode: str | None = None,
        **unknown,
    ):
        _reject_unknown(type(self).__name__, unknown, ("goal", "slip", "max_steps", "render_mode"))
        domain = self._DOMAIN(slip=_check_slip(slip))
        goal = _check_goal(goal, domain)
        task = Task(
            name=f"reach {cell_name(goal)}",
            start=StateSet(None),
            goal=StateSet(goal),
            description=f"navigate from a uniformly random cell to {cell_name(goal)}",
            max_steps=_check_max_steps(max_steps),
        )
        super().__init__(domain, task, render_mode=render_mode)


class FourRoomsEnv(GridWorldEnv):
    """Four-rooms (Sutton, Precup & Singh 1999): reach one goal cell from a random start.

    ## Description

    The 13x13 four-rooms map (104 free cells) with hallways at (3, 6), (6, 2), (7, 9) and
    (10, 6). The agent starts in a uniformly random non-goal cell and must reach ``goal``.

    ## Action Space

    ``Discrete(4)``: 0 up, 1 right, 2 down, 3 left. A move into a wall leaves the agent in
    place. With ``slip > 0`` the move goes in a uniformly random direction (the intended
    one included) with probability ``slip``.

    ## Observation Space

    ``Discrete(104)``, the index of the agent's cell; ``info["observation"]`` is
    ``(row, col)``.

    ## Rewards

    -1 per step, +1 for the step that enters the goal.

    ## Starting State

    Uniform over the 103 non-goal cells; ``reset(options={"state": s})`` picks one.

    ## Episode End

    Terminated on reaching the goal; truncated after ``max_steps`` steps.

    ## Arguments

    - ``goal``: the goal cell, a ``(row, col)`` free cell or a name such as
      ``"bottom-right"`` or ``"right-hallway"`` (default ``(11, 11)``).
    - ``slip``: slip probability in [0, 1] (default 0, deterministic).
    - ``max_steps``: the episode cap (default 1000).
    - ``render_mode``: ``None``, ``"ansi"`` or ``"rgb_array"``.
    """

    _DOMAIN = staticmethod(make_four_rooms)


class CodeGameWorldEnv(TabularEnv):
    """Code-game-world: four-rooms with three password games; a task of the curriculum.

    ## Description

    Four-rooms plus three code-game cells: game 1 top-left (1, 1), game 2 top-right
    (1, 11), game 3 bottom-left (11, 1). Entering an unsolved game and typing the password
    (a permutation of A, B, C shared by all games), then exiting, solves it. ``task`` picks
    one of the eight tasks of the curriculum (Appendix C.1); task 8 solves all three games
    and returns to the bottom-right corner.

    ## Action Space

    ``Discrete(8)``: 0-3 moves (up, right, down, left), 4 enter/exit, 5 input-A,
    6 input-B, 7 input-C. Inside a game moves do nothing; outside a game inputs do nothing.
    With ``slip > 0`` a move outside a game slips as in four-rooms.

    ## Observation Space

    ``Discrete(880)``, the state index; ``info["observation"]`` is
    ``(row, col, in_code_game, pwd1, pwd2, pwd3, done1, done2, done3)``.

    ## Rewards

    -1 per step, +1 for the step that enters the task's goal set.

    ## Starting State

    Uniform over the task's start set (for task 8: the bottom-right corner with no game
    solved); ``reset(options={"state": s})`` picks any non-terminal state.

    ## Episode End

    Terminated on entering the goal set; truncated after ``max_steps`` steps.

    ## Arguments

    - ``task``: the curriculum task, an integer 1-8 (default 8).
    - ``password``: a permutation of ``"ABC"`` such as ``"BCA"`` or ``"B-C-A"``
      (default ``"ABC"``).
    - ``slip``: slip probability in [0, 1] (default 0, deterministic).
    - ``max_steps``: the episode cap (default 1000).
    - ``render_mode``: ``None``, ``"ansi"`` or ``"rgb_array"``.
    """

    def __init__(
        self,
        *,
        task: int = 8,
        password: str = "ABC",
        slip: float = 0.0,
        max_steps: int = 1000,
        render_mode: str | None = None,
        **unknown,
    ):
        _reject_unknown(
            type(self).__name__, unknown, ("task", "password", "slip", "max_steps", "render_mode")
        )
        if isinstance(task, bool) or not isinstance(task, Integral):
            raise InputError(f"task must be an integer 1-8, got {task!r}")
        if not isinstance(password, str):
            raise InputError(f"password must be a string such as 'ABC', got {password!r}")
        domain = make_code_game_world(password=check_password(password), slip=_check_slip(slip))
        super().__init__(
            domain,
            curriculum_task(int(task)),
            max_steps=_check_max_steps(max_steps),
            render_mode=render_mode,
        )


# -- argument checks and small helpers ------------------------------------------------------


def _reject_unknown(name: str, unknown: dict, valid: tuple[str, ...]) -> None:
    if unknown:
        raise InputError(
            f"{name} got unknown argument(s) {', '.join(sorted(map(repr, unknown)))}; "
            f"valid: {', '.join(valid)}"
        )


def _check_slip(slip) -> float:
    if isinstance(slip, bool) or not isinstance(slip, Real) or not 0.0 <= float(slip) <= 1.0:
        raise InputError(f"slip must be a number in [0, 1], got {slip!r}")
    return float(slip)


def _check_max_steps(max_steps) -> int:
    if isinstance(max_steps, bool) or not isinstance(max_steps, Integral) or max_steps < 1:
        raise InputError(f"max_steps must be a positive integer, got {max_steps!r}")
    return int(max_steps)


def _check_goal(goal, domain: Domain) -> tuple[int, int]:
    """A free (row, col) cell of ``domain`` from a cell or a position name."""
    if isinstance(goal, str):
        cell = StateSet(goal).cell()  # raises InputError listing the valid names
    else:
        ok = (
            isinstance(goal, (tuple, list, np.ndarray))
            and len(goal) == 2
            and all(isinstance(v, Integral) and not isinstance(v, bool) for v in goal)
        )
        if not ok:
            raise InputError(
                f"goal must be a (row, col) pair of integers or a position name such as "
                f"'bottom-right', got {goal!r}"
            )
        cell = (int(goal[0]), int(goal[1]))
    if not domain.is_free(*cell):
        rows, cols = len(domain.grid), len(domain.grid[0])
        raise InputError(
            f"goal {cell} is a wall or off the {rows}x{cols} map of {domain.name}; "
            "pick a free cell, e.g. (11, 11)"
        )
    return cell


def _cdf(probs: np.ndarray) -> np.ndarray:
    cum = np.cumsum(np.asarray(probs, dtype=np.float64), axis=-1)
    return cum / cum[..., -1:]


def register_envs() -> None:
    """Register the ids of `ENV_IDS` with Gymnasium (idempotent; runs on import)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)


register_envs()
