"""`TabularEnv`: a (domain, task) pair as a Gymnasium environment over its `TabularMDP`.

The base of the environments `npbrs.envs.gym` registers: it steps through the very arrays
of ``make_mdp(domain, task, max_steps)`` (so a Gymnasium agent and the jitted learners of
`npbrs.rl` run on the same MDP) and renders the map as text or an RGB array.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from functools import cached_property
from numbers import Integral
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from npbrs.envs.codegame import GAME_CELLS
from npbrs.envs.gridworld import cell_name
from npbrs.envs.tabular import Domain, TabularMDP
from npbrs.envs.tasks import Task, make_mdp
from npbrs.errors import InputError

__all__ = ["TabularEnv", "check_max_steps"]

_RENDER_MODES = ("ansi", "rgb_array")
_CELL_PIXELS = 16
_COLOURS = {
    "wall": (64, 64, 64),
    "free": (255, 255, 255),
    "goal": (76, 175, 80),
    "game": (255, 152, 0),
    "solved": (33, 150, 243),
    "agent": (229, 57, 53),
    "agent_in_game": (142, 36, 170),
}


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
            max_steps = check_max_steps(max_steps)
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
        self._goal_cells = {(int(r), int(c)) for r, c in domain.positions[self._terminal]}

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

    def encode(self, *observation: int | Sequence[int] | np.ndarray) -> int:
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
        if self.render_mode == "ansi":
            return self._render_text()
        return self._render_rgb()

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

    def _flags(self) -> dict[str, int]:
        fields = self.domain.state_fields
        return dict(zip(fields[2:], self._observations[self._state][2:], strict=True))

    def _render_text(self) -> str:
        row, col = self._observations[self._state][:2]
        flags = self._flags()
        games = _game_cells(self.domain)
        lines = []
        for r, line in enumerate(self.domain.grid):
            chars = []
            for c, ch in enumerate(line):
                if (r, c) == (row, col):
                    chars.append("A")
                elif ch == "w":
                    chars.append("#")
                elif (r, c) in games:
                    number = games[(r, c)]
                    chars.append("*" if flags.get(f"done{number}") else str(number))
                elif (r, c) in self._goal_cells:
                    chars.append("G")
                else:
                    chars.append(".")
            lines.append("".join(chars))
        status = f"step {self._steps}/{self.max_steps}  at {cell_name((row, col))}"
        if self._last_action is not None:
            status += f"  ({self.domain.action_names[self._last_action]})"
        lines.append(status)
        if games:
            password = self.domain.params.get("password", "ABC")
            solved = " ".join(
                f"game{n}:{'solved' if flags[f'done{n}'] else 'open'}" for n in (1, 2, 3)
            )
            if flags["in_code_game"]:
                typed = sum(flags[f"pwd{k}"] for k in (1, 2, 3))
                entry = " ".join(list(password[:typed]) + ["_"] * (3 - typed))
                lines.append(f"in code game {games[(row, col)]}: typed [{entry}]  {solved}")
            else:
                lines.append(f"not in a code game  {solved}")
        lines.append("legend: A agent, # wall, G goal, 1-3 code game, * solved game")
        return "\n".join(lines) + "\n"

    def _render_rgb(self) -> np.ndarray:
        grid = self.domain.grid
        k = _CELL_PIXELS
        image = np.empty((len(grid) * k, len(grid[0]) * k, 3), dtype=np.uint8)
        flags = self._flags()
        games = _game_cells(self.domain)
        for r, line in enumerate(grid):
            for c, ch in enumerate(line):
                if ch == "w":
                    colour = _COLOURS["wall"]
                elif (r, c) in games:
                    colour = _COLOURS["solved" if flags.get(f"done{games[(r, c)]}") else "game"]
                elif (r, c) in self._goal_cells:
                    colour = _COLOURS["goal"]
                else:
                    colour = _COLOURS["free"]
                image[r * k : (r + 1) * k, c * k : (c + 1) * k] = colour
        row, col = self._observations[self._state][:2]
        agent = _COLOURS["agent_in_game" if flags.get("in_code_game") else "agent"]
        margin = k // 4
        image[row * k + margin : (row + 1) * k - margin,
              col * k + margin : (col + 1) * k - margin] = agent  # fmt: skip
        return image


def check_max_steps(max_steps: object) -> int:
    """``max_steps`` as an int, or an `InputError` unless it is a positive integer."""
    if isinstance(max_steps, bool) or not isinstance(max_steps, Integral) or max_steps < 1:
        raise InputError(f"max_steps must be a positive integer, got {max_steps!r}")
    return int(max_steps)


def _cdf(probs: np.ndarray) -> np.ndarray:
    cum = np.cumsum(np.asarray(probs, dtype=np.float64), axis=-1)
    return cum / cum[..., -1:]


def _game_cells(domain: Domain) -> dict[tuple[int, int], int]:
    """{cell: game number} for domains with code games, else empty."""
    if "in_code_game" not in domain.state_fields:
        return {}
    return {tuple(cell): number for number, cell in enumerate(GAME_CELLS, start=1)}
