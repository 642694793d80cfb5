"""The small MDP of the sampler tests: a ring of states, actions left / stay / right."""

import numpy as np

from npbrs.envs import TabularMDP


def ring_mdp(num_states: int = 3, max_steps: int = 10) -> TabularMDP:
    """Deterministic ring, no terminal state, uniform start."""
    next_states = np.zeros((num_states, 3, 1), np.int32)
    for s in range(num_states):
        next_states[s, :, 0] = [(s - 1) % num_states, s, (s + 1) % num_states]
    return TabularMDP.create(
        next_states,
        np.ones((num_states, 3, 1)),
        0.0,
        np.zeros(num_states, bool),
        np.ones(num_states) / num_states,
        max_steps=max_steps,
    )
