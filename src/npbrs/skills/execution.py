"""What an option does when it is called: exact outcomes by propagating state distributions.

Call-and-return on an MDP: from a start state the option acts ``policy[k, s]``, the world
moves (``next_states`` / ``next_probs``), and on entering s' the option stops with
probability ``termination[k, s']``, always on a terminal s', and always after
``max_steps`` steps (the learners' ``max_option_steps``). Propagating the distribution of
the running option's state step by step gives, exactly and without sampling,

    duration[k, m] = E[steps until the option stops | start m],
    end[k, m, s']  = P(the option stops in s' | start m),
    visits[k, m, s] = E[number of steps the option acts in s | start m].

A start m is a distribution over states (one-hot for a single start state, uniform over the
initiation set for "a random state where the option may be called").
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy import sparse

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.rl.options import Options

__all__ = [
    "OptionOutcomes",
    "option_outcomes",
    "initiation_starts",
    "state_starts",
]


class OptionOutcomes(NamedTuple):
    """duration: float[K, M]; end: float[K, M, S]; visits: float[K, M, S]."""

    duration: np.ndarray
    end: np.ndarray
    visits: np.ndarray


def initiation_starts(options: Options) -> np.ndarray:
    """float[K, 1, S]: for each option, the uniform distribution over its initiation set."""
    initiation = np.asarray(options.initiation, np.float64)
    size = np.maximum(initiation.sum(axis=1, keepdims=True), 1.0)
    return (initiation / size)[:, None, :]


def state_starts(states: ArrayLike, num_states: int) -> np.ndarray:
    """float[M, S]: one-hot start distributions of the given state indices int[M]."""
    states = np.asarray(states, np.int64).reshape(-1)
    if states.size and (states.min() < 0 or states.max() >= num_states):
        raise InputError(f"start states must lie in [0, {num_states})")
    return np.eye(num_states)[states]


def _transition_matrix(mdp_next, mdp_probs, policy) -> sparse.csr_matrix:
    num_states = mdp_next.shape[0]
    rows = np.arange(num_states)
    successors = mdp_next[rows, policy]  # [S, B]
    probs = mdp_probs[rows, policy]
    return sparse.csr_matrix(
        (probs.ravel(), (np.repeat(rows, successors.shape[1]), successors.ravel())),
        shape=(num_states, num_states),
    )


def option_outcomes(
    options: Options, mdp: TabularMDP, max_steps: int, starts: ArrayLike
) -> OptionOutcomes:
    """Exact duration, stopping-state distribution and visits of each option.

    Args:
        options: K options on the MDP's S states.
        mdp: the dynamics and terminal set (rewards unused).
        max_steps: the option stops after at most this many primitive steps.
        starts: float[M, S] start distributions shared by all options, or float[K, M, S].
    """
    max_steps = int(max_steps)
    if max_steps < 1:
        raise InputError(f"max_steps must be positive, got {max_steps}")
    initiation = np.asarray(options.initiation)
    policy = np.asarray(options.policy, np.int64)
    beta = np.asarray(options.termination, np.float64)
    num_options, num_states = initiation.shape
    if num_states != mdp.num_states:
        raise InputError(f"options cover {num_states} states, the MDP has {mdp.num_states}")
    starts = np.asarray(starts, np.float64)
    if starts.ndim == 2:
        starts = np.broadcast_to(starts, (num_options, *starts.shape))
    if starts.ndim != 3 or starts.shape[0] != num_options or starts.shape[2] != num_states:
        raise InputError(
            f"starts must have shape (M, {num_states}) or "
            f"({num_options}, M, {num_states}), got {starts.shape}"
        )
    next_states = np.asarray(mdp.next_states)
    next_probs = np.asarray(mdp.next_probs, np.float64)
    terminal = np.asarray(mdp.terminal, bool)
    num_starts = starts.shape[1]
    duration = np.zeros((num_options, num_starts))
    end = np.zeros((num_options, num_starts, num_states))
    visits = np.zeros((num_options, num_starts, num_states))
    for k in range(num_options):
        transition_t = _transition_matrix(next_states, next_probs, policy[k]).T.tocsr()
        stop = np.where(terminal, 1.0, beta[k])
        running = starts[k].T.copy()  # [S, M]
        # Starting in a terminal state: the option cannot act.
        end[k] += (running * terminal[:, None]).T
        running[terminal] = 0.0
        for step in range(1, max_steps + 1):
            if not running.any() or running.sum() < 1e-15:
                break
            visits[k] += running.T
            arrived = transition_t @ running  # [S, M]
            stopping = arrived if step == max_steps else arrived * stop[:, None]
            end[k] += stopping.T
            duration[k] += step * stopping.sum(axis=0)
            running = arrived - stopping
    return OptionOutcomes(duration, end, visits)
