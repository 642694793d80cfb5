"""The 8 hand-crafted hallway options of four-rooms (Sutton, Precup & Singh 1999, Fig. 2).

Per room, one option to each of its two hallways. As in Sutton et al., an option's
initiation set is its room plus the room's *other* hallway (so options chain through
hallways); its policy follows a shortest path to the target hallway; it terminates
(beta = 1) on the target hallway and anywhere outside its initiation set, and never inside
it (beta = 0). The first plan said "initiation = the room" (docs/design.md §5 has the
change); adding the entry hallway is Sutton's definition and lets the agent leave a
hallway by option, see docs/decisions.md.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from npbrs.envs.gridworld import FOUR_ROOMS_MAP, HALLWAYS, MOVES, ROOMS
from npbrs.envs.tabular import Domain
from npbrs.errors import InputError
from npbrs.rl.options import Options

__all__ = ["ROOM_HALLWAYS", "hallway_options", "hallway_option_names"]

#: The two hallways of each room.
ROOM_HALLWAYS = {
    "top-left": ("top", "left"),
    "top-right": ("top", "right"),
    "bottom-left": ("left", "bottom"),
    "bottom-right": ("right", "bottom"),
}


def _room_cells(room: str) -> set[tuple[int, int]]:
    (r0, r1), (c0, c1) = ROOMS[room]
    return {(r, c) for r in range(r0, r1) for c in range(c0, c1) if FOUR_ROOMS_MAP[r][c] != "w"}


def _moves_towards(target: tuple[int, int], region: set[tuple[int, int]]) -> dict:
    """First move (0-3, lowest index on ties) on a shortest path to ``target`` within ``region``."""
    distance = {target: 0}
    queue = deque([target])
    while queue:
        cell = queue.popleft()
        for dr, dc in MOVES:
            prev = (cell[0] - int(dr), cell[1] - int(dc))
            if prev in region and prev not in distance:
                distance[prev] = distance[cell] + 1
                queue.append(prev)
    policy = {}
    for cell in region - {target}:
        for move, (dr, dc) in enumerate(MOVES):
            nxt = (cell[0] + int(dr), cell[1] + int(dc))
            if distance.get(nxt, np.inf) == distance[cell] - 1:
                policy[cell] = move
                break
    return policy


def hallway_option_names() -> list[str]:
    """Names of the 8 options, in library order: ``"<room> -> <hallway> hallway"``."""
    return [f"{room} -> {hall} hallway" for room, halls in ROOM_HALLWAYS.items() for hall in halls]


def hallway_options(domain: Domain) -> Options:
    """The 8 hallway options on a domain laid out on the four-rooms map.

    Works for four-rooms and for code-game-world (options act on the position and are
    unavailable inside a code game).
    """
    if tuple(domain.grid) != FOUR_ROOMS_MAP:
        raise InputError(f"hallway options need the four-rooms map, {domain.name} has another")
    positions = [tuple(int(v) for v in p) for p in domain.positions]
    outside_games = (
        domain.state_table[:, domain.state_fields.index("in_code_game")] == 0
        if "in_code_game" in domain.state_fields
        else np.ones(domain.num_states, bool)
    )
    initiation, policy, termination = [], [], []
    for room, halls in ROOM_HALLWAYS.items():
        cells = _room_cells(room)
        for target_name in halls:
            (other_name,) = [h for h in halls if h != target_name]
            target, other = HALLWAYS[target_name], HALLWAYS[other_name]
            region = cells | {target, other}
            moves = _moves_towards(target, region)
            start_cells = cells | {other}
            init = np.array([p in start_cells for p in positions]) & outside_games
            initiation.append(init)
            policy.append(np.array([moves.get(p, 0) for p in positions], np.int32))
            termination.append((~init).astype(np.float32))
    return Options(np.array(initiation), np.array(policy), np.array(termination))
