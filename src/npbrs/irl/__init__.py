"""Inverse RL: causal MaxEnt IRL for batches of rewards (the NPBRS emission's rewards) and
Linear IRL; the soft planning MaxEnt inverts is `npbrs.rl.soft`.

Both use one reward convention: a state reward R(s) is earned on arriving in s, terminal
states are absorbing with value 0, so value iteration on ``rewards[s, a, b] =
R(next_states[s, a, b])`` plans with a recovered reward.
"""

from npbrs.irl.counts import combine_demonstrations, state_action_counts
from npbrs.irl.linear import (
    LinearIRLConfig,
    LinearIRLResult,
    dense_transitions,
    l1_penalty_threshold,
    linear_irl,
)
from npbrs.irl.maxent import (
    MaxEntConfig,
    MaxEntResult,
    feature_expectations,
    learning_rate,
    log_likelihood,
    log_likelihood_and_gradient,
    maxent_irl,
    maxent_irl_from_counts,
)

__all__ = [
    "LinearIRLConfig",
    "LinearIRLResult",
    "MaxEntConfig",
    "MaxEntResult",
    "combine_demonstrations",
    "dense_transitions",
    "feature_expectations",
    "l1_penalty_threshold",
    "learning_rate",
    "linear_irl",
    "log_likelihood",
    "log_likelihood_and_gradient",
    "maxent_irl",
    "maxent_irl_from_counts",
    "state_action_counts",
]
