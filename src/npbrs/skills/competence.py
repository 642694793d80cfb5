"""Where an option can be called: the states from which it reaches its termination region.

An initiation set fitted on demonstrated start states (Cockcroft et al. 2020) holds only
where the demonstrator happened to start, usually one cell. The skill's policy is defined
on every state, though, and the skills' MDP is known (MaxEnt IRL needs it), so whether
calling the option in s works can be computed exactly: the **success probability**

    p_k(s) = P(option k, called in s, stops inside its termination region
               {s' : beta_k(s') >= 1/2} within max_steps primitive steps)

from the exact outcome distribution of `npbrs.skills.execution.option_outcomes` (stopping
by the beta coin outside that region, or by the step cap, is a failure). This is the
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
from npbrs.skills.execution import option_outcomes

__all__ = ["TERMINATION_REGION", "success_probability", "extend_initiation"]

#: beta at or above which a state is in an option's termination region.
TERMINATION_REGION = 0.5


def success_probability(options: Options, mdp: TabularMDP, max_steps: int) -> np.ndarray:
    """float[K, S]: p_k(s), the probability that option k called in s stops inside its
    termination region within ``max_steps`` steps (see the module docstring)."""
    num_states = mdp.num_states
    outcomes = option_outcomes(options, mdp, max_steps, np.eye(num_states))
    inside = np.asarray(options.termination) >= TERMINATION_REGION  # [K, S]
    return np.einsum("kms,ks->km", outcomes.end, inside.astype(np.float64))


def extend_initiation(options: Options, mdp: TabularMDP, max_steps: int,
                      min_probability: float) -> Options:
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
    return Options(initiation | (competent & outside), np.asarray(options.policy),
                   np.asarray(options.termination))
