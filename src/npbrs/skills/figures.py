"""Options and segmented trajectories drawn on a grid domain (dissertation Fig. 4.7, 4.9, 4.10).

An option is drawn as in Fig. 4.7 / 4.10: its initiation set shaded purple, its termination
probability beta as green concentric circles (one ring per quarter of probability, so a cell
with beta = 1 has four rings and one with beta = 0.3 one), and its policy as arrows on the
cells it acts in when called from its initiation set. Domains with flags (code-game-world)
have several states per cell; a cell shows its "base" state, the one with the fewest flags
set (all flags 0 where it exists), for the arrows, and the most of any of its states for
initiation and beta.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

from npbrs.envs import free_running_mdp
from npbrs.envs.tabular import Domain
from npbrs.io import atomic_savefig
from npbrs.plotting import action_moves, draw_map, draw_policy, plt
from npbrs.skills.execution import initiation_starts, option_outcomes
from npbrs.skills.library import OptionLibrary

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from numpy.typing import ArrayLike

    from npbrs.bphmm.segment import SegmentationResult
    from npbrs.rl.trajectories import Trajectories

__all__ = [
    "base_states",
    "draw_option",
    "plot_library",
    "plot_option_refinement",
    "draw_segmented_trajectory",
    "plot_segmented_trajectories",
]

INITIATION_COLOR = "tab:purple"
TERMINATION_COLOR = "tab:green"
RING_LEVELS = (0.25, 0.5, 0.75, 1.0)


def _cell_index(domain: Domain) -> np.ndarray:
    """int[num_states]: the row of ``domain.cells`` of every state."""
    lookup = {(int(r), int(c)): i for i, (r, c) in enumerate(domain.cells)}
    return np.array([lookup[(int(r), int(c))] for r, c in domain.positions])


def base_states(domain: Domain, among: ArrayLike | None = None) -> np.ndarray:
    """int[num_cells]: per cell, its state with the fewest flags set (lowest index on ties),
    only among the states where ``among`` (bool[S]) is True when given; -1 for a cell with
    none of them."""
    cell_of = _cell_index(domain)
    flags = (
        np.asarray(domain.state_table[:, 2:]).sum(axis=1)
        if domain.state_table.shape[1] > 2
        else np.zeros(domain.num_states)
    )
    candidates = np.ones(domain.num_states, bool) if among is None else np.asarray(among, bool)
    order = np.lexsort((np.arange(domain.num_states), flags, cell_of))
    order = order[candidates[order]]
    first = np.ones(order.size, bool)
    first[1:] = cell_of[order][1:] != cell_of[order][:-1]
    chosen = np.full(len(domain.cells), -1)
    chosen[cell_of[order[first]]] = order[first]
    return chosen


def _per_cell_max(domain: Domain, values) -> np.ndarray:
    out = np.zeros(len(domain.cells))
    np.maximum.at(out, _cell_index(domain), np.asarray(values, float))
    return out


def draw_option(
    ax: Axes,
    domain: Domain,
    initiation: ArrayLike,
    policy: ArrayLike,
    termination: ArrayLike,
    title: str | None = None,
    acting: ArrayLike | None = None,
) -> Axes:
    """One option on the map.

    Args:
        initiation: bool[S]; policy: int[S]; termination: float[S] (beta).
        acting: bool[S], the states to draw arrows on (default: the initiation set).
    """
    draw_map(ax, domain, title)
    cells = np.asarray(domain.cells)
    start = _per_cell_max(domain, initiation) > 0
    for r, c in cells[start]:
        ax.add_patch(
            Rectangle((c - 0.5, r - 0.5), 1, 1, color=INITIATION_COLOR, alpha=0.35, linewidth=0)
        )
    beta = _per_cell_max(domain, termination)
    for (r, c), b in zip(cells, beta, strict=True):
        for level in RING_LEVELS:
            if b >= level - 1e-6:
                ax.add_patch(
                    Circle(
                        (c, r), 0.45 * level, fill=False, linewidth=1.2, edgecolor=TERMINATION_COLOR
                    )
                )
    acting = np.asarray(initiation if acting is None else acting, bool)
    # per cell, a state it acts in (the fewest flags set): in Taxi a cell has 20 states
    # and the option may act in a few of them only
    base = base_states(domain, acting)
    shown = base >= 0
    if shown.any():
        draw_policy(
            ax, cells[shown], np.asarray(policy)[base[shown]], scale=0.4, moves=action_moves(domain)
        )
    return ax


def plot_library(
    library: OptionLibrary,
    domain: Domain,
    path: str | os.PathLike | None = None,
    max_steps: int = 100,
    columns: int = 4,
    title: str | None = None,
) -> Figure | str | os.PathLike:
    """One panel per option; arrows where the option acts when called (exact, from its
    initiation set, until it stops or after ``max_steps``). Written atomically to ``path``
    (returned), or, without a path, the open matplotlib figure (e.g. for a notebook)."""
    library.check(domain.num_states, domain.num_actions)
    count = max(library.num_options, 1)
    columns = min(columns, count)
    rows = int(np.ceil(count / columns))
    fig, axes = plt.subplots(
        rows, columns, figsize=(max(3.8 * columns, 6.0), 4.0 * rows), squeeze=False
    )
    if library.num_options:
        acting = _acting(library, domain, max_steps)
    for k, ax in enumerate(axes.ravel()):
        if k >= library.num_options:
            ax.axis("off")
            continue
        initiation, policy, termination = (np.asarray(a)[k] for a in library.options)
        record = library.provenance[k]
        tasks = ", ".join(record.get("tasks", []))
        label = f"{k}: {library.names[k]}" + (f"\n({tasks})" if tasks else "")
        draw_option(ax, domain, initiation, policy, termination, label, acting[k])
    if not library.num_options:
        axes[0, 0].set_title("empty library")
    handles = [
        Rectangle((0, 0), 1, 1, color=INITIATION_COLOR, alpha=0.35, label="initiation set"),
        Line2D(
            [],
            [],
            marker="o",
            markerfacecolor="none",
            markeredgecolor=TERMINATION_COLOR,
            linestyle="none",
            label="termination beta (rings per 0.25)",
        ),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=2, frameon=False, fontsize="small")
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97 if title else 1))
    if path is None:
        return fig
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return path


def _acting(library: OptionLibrary, domain: Domain, max_steps: int) -> np.ndarray:
    outcomes = option_outcomes(
        library.options, free_running_mdp(domain), max_steps, initiation_starts(library.options)
    )
    return outcomes.visits[:, 0, :] > 1e-3


def _skill_of(record: dict):
    skills = record.get("skills") or []
    return int(skills[0]) if skills else None


def plot_option_refinement(
    libraries: Iterable[tuple[str, OptionLibrary]],
    domain: Domain,
    path: str | os.PathLike,
    max_steps: int = 100,
) -> bool:
    """How options change along a curriculum (the dissertation's Fig. 4.12).

    ``libraries``: (task name, `OptionLibrary` after that task) in curriculum order. Every
    skill of the last library that already had an option after an earlier task gets a
    row: its option after the first task that had it, and after the last task. Returns
    False (and writes nothing) when no skill spans two tasks.
    """
    libraries = list(libraries)
    if len(libraries) < 2:
        return False
    last_name, last = libraries[-1]
    rows = []
    for k, record in enumerate(last.provenance):
        skill = _skill_of(record)
        for name, library in libraries[:-1]:
            earlier = [j for j, r in enumerate(library.provenance) if _skill_of(r) == skill]
            if skill is not None and earlier:
                rows.append(((name, library, earlier[0]), (last_name, last, k)))
                break
    if not rows:
        return False
    fig, axes = plt.subplots(len(rows), 2, figsize=(7.6, 4.0 * len(rows)), squeeze=False)
    acting = {}
    for row, pair in zip(axes, rows, strict=True):
        for ax, (name, library, k) in zip(row, pair, strict=True):
            if id(library) not in acting:
                acting[id(library)] = _acting(library, domain, max_steps)
            initiation, policy, termination = (np.asarray(a)[k] for a in library.options)
            draw_option(
                ax,
                domain,
                initiation,
                policy,
                termination,
                f"{library.names[k]} after {name}",
                acting[id(library)][k],
            )
    fig.suptitle("option refinement along the curriculum")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return True


def _skill_colors(skills) -> dict[int, tuple]:
    palette = plt.get_cmap("tab10")
    return {int(k): palette(i % 10) for i, k in enumerate(sorted(set(int(s) for s in skills)))}


def draw_segmented_trajectory(
    ax: Axes,
    domain: Domain,
    states: ArrayLike,
    modes: ArrayLike,
    colors: dict,
    title: str | None = None,
) -> None:
    """A trajectory's path (states int[T + 1], modes int[T]) coloured by skill segment."""
    draw_map(ax, domain, title)
    positions = np.asarray(domain.positions)[np.asarray(states)]
    rng = np.random.default_rng(0)  # fixed jitter: revisits stay visible, drawings repeat
    jitter = rng.uniform(-0.12, 0.12, size=positions.shape)
    xy = positions[:, ::-1] + jitter
    for t, z in enumerate(np.asarray(modes)):
        ax.plot(xy[t : t + 2, 0], xy[t : t + 2, 1], color=colors[int(z)], linewidth=2.5)
    switches = np.flatnonzero(np.diff(np.asarray(modes))) + 1
    ax.scatter(xy[switches, 0], xy[switches, 1], s=40, c="k", zorder=3, marker="|")
    ax.scatter([xy[0, 0]], [xy[0, 1]], s=60, c="k", marker="o", zorder=3)
    ax.scatter([xy[-1, 0]], [xy[-1, 1]], s=120, c="gold", marker="*", edgecolors="k", zorder=3)


def plot_segmented_trajectories(
    domain: Domain,
    segmentation: SegmentationResult,
    trajectories: Trajectories,
    indices: Iterable[int],
    path: str | os.PathLike,
    titles: Sequence[str] | None = None,
    columns: int = 4,
) -> str | os.PathLike:
    """Fig. 4.9: the chosen segmentation of the given trajectories, one panel each."""
    indices = [int(i) for i in indices]
    states = np.asarray(trajectories.states)
    lengths = np.asarray(segmentation.lengths)
    modes = np.asarray(segmentation.modes)
    used = np.concatenate([modes[i, : lengths[i]] for i in indices]) if indices else []
    colors = _skill_colors(used)
    columns = max(1, min(columns, len(indices)))
    rows = max(1, int(np.ceil(len(indices) / columns)))
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 3.4 * rows), squeeze=False)
    for j, ax in enumerate(axes.ravel()):
        if j >= len(indices):
            ax.axis("off")
            continue
        i = indices[j]
        title = titles[j] if titles else f"trajectory {i}"
        draw_segmented_trajectory(
            ax, domain, states[i, : lengths[i] + 1], modes[i, : lengths[i]], colors, title
        )
    handles = [
        Line2D([], [], color=c, linewidth=2.5, label=f"skill {k}") for k, c in colors.items()
    ]
    if handles:
        fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return path
