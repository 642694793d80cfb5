"""Where an option can be called: the states from which it reaches its termination region.

An initiation set fitted on demonstrated start states (Cockcroft et al. 2020) holds only
where the demonstrator happened to start, usually one cell. The skill's policy is defined
on every state, though, and the skills' MDP is known (MaxEnt IRL needs it), so whether
calling the option in s works can be computed exactly: the **success probability**

    p_k(s) = P(option k, called in s, stops inside its termination region
               {s' : beta_k(s') >= 1/2} within max_steps primitive steps)

computed exactly by a backward recursion under the call-and-return rules of
`npbrs.skills.execution` (stopping by the beta coin outside that region, or by the step
cap outside it, is a failure). This is the
"domain of competence" of skill chaining (Konidaris & Barto 2009), which learns the
initiation set as the states from which the option succeeds; here it is computed rather
than learned. `extend_initiation` adds to each initiation set every state with
p_k(s) >= ``min_probability`` that is not itself in the termination region (calling an
option where it would stop is no use).
"""

from __future__ import annotations

import numpy as np

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.rl.options import Options

__all__ = ["TERMINATION_REGION", "success_probability", "extend_initiation"]

#: beta at or above which a state is in an option's termination region.
TERMINATION_REGION = 0.5


def success_probability(options: Options, mdp: TabularMDP, max_steps: int) -> np.ndarray:
    """float[K, S]: p_k(s), the probability that option k called in s stops inside its
    termination region within ``max_steps`` steps (see the module docstring).

    Backward recursion over the steps left, with the call-and-return rules of
    `npbrs.skills.execution` (stop on entering s' with probability beta(s'), always on a
    terminal s', always after ``max_steps``):

        v_1(s) = E[inside(s')],   v_h(s) = E[stop(s') inside(s') + (1 - stop(s')) v_{h-1}(s')]

    with s' ~ P(. | s, pi_k(s)); p_k = v_max_steps. O(K S B max_steps), no S x S arrays.
    """
    max_steps = int(max_steps)
    if max_steps < 1:
        raise InputError(f"max_steps must be positive, got {max_steps}")
    policy = np.asarray(options.policy, np.int64)  # [K, S]
    beta = np.asarray(options.termination, np.float64)
    num_options, num_states = policy.shape
    if num_states != mdp.num_states:
        raise InputError(f"options cover {num_states} states, the MDP has {mdp.num_states}")
    rows = np.arange(num_states)[None, :]
    successors = np.asarray(mdp.next_states)[rows, policy]  # [K, S, B]
    probs = np.asarray(mdp.next_probs, np.float64)[rows, policy]
    stop = np.where(np.asarray(mdp.terminal, bool)[None, :], 1.0, beta)  # [K, S]
    inside = (beta >= TERMINATION_REGION).astype(np.float64)
    options_axis = np.arange(num_options)[:, None, None]
    success = np.sum(probs * inside[options_axis, successors], axis=2)
    stop_next, inside_next = stop[options_axis, successors], inside[options_axis, successors]
    for _ in range(max_steps - 1):
        carry_on = (1.0 - stop_next) * success[options_axis, successors]
        success = np.sum(probs * (stop_next * inside_next + carry_on), axis=2)
    # Called in a terminal state the option cannot act: it "stops" where it is.
    return np.where(np.asarray(mdp.terminal, bool)[None, :], inside, success)


def extend_initiation(
    options: Options, mdp: TabularMDP, max_steps: int, min_probability: float
) -> Options:
    """The options with every state where p_k(s) >= ``min_probability`` (outside the
    termination region) added to initiation set k; policies and terminations unchanged."""
    min_probability = float(min_probability)
    if not 0.0 < min_probability <= 1.0:
        raise InputError(f"min_probability must lie in (0, 1], got {min_probability}")
    initiation = np.asarray(options.initiation, bool)
    if initiation.shape[0] == 0:
        return options
    success = success_probability(options, mdp, max_steps)
    # Tolerance: a success probability of exactly 1 comes out as 1 - 1e-16 or so.
    competent = success >= min_probability - 1e-9
    outside = np.asarray(options.termination) < TERMINATION_REGION
    return Options(
        initiation | (competent & outside),
        np.asarray(options.policy),
        np.asarray(options.termination),
    )
