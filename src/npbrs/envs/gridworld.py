"""Grid-world (open 11x11) and four-rooms (Sutton, Precup & Singh 1999).

Cells are named (row, col) in the 13x13 map including the border wall, for both maps, so
the bottom-right corner is (11, 11) in each. Actions 0-3 are up, right, down, left; a move
into a wall leaves the agent in place. With ``slip > 0`` a move goes in a uniformly random
direction with probability ``slip`` (the intended one included) instead of the chosen one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from npbrs.envs.tabular import Domain
from npbrs.errors import InputError

__all__ = [
    "FOUR_ROOMS_MAP",
    "GRID_WORLD_MAP",
    "HALLWAYS",
    "CORNERS",
    "MOVES",
    "MOVE_NAMES",
    "ROOMS",
    "make_grid_world",
    "make_four_rooms",
    "free_cells",
    "move_cell",
    "slip_branches",
    "cell_name",
]

FOUR_ROOMS_MAP = (
    "wwwwwwwwwwwww",
    "w     w     w",
    "w     w     w",
    "w           w",
    "w     w     w",
    "w     w     w",
    "ww wwww     w",
    "w     www www",
    "w     w     w",
    "w     w     w",
    "w           w",
    "w     w     w",
    "wwwwwwwwwwwww",
)

GRID_WORLD_MAP = ("w" * 13,) + ("w" + " " * 11 + "w",) * 11 + ("w" * 13,)

#: Hallway cells of four-rooms, named by the rooms they join.
HALLWAYS = {
    "top": (3, 6),  # top-left <-> top-right
    "left": (6, 2),  # top-left <-> bottom-left
    "right": (7, 9),  # top-right <-> bottom-right
    "bottom": (10, 6),  # bottom-left <-> bottom-right
}

CORNERS = {
    "top-left": (1, 1),
    "top-right": (1, 11),
    "bottom-left": (11, 1),
    "bottom-right": (11, 11),
}

#: Rooms of four-rooms as (row range, col range), ranges half-open.
ROOMS = {
    "top-left": ((1, 6), (1, 6)),
    "top-right": ((1, 7), (7, 12)),
    "bottom-left": ((7, 12), (1, 6)),
    "bottom-right": ((8, 12), (7, 12)),
}

#: (d_row, d_col) for up, right, down, left.
MOVES = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)], dtype=np.int64)
MOVE_NAMES = ("up", "right", "down", "left")


def free_cells(grid: tuple[str, ...]) -> np.ndarray:
    """int[num_cells, 2]: the free cells of a map in row-major order."""
    return np.array(
        [(r, c) for r, line in enumerate(grid) for c, ch in enumerate(line) if ch != "w"],
        dtype=np.int64,
    )


def move_cell(
    grid: tuple[str, ...], cell: Sequence[int] | np.ndarray, move: int
) -> tuple[int, int]:
    """The cell reached by one move from ``cell`` (row, col); walls leave the agent in place."""
    r, c = int(cell[0]) + int(MOVES[move][0]), int(cell[1]) + int(MOVES[move][1])
    if grid[r][c] == "w":
        return int(cell[0]), int(cell[1])
    return r, c


def slip_branches(intended: int, slip: float) -> list[tuple[int, float]]:
    """(move, probability) pairs of one move action under slipping."""
    if slip == 0.0:
        return [(intended, 1.0)]
    branches = [(intended, 1.0 - slip + slip / 4)]
    branches += [(m, slip / 4) for m in range(4) if m != intended]
    return branches


def cell_name(cell: Sequence[int] | np.ndarray) -> str:
    """A human name for a cell: a corner or hallway name if it has one, else ``(r, c)``."""
    cell = (int(cell[0]), int(cell[1]))
    for name, c in CORNERS.items():
        if c == cell:
            return name
    for name, c in HALLWAYS.items():
        if c == cell:
            return f"{name} hallway"
    return f"({cell[0]}, {cell[1]})"


def _check_slip(slip: float) -> float:
    slip = float(slip)
    if not 0.0 <= slip <= 1.0:
        raise InputError(f"slip must lie in [0, 1], got {slip}")
    return slip


def _navigation_domain(name: str, grid: tuple[str, ...], slip: float) -> Domain:
    slip = _check_slip(slip)
    cells = free_cells(grid)
    index = {(int(r), int(c)): i for i, (r, c) in enumerate(cells)}
    num_branches = 1 if slip == 0.0 else 4
    num_states = len(cells)
    next_states = np.zeros((num_states, 4, num_branches), dtype=np.int32)
    next_probs = np.zeros((num_states, 4, num_branches), dtype=np.float32)
    for s, cell in enumerate(cells):
        for a in range(4):
            for b, (move, p) in enumerate(slip_branches(a, slip)):
                next_states[s, a, b] = index[move_cell(grid, cell, move)]
                next_probs[s, a, b] = p
    return Domain(
        name=name,
        grid=grid,
        cells=cells,
        state_fields=("row", "col"),
        state_table=cells.copy(),
        next_states=next_states,
        next_probs=next_probs,
        features=np.eye(num_states, dtype=np.float32),
        action_names=MOVE_NAMES,
        params={"slip": slip},
    )


def make_grid_world(slip: float = 0.0) -> Domain:
    """The open 11x11 grid-world (121 states, 4 actions, one-hot state features)."""
    return _navigation_domain("grid-world", GRID_WORLD_MAP, slip)


def make_four_rooms(slip: float = 0.0) -> Domain:
    """Four-rooms (104 states, 4 actions, one-hot state features)."""
    return _navigation_domain("four-rooms", FOUR_ROOMS_MAP, slip)
