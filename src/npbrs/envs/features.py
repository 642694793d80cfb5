"""Reward feature maps phi(s) for inverse RL and NPBRS (pass one to `Domain.with_features`).

- ``"states"``: one-hot over states, a tabular reward (every domain's default). A skill's
  reward then says nothing about states it was never demonstrated in: in code-game-world
  a skill learned with no game solved is undefined once a game is solved.
- ``"cells+flags"``: one-hot over the free cells, plus each flag of the state (e.g.
  code-game-world's ``in_game``, password progress and ``done`` flags) as a 0/1 column.
  R(s) = w_cell(s) + sum_f w_f flag_f(s): a navigation skill rewards the same cells
  whatever the flags, so its policy carries over to every flag setting, and a code-game
  skill can reward a game's ``done`` flag. Without flags (grid-world, four-rooms) it
  equals ``"states"``.
- ``"cells"``: one-hot over the free cells only, the other variables ignored: every skill
  is a navigation skill, "be at these cells", whatever the flags (in Taxi, whatever the
  passenger and destination). A reward over the whole task then cannot be written when
  the task depends on more than the position, so a demonstration that visits several
  targets must be explained by several skills.
- ``"tiles2"``, ``"tiles3"``: coarser: one-hot over the 2 x 2 (3 x 3) tiles of the grid
  that hold a free cell, plus the flags as in ``"cells+flags"``. Every cell of a tile
  gets one reward weight, so a skill's reward is smoother and has fewer parameters (in
  four-rooms 104 cells become 36 or 16 tiles); the policies it can express are fewer.
- ``"variables"``: one-hot per state variable (each column of the state table: row, col,
  then the flags or, for Taxi, passenger and destination), R(s) = sum_v w_v[value_v(s)].
  Far fewer weights than states (Taxi: 5 + 5 + 5 + 4 = 19 for 500 states); a reward can
  then say "be at row 0" or "the passenger in the taxi" but not "at (0, 0) with the
  passenger in the taxi". Needs a domain whose state table is its own variables
  (``Domain.decoded``).

``"cells+flags"`` and the tiles treat each flag as 0/1, so they refuse a domain whose
variables after (row, col) take other values (Taxi's passenger 0-4): use ``"variables"``.
"""

from __future__ import annotations

import numpy as np

from npbrs.envs.tabular import Domain
from npbrs.errors import InputError

__all__ = [
    "FEATURE_MAPS",
    "cell_features",
    "cell_flag_features",
    "reward_features",
    "state_features",
    "tile_flag_features",
    "variable_features",
]

FEATURE_MAPS = ("states", "cells", "cells+flags", "tiles2", "tiles3", "variables")


def state_features(domain: Domain) -> np.ndarray:
    """float32[S, S]: one-hot over states."""
    return np.eye(domain.num_states, dtype=np.float32)


def cell_features(domain: Domain) -> np.ndarray:
    """float32[S, num_cells]: one-hot of the state's cell (row, col) alone."""
    return tile_flag_features(domain, 1, flags=False)


def cell_flag_features(domain: Domain) -> np.ndarray:
    """float32[S, num_cells + num_flags]: one-hot of the state's cell, then its flags."""
    return tile_flag_features(domain, 1)


def tile_flag_features(domain: Domain, size: int, flags: bool = True) -> np.ndarray:
    """float32[S, num_tiles + num_flags]: one-hot of the ``size`` x ``size`` tile of the
    state's cell (tiles without a free cell are left out), then its flags (unless not
    ``flags``)."""
    table = np.asarray(domain.state_table)
    tiles = sorted({(int(r) // size, int(c) // size) for r, c in np.asarray(domain.cells)})
    tile_index = {tile: j for j, tile in enumerate(tiles)}
    one_hot = np.zeros((domain.num_states, len(tiles)), np.float32)
    for s, row in enumerate(table):
        one_hot[s, tile_index[(int(row[0]) // size, int(row[1]) // size)]] = 1.0
    if not flags:
        return one_hot
    flags = table[:, 2:]
    if not np.isin(flags, (0, 1)).all():
        column = int(np.flatnonzero(~np.isin(flags, (0, 1)).all(axis=0))[0])
        raise InputError(
            f"{domain.name}: its variable {domain.state_fields[2 + column]!r} "
            "is not a 0/1 flag; use the reward features 'variables'"
        )
    return np.concatenate([one_hot, flags.astype(np.float32)], axis=1)


def variable_features(domain: Domain) -> np.ndarray:
    """float32[S, sum_v |values of v|]: one-hot of each state variable's value, in the order
    of ``domain.state_fields`` (only the values some state takes get a column)."""
    if not domain.decoded:
        raise InputError(
            f"{domain.name} has no known decoder: its states are not variables, "
            "so the reward features 'variables' mean nothing; use 'states'"
        )
    table = np.asarray(domain.state_table)
    columns = [(table[:, [v]] == np.unique(table[:, v])[None, :]) for v in range(table.shape[1])]
    return np.concatenate(columns, axis=1).astype(np.float32)


def reward_features(domain: Domain, kind: str) -> np.ndarray:
    """The feature map ``kind`` (one of `FEATURE_MAPS`) of ``domain``."""
    if kind == "states":
        return state_features(domain)
    if kind == "cells":
        return cell_features(domain)
    if kind == "cells+flags":
        return cell_flag_features(domain)
    if kind in ("tiles2", "tiles3"):
        return tile_flag_features(domain, int(kind[-1]))
    if kind == "variables":
        return variable_features(domain)
    raise InputError(f"unknown reward features {kind!r}; valid: {', '.join(FEATURE_MAPS)}")
