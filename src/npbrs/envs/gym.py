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

from numbers import Integral, Real

import gymnasium
import numpy as np

from npbrs.envs.codegame import check_password, make_code_game_world
from npbrs.envs.gridworld import cell_name, make_four_rooms, make_grid_world
from npbrs.envs.tabular import Domain
from npbrs.envs.tabular_env import TabularEnv, check_max_steps
from npbrs.envs.tasks import StateSet, Task, curriculum_task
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
        **unknown: object,
    ) -> None:
        _reject_unknown(type(self).__name__, unknown, ("goal", "slip", "max_steps", "render_mode"))
        domain = self._DOMAIN(slip=_check_slip(slip))
        goal = _check_goal(goal, domain)
        task = Task(
            name=f"reach {cell_name(goal)}",
            start=StateSet(None),
            goal=StateSet(goal),
            description=f"navigate from a uniformly random cell to {cell_name(goal)}",
            max_steps=check_max_steps(max_steps),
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
        **unknown: object,
    ) -> None:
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
            max_steps=check_max_steps(max_steps),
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


def register_envs() -> None:
    """Register the ids of `ENV_IDS` with Gymnasium (idempotent; runs on import)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)


register_envs()
