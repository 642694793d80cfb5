"""Shared drawing helpers: maps of grid domains, per-cell heatmaps, policy arrows, curves."""

from __future__ import annotations

from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np

from npbrs.envs.gridworld import MOVES
from npbrs.envs.tabular import Domain

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.colors import Colormap
    from matplotlib.image import AxesImage
    from matplotlib.typing import ColorType
    from numpy.typing import ArrayLike

__all__ = [
    "plt",
    "NAMED_MOVES",
    "action_moves",
    "draw_map",
    "draw_cell_values",
    "draw_policy",
    "mark_cells",
    "plot_curves",
]


def draw_map(ax: Axes, domain: Domain, title: str | None = None) -> Axes:
    """Walls in dark grey, free cells white, (row, col) with row 0 at the top."""
    walls = np.array([[ch == "w" for ch in line] for line in domain.grid], float)
    ax.imshow(walls, cmap="Greys", vmin=0, vmax=1.4, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title)
    return ax


def draw_cell_values(
    ax: Axes,
    domain: Domain,
    cell_values: ArrayLike,
    cmap: str | Colormap = "viridis",
    title: str | None = None,
    colorbar: bool = True,
) -> AxesImage:
    """A heatmap of one value per free cell (float[num_cells] in ``domain.cells`` order)."""
    grid = np.full((len(domain.grid), len(domain.grid[0])), np.nan)
    for (r, c), v in zip(domain.cells, np.asarray(cell_values), strict=True):
        grid[r, c] = v
    draw_map(ax, domain, title)
    image = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, interpolation="nearest")
    if colorbar:
        ax.figure.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    return image


#: (d_row, d_col) of the action names that move on a map (npbrs's worlds and Gymnasium's
#: toy-text envs); any other action (Taxi's pickup, code-game inputs) draws no arrow.
NAMED_MOVES = {
    "up": (-1, 0),
    "north": (-1, 0),
    "down": (1, 0),
    "south": (1, 0),
    "left": (0, -1),
    "west": (0, -1),
    "right": (0, 1),
    "east": (0, 1),
}


def action_moves(domain: Domain) -> np.ndarray:
    """int[A, 2]: the (d_row, d_col) each action of ``domain`` moves by its name, (0, 0) for
    an action that does not move (or whose name says nothing)."""
    return np.array(
        [NAMED_MOVES.get(name, (0, 0)) for name in domain.action_names], dtype=np.int64
    ).reshape(-1, 2)


def draw_policy(
    ax: Axes,
    cells: ArrayLike,
    actions: ArrayLike,
    color: ColorType = "k",
    scale: float = 0.35,
    moves: ArrayLike | None = None,
) -> None:
    """Arrows for the moving actions at the given cells (int[M, 2] (row, col), actions
    int[M]).

    ``moves``: int[A, 2], the (d_row, d_col) of each action (`action_moves`; default the
    built-in worlds' 0-3 = up, right, down, left, other actions still). The map is drawn
    with row 0 at the top (``imshow``), so in data coordinates "up" is d_row = -1 and the
    arrow's y component is d_row itself.
    """
    cells = np.asarray(cells)
    actions = np.asarray(actions)
    if moves is None:
        moves = np.concatenate(
            [MOVES, np.zeros((max(int(actions.max(initial=0)) - 3, 0), 2), np.int64)]
        )
    d = np.asarray(moves)[actions]
    moves = np.any(d != 0, axis=1)
    ax.quiver(
        cells[moves, 1], cells[moves, 0], d[moves, 1] * scale, d[moves, 0] * scale,
        color=color, angles="xy", scale_units="xy", scale=1, width=0.006,
    )  # fmt: skip


def mark_cells(
    ax: Axes,
    cells: ArrayLike,
    label: str,
    color: ColorType = "tab:red",
    marker: str = "*",
    size: float = 180,
) -> None:
    """A marker on each cell, int[M, 2] (row, col) (or one (row, col) pair)."""
    cells = np.atleast_2d(np.asarray(cells))
    ax.scatter(cells[:, 1], cells[:, 0], c=color, marker=marker, s=size, label=label, zorder=3)


def plot_curves(
    ax: Axes, curves: dict, ylabel: str, xlabel: str = "episode", log: bool = False
) -> Axes:
    """Mean and a ±1 std band over seeds for each named float[seeds, episodes] array."""
    for name, values in curves.items():
        values = np.asarray(values, float)
        mean, std = values.mean(0), values.std(0)
        x = np.arange(1, values.shape[1] + 1)
        (line,) = ax.plot(x, mean, label=name)
        lower = np.maximum(mean - std, mean.min() * 0.5) if log else mean - std
        ax.fill_between(x, lower, mean + std, color=line.get_color(), alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if log:
        ax.set_yscale("log")
    ax.legend()
    return ax
