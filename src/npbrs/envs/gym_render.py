"""Frames of one state of a grid domain, for the render modes of `npbrs.envs.gym`: a text map
(``"ansi"``) and an RGB image (``"rgb_array"``, 16 pixels per cell).

Both draw the domain's map with the agent, the goal cells and, on code-game-world, each
code game open or solved; they read the state only through its observation tuple
``(row, col, *flags)``.
"""

from __future__ import annotations

import numpy as np

from npbrs.envs.codegame import GAME_CELLS
from npbrs.envs.gridworld import cell_name
from npbrs.envs.tabular import Domain

__all__ = ["text_frame", "rgb_frame"]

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


def _flags(domain: Domain, observation: tuple[int, ...]) -> dict[str, int]:
    fields = domain.state_fields
    return dict(zip(fields[2:], observation[2:], strict=True))


def _game_cells(domain: Domain) -> dict[tuple[int, int], int]:
    """{cell: game number} for domains with code games, else empty."""
    if "in_code_game" not in domain.state_fields:
        return {}
    return {tuple(cell): number for number, cell in enumerate(GAME_CELLS, start=1)}


def text_frame(domain: Domain, observation: tuple[int, ...], goal_cells: set[tuple[int, int]],
               steps: int, max_steps: int, last_action: int | None) -> str:
    """The map as text (A agent, # wall, G goal, 1-3 code game, * solved game), then the
    step count, the agent's cell and last action, and the code games' progress."""
    row, col = observation[:2]
    flags = _flags(domain, observation)
    games = _game_cells(domain)
    lines = []
    for r, line in enumerate(domain.grid):
        chars = []
        for c, ch in enumerate(line):
            if (r, c) == (row, col):
                chars.append("A")
            elif ch == "w":
                chars.append("#")
            elif (r, c) in games:
                number = games[(r, c)]
                chars.append("*" if flags.get(f"done{number}") else str(number))
            elif (r, c) in goal_cells:
                chars.append("G")
            else:
                chars.append(".")
        lines.append("".join(chars))
    status = f"step {steps}/{max_steps}  at {cell_name((row, col))}"
    if last_action is not None:
        status += f"  ({domain.action_names[last_action]})"
    lines.append(status)
    if games:
        password = domain.params.get("password", "ABC")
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


def rgb_frame(domain: Domain, observation: tuple[int, ...],
              goal_cells: set[tuple[int, int]]) -> np.ndarray:
    """uint8[rows * 16, cols * 16, 3]: one square per cell, the agent a smaller square
    (purple inside a code game)."""
    grid = domain.grid
    k = _CELL_PIXELS
    image = np.empty((len(grid) * k, len(grid[0]) * k, 3), dtype=np.uint8)
    flags = _flags(domain, observation)
    games = _game_cells(domain)
    for r, line in enumerate(grid):
        for c, ch in enumerate(line):
            if ch == "w":
                colour = _COLOURS["wall"]
            elif (r, c) in games:
                colour = _COLOURS["solved" if flags.get(f"done{games[(r, c)]}") else "game"]
            elif (r, c) in goal_cells:
                colour = _COLOURS["goal"]
            else:
                colour = _COLOURS["free"]
            image[r * k : (r + 1) * k, c * k : (c + 1) * k] = colour
    row, col = observation[:2]
    agent = _COLOURS["agent_in_game" if flags.get("in_code_game") else "agent"]
    margin = k // 4
    image[row * k + margin : (row + 1) * k - margin,
          col * k + margin : (col + 1) * k - margin] = agent  # fmt: skip
    return image
