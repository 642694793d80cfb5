"""Tasks as data: a start set, a goal set and a reward, bound to a domain as a `TabularMDP`.

A set is written as in the dissertation's Appendix C.1, a tuple over the state fields with
``*`` for "any value", e.g. ``(bottom-right, 0, 0, 0, 0, *, *, *)``: the position (a corner
name or a (row, col) cell) followed by the domain's flags. The reward is ``step_reward``
(-1) per step and ``goal_reward`` (+1) for the step that enters the goal set, which is
terminal; episodes truncate at ``max_steps``. Start states are drawn uniformly from the
start set (goal states excluded).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from npbrs.envs.gridworld import CORNERS, HALLWAYS, cell_name
from npbrs.envs.tabular import Domain, TabularMDP
from npbrs.errors import InputError

__all__ = [
    "StateSet",
    "Task",
    "CURRICULUM",
    "curriculum_task",
    "make_mdp",
]

ANY = None


@dataclass(frozen=True)
class StateSet:
    """A set of states: a position (or ``None`` for any) and flag values (``None`` = any).

    ``position`` is a (row, col) cell or a corner/hallway name such as ``"bottom-right"``;
    ``flags`` lists values for the domain's fields after (row, col), and may be shorter than
    them (the rest are wildcards).
    """

    position: tuple[int, int] | str | None
    flags: tuple[int | None, ...] = ()

    def cell(self) -> tuple[int, int] | None:
        if self.position is None or not isinstance(self.position, str):
            return None if self.position is None else (int(self.position[0]), int(self.position[1]))
        named = {**CORNERS, **{f"{k}-hallway": v for k, v in HALLWAYS.items()}}
        if self.position not in named:
            raise InputError(
                f"unknown position {self.position!r}; use a (row, col) cell or one of "
                + ", ".join(sorted(named))
            )
        return named[self.position]

    def mask(self, domain: Domain) -> np.ndarray:
        """bool[num_states]: which states of ``domain`` are in the set."""
        num_flags = len(domain.state_fields) - 2
        if len(self.flags) > num_flags:
            raise InputError(
                f"{domain.name} has {num_flags} flags ({', '.join(domain.state_fields[2:])}), "
                f"the set gives {len(self.flags)}"
            )
        member = np.ones(domain.num_states, dtype=bool)
        cell = self.cell()
        if cell is not None:
            if not domain.is_free(*cell):
                raise InputError(f"cell {cell} is a wall or off the map of {domain.name}")
            member &= np.all(domain.positions == np.asarray(cell), axis=1)
        for k, value in enumerate(self.flags):
            if value is not None:
                member &= domain.state_table[:, 2 + k] == int(value)
        return member

    def describe(self) -> str:
        head = (
            "*"
            if self.position is None
            else (self.position if isinstance(self.position, str) else cell_name(self.position))
        )
        return "(" + ", ".join([head] + ["*" if v is None else str(v) for v in self.flags]) + ")"


@dataclass(frozen=True)
class Task:
    """A task on a domain: reach ``goal`` from ``start``; -1 per step, +1 on entering the goal."""

    name: str
    start: StateSet
    goal: StateSet
    description: str = ""
    step_reward: float = -1.0
    goal_reward: float = 1.0
    max_steps: int = 1000


def free_running_mdp(domain: Domain) -> TabularMDP:
    """The domain's dynamics with no terminal state and a uniform start: the MDP of skills
    (a skill's policy is defined everywhere and a segment may end anywhere)."""
    return TabularMDP.create(
        domain.next_states,
        domain.next_probs,
        0.0,
        np.zeros(domain.num_states, bool),
        np.full(domain.num_states, 1.0 / domain.num_states),
    )


def make_mdp(domain: Domain, task: Task, max_steps: int | None = None) -> TabularMDP:
    """Bind a task to a domain: rewards r(s, a, s'), terminal goal set, uniform start set."""
    goal = task.goal.mask(domain)
    start = task.start.mask(domain) & ~goal
    if not goal.any():
        raise InputError(f"task {task.name!r}: the goal set {task.goal.describe()} is empty")
    if not start.any():
        raise InputError(
            f"task {task.name!r}: the start set {task.start.describe()} has no non-goal state"
        )
    enters_goal = goal[domain.next_states]  # [S, A, B]
    rewards = np.where(enters_goal, task.goal_reward, task.step_reward).astype(np.float32)
    return TabularMDP.create(
        next_states=domain.next_states,
        next_probs=domain.next_probs,
        rewards=rewards,
        terminal=goal,
        start_probs=start / start.sum(),
        max_steps=task.max_steps if max_steps is None else max_steps,
    )


def _curriculum() -> dict[int, Task]:
    def cg(position, in_game=0, pwd=(0, 0, 0), done=(ANY, ANY, ANY)):
        return StateSet(position, (in_game, *pwd, *done))

    br = "bottom-right"
    return {
        1: Task("task 1", cg(br), cg("bottom-left"), "navigate to the bottom-left corner"),
        2: Task("task 2", cg(br), cg("top-right"), "navigate to the top-right corner"),
        3: Task("task 3", cg(br), cg("top-left"), "navigate to the top-left corner"),
        4: Task("task 4", cg("top-left"), cg(br), "navigate to the bottom-right corner"),
        5: Task(
            "task 5",
            cg(br, done=(ANY, ANY, 0)),
            cg("bottom-left", done=(ANY, ANY, 1)),
            "navigate to the bottom-left corner and solve code-game 3",
        ),
        6: Task(
            "task 6",
            cg(br, done=(ANY, 0, ANY)),
            cg("top-right", done=(ANY, 1, ANY)),
            "navigate to the top-right corner and solve code-game 2",
        ),
        7: Task(
            "task 7",
            cg(br, done=(0, ANY, ANY)),
            cg("top-left", done=(1, ANY, ANY)),
            "navigate to the top-left corner and solve code-game 1",
        ),
        8: Task(
            "task 8",
            cg(br, done=(0, 0, 0)),
            cg(br, done=(1, 1, 1)),
            "solve all three code-games, then navigate to the bottom-right corner",
        ),
    }


#: The code-game-world curriculum of Appendix C.1, keyed by task number.
CURRICULUM: dict[int, Task] = _curriculum()


def curriculum_task(number: int) -> Task:
    """Task ``number`` (1-8) of the code-game-world curriculum."""
    try:
        return CURRICULUM[int(number)]
    except (KeyError, ValueError):
        raise InputError(
            f"unknown task {number!r}; the curriculum has tasks {min(CURRICULUM)}-{max(CURRICULUM)}"
        ) from None
