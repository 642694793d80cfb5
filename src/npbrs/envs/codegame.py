"""Code-game-world: four-rooms with three password mini-games (dissertation §4.1).

Game 1 sits in the top-left corner, game 2 in the top-right, game 3 in the bottom-left.
Actions: 0-3 moves (up, right, down, left), 4 enter/exit, 5 input-A, 6 input-B, 7 input-C.
The password is a permutation of A, B, C shared by every game.

Rules:
- enter at a game cell whose game is unsolved sets ``in_code_game = 1``; anywhere else it
  does nothing;
- inside a game moves do nothing; an input equal to the next password character sets the
  next ``pwd`` bit; any other input (including any input once all three bits are set)
  clears all three bits;
- exit: with all three ``pwd`` bits set the game's ``done`` bit is set; in every case the
  ``pwd`` bits clear and ``in_code_game = 0``;
- inputs outside a game do nothing.

A state is the observation tuple (row, col, in_code_game, pwd1, pwd2, pwd3, done1, done2,
done3). Enumerating the tuples these rules can produce gives 880 states: 104 cells x 8
``done`` patterns outside games, plus 4 password prefixes x 4 ``done`` patterns of the other
two games inside each of the 3 games.
"""

from __future__ import annotations

import itertools

import numpy as np

from npbrs.envs.gridworld import (
    CORNERS,
    FOUR_ROOMS_MAP,
    MOVE_NAMES,
    _check_slip,
    free_cells,
    move_cell,
    slip_branches,
)
from npbrs.envs.tabular import Domain
from npbrs.errors import InputError

__all__ = ["GAME_CELLS", "CODE_GAME_ACTIONS", "CODE_GAME_FIELDS", "make_code_game_world"]

#: Cell of each code game, in game order (game 1, 2, 3).
GAME_CELLS = (CORNERS["top-left"], CORNERS["top-right"], CORNERS["bottom-left"])
CODE_GAME_ACTIONS = MOVE_NAMES + ("enter/exit", "input-A", "input-B", "input-C")
CODE_GAME_FIELDS = (
    "row", "col", "in_code_game", "pwd1", "pwd2", "pwd3", "done1", "done2", "done3",
)  # fmt: skip
ENTER_EXIT = 4
FIRST_INPUT = 5


def check_password(password: str) -> str:
    """Normalise a password ("ABC", "A-B-C", "b c a") and check it is a permutation of ABC."""
    letters = "".join(ch for ch in str(password).upper() if ch not in "- ,")
    if sorted(letters) != ["A", "B", "C"]:
        raise InputError(
            f"password must be a permutation of 'ABC' (e.g. 'ABC', 'B-C-A'), got {password!r}"
        )
    return letters


def _step(cell, in_game: int, pwd: tuple, done: tuple, action: int, password: str):
    """One deterministic transition of code-game-world on observation components."""
    if action < 4:
        return (cell if in_game else move_cell(FOUR_ROOMS_MAP, cell, action)), in_game, pwd, done
    if action == ENTER_EXIT:
        if in_game:
            game = GAME_CELLS.index(cell)
            if all(pwd):
                done = tuple(1 if g == game else d for g, d in enumerate(done))
            return cell, 0, (0, 0, 0), done
        if cell in GAME_CELLS and not done[GAME_CELLS.index(cell)]:
            return cell, 1, (0, 0, 0), done
        return cell, 0, pwd, done
    if not in_game:
        return cell, in_game, pwd, done
    typed = "ABC"[action - FIRST_INPUT]
    progress = sum(pwd)  # bits are set in order, so the count is the prefix length
    if progress < 3 and typed == password[progress]:
        pwd = tuple(1 if k <= progress else 0 for k in range(3))
    else:
        pwd = (0, 0, 0)
    return cell, in_game, pwd, done


def _enumerate_states() -> np.ndarray:
    rows = []
    for r, c in free_cells(FOUR_ROOMS_MAP):
        cell = (int(r), int(c))
        for done in itertools.product((0, 1), repeat=3):
            rows.append((*cell, 0, 0, 0, 0, *done))
            if cell in GAME_CELLS and not done[GAME_CELLS.index(cell)]:
                for progress in range(4):
                    pwd = tuple(1 if k < progress else 0 for k in range(3))
                    rows.append((*cell, 1, *pwd, *done))
    return np.array(rows, dtype=np.int64)


def make_code_game_world(password: str = "ABC", slip: float = 0.0) -> Domain:
    """Code-game-world with the given password (880 states, 8 actions).

    State features default to one-hot over states (a tabular reward in IRL); swap them with
    ``Domain.with_features``.
    """
    password = check_password(password)
    slip = _check_slip(slip)
    table = _enumerate_states()
    index = {tuple(int(v) for v in row): s for s, row in enumerate(table)}
    num_states, num_actions = len(table), len(CODE_GAME_ACTIONS)
    num_branches = 1 if slip == 0.0 else 4
    next_states = np.zeros((num_states, num_actions, num_branches), dtype=np.int32)
    next_probs = np.zeros((num_states, num_actions, num_branches), dtype=np.float32)
    for s, row in enumerate(table):
        cell, in_game = (int(row[0]), int(row[1])), int(row[2])
        pwd, done = tuple(int(v) for v in row[3:6]), tuple(int(v) for v in row[6:9])
        for a in range(num_actions):
            branches = slip_branches(a, slip) if (a < 4 and not in_game) else [(a, 1.0)]
            for b in range(num_branches):
                move, p = branches[b] if b < len(branches) else (branches[0][0], 0.0)
                ncell, nin, npwd, ndone = _step(cell, in_game, pwd, done, move, password)
                next_states[s, a, b] = index[(*ncell, nin, *npwd, *ndone)]
                next_probs[s, a, b] = p
    return Domain(
        name="code-game-world",
        grid=FOUR_ROOMS_MAP,
        cells=free_cells(FOUR_ROOMS_MAP),
        state_fields=CODE_GAME_FIELDS,
        state_table=table,
        next_states=next_states,
        next_probs=next_probs,
        features=np.eye(num_states, dtype=np.float32),
        action_names=CODE_GAME_ACTIONS,
        params={"password": password, "slip": slip},
    )
