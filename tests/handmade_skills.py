"""Hand-made segmentations with known skills, shared by the skills tests.

In four-rooms, skill slot 1 walks from a cell of the bottom-right room to the bottom
hallway (10, 6) and skill slot 3 from that hallway to the bottom-left corner (11, 1); their
rewards are +5 on arriving at those cells (one-hot features), so their greedy soft-Q
policies are shortest paths there. Slot 5 holds a copy of slot 1's reward.
"""

from collections import deque

import numpy as np

from npbrs.bphmm.segment import SegmentationResult
from npbrs.bphmm.state import NPBRSConfig
from npbrs.envs import ROOMS, free_running_mdp, make_four_rooms
from npbrs.rl.trajectories import trajectories_from_lists
from npbrs.skills import svm_inputs

DOMAIN = make_four_rooms()
MDP = free_running_mdp(DOMAIN)
INPUTS = svm_inputs(DOMAIN)
HALLWAY, CORNER = (10, 6), (11, 1)
TO_HALLWAY, TO_CORNER, UNUSED = 1, 3, 4
K_MAX = 6


def shortest_path(start, goal):
    """States of a shortest path (BFS over the deterministic dynamics) and its actions."""
    source, target = DOMAIN.encode(start), DOMAIN.encode(goal)
    parent = {source: None}
    queue = deque([source])
    while queue:
        s = queue.popleft()
        for a in range(4):
            nxt = int(DOMAIN.next_states[s, a, 0])
            if nxt not in parent:
                parent[nxt] = (s, a)
                queue.append(nxt)
    states, actions = [target], []
    while parent[states[-1]] is not None:
        s, a = parent[states[-1]]
        states.append(s)
        actions.append(a)
    return states[::-1], actions[::-1]


def room_cells(room):
    (r0, r1), (c0, c1) = ROOMS[room]
    return [(r, c) for r in range(r0, r1) for c in range(c0, c1) if DOMAIN.is_free(r, c)]


def segmentation_of(plans, extra_features=()):
    """A `SegmentationResult` for trajectories given as [(start cell, [(slot, goal), ...])]."""
    states_list, actions_list, modes_list = [], [], []
    for start, legs in plans:
        states, actions, modes = [DOMAIN.encode(start)], [], []
        for slot, goal in legs:
            leg_states, leg_actions = shortest_path(DOMAIN.decode(states[-1]), goal)
            states += leg_states[1:]
            actions += leg_actions
            modes += [slot] * len(leg_actions)
        states_list.append(states)
        actions_list.append(actions)
        modes_list.append(modes)
    trajectories = trajectories_from_lists(states_list, actions_list)
    n, t = trajectories.actions.shape
    modes = np.full((n, t), -1, np.int32)
    features = np.zeros((n, K_MAX), bool)
    for i, m in enumerate(modes_list):
        modes[i, : len(m)] = m
        features[i, np.unique(m)] = True
        features[i, list(extra_features)] = True
    weights = np.zeros((K_MAX, DOMAIN.num_states), np.float32)
    weights[TO_HALLWAY, DOMAIN.encode(HALLWAY)] = 5.0
    weights[TO_CORNER, DOMAIN.encode(CORNER)] = 5.0
    weights[5] = weights[TO_HALLWAY]  # slot 5: a copy of slot 1's skill (for merging)
    result = SegmentationResult(
        config=NPBRSConfig(max_skills=K_MAX), run={}, features=features, modes=modes,
        reward_weights=weights, lengths=np.asarray(trajectories.lengths), frozen=np.zeros(n, bool),
        mass=1.0, alpha=1.0, kappa=10.0, log_joint=0.0, draws={}, proposed=np.zeros((1, 1, 8)),
        accepted=np.zeros((1, 1, 8)), domain={"env": "four-rooms", "params": {"slip": 0.0}},
    )  # fmt: skip
    return result, trajectories


# from every cell of the bottom-right room: to the hallway (10, 6), then to (11, 1)
STARTS = room_cells("bottom-right")
PLANS = [(start, [(TO_HALLWAY, HALLWAY), (TO_CORNER, CORNER)]) for start in STARTS]
