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
"""

from __future__ import annotations

import numpy as np

from npbrs.envs.tabular import Domain
from npbrs.errors import InputError

__all__ = ["FEATURE_MAPS", "cell_flag_features", "reward_features", "state_features"]

FEATURE_MAPS = ("states", "cells+flags")


def state_features(domain: Domain) -> np.ndarray:
    """float32[S, S]: one-hot over states."""
    return np.eye(domain.num_states, dtype=np.float32)


def cell_flag_features(domain: Domain) -> np.ndarray:
    """float32[S, num_cells + num_flags]: one-hot of the state's cell, then its flags."""
    table = np.asarray(domain.state_table)
    cells = np.asarray(domain.cells)
    cell_index = {tuple(int(v) for v in c): j for j, c in enumerate(cells)}
    one_hot = np.zeros((domain.num_states, len(cells)), np.float32)
    for s, row in enumerate(table):
        one_hot[s, cell_index[(int(row[0]), int(row[1]))]] = 1.0
    flags = (table[:, 2:] != 0).astype(np.float32)
    return np.concatenate([one_hot, flags], axis=1)


def reward_features(domain: Domain, kind: str) -> np.ndarray:
    """The feature map ``kind`` (one of `FEATURE_MAPS`) of ``domain``."""
    if kind == "states":
        return state_features(domain)
    if kind == "cells+flags":
        return cell_flag_features(domain)
    raise InputError(f"unknown reward features {kind!r}; valid: {', '.join(FEATURE_MAPS)}")
