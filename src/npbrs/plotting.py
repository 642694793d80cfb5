"""Shared drawing helpers: maps of grid domains, per-cell heatmaps, policy arrows, curves."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from npbrs.envs.gridworld import MOVES
from npbrs.envs.tabular import Domain

__all__ = ["plt", "draw_map", "draw_cell_values", "draw_policy", "mark_cells", "plot_curves"]


def draw_map(ax, domain: Domain, title: str | None = None):
    """Walls in dark grey, free cells white, (row, col) with row 0 at the top."""
    walls = np.array([[ch == "w" for ch in line] for line in domain.grid], float)
    ax.imshow(walls, cmap="Greys", vmin=0, vmax=1.4, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title)
    return ax


def draw_cell_values(ax, domain: Domain, cell_values, cmap="viridis", title=None, colorbar=True):
    """A heatmap of one value per free cell (float[num_cells] in ``domain.cells`` order)."""
    grid = np.full((len(domain.grid), len(domain.grid[0])), np.nan)
    for (r, c), v in zip(domain.cells, np.asarray(cell_values), strict=True):
        grid[r, c] = v
    draw_map(ax, domain, title)
    image = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, interpolation="nearest")
    if colorbar:
        ax.figure.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    return image


def draw_policy(ax, cells, actions, color="k", scale=0.35):
    """Arrows for move actions 0-3 (up, right, down, left) at the given cells.

    The map is drawn with row 0 at the top (``imshow``), so in data coordinates "up" is
    d_row = -1 and the arrow's y component is d_row itself.
    """
    cells = np.asarray(cells)
    actions = np.asarray(actions)
    moves = actions < 4
    d = MOVES[np.where(moves, actions, 0)]
    ax.quiver(
        cells[moves, 1], cells[moves, 0], d[moves, 1] * scale, d[moves, 0] * scale,
        color=color, angles="xy", scale_units="xy", scale=1, width=0.006,
    )  # fmt: skip


def mark_cells(ax, cells, label: str, color="tab:red", marker="*", size=180):
    cells = np.atleast_2d(np.asarray(cells))
    ax.scatter(cells[:, 1], cells[:, 0], c=color, marker=marker, s=size, label=label, zorder=3)


def plot_curves(ax, curves: dict, ylabel: str, xlabel: str = "episode", log=False):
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
