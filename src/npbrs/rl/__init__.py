"""Tabular RL: planning (exact and soft), Q-learning and SMDP Q-learning over options,
rollouts."""

from npbrs.rl.hallway import hallway_options
from npbrs.rl.learning import (
    LearnerConfig,
    LearningCurves,
    availability_table,
    epsilon_greedy,
    initial_q,
    rollout,
    smdp_target,
    train,
    train_seeds,
)
from npbrs.rl.options import Options, check_options, concat_options, no_options
from npbrs.rl.planning import (
    PlanningResult,
    optimal_steps,
    q_backup,
    steps_to_goal,
    value_iteration,
)
from npbrs.rl.soft import (
    SoftValues,
    SoftVIConfig,
    expected_arrival_counts,
    log_policies,
    log_policies_and_values,
    soft_value_iteration,
)
from npbrs.rl.trajectories import Trajectories, concatenate_trajectories, trajectories_from_lists

__all__ = [
    "LearnerConfig",
    "LearningCurves",
    "Options",
    "PlanningResult",
    "SoftVIConfig",
    "SoftValues",
    "Trajectories",
    "availability_table",
    "check_options",
    "concat_options",
    "epsilon_greedy",
    "expected_arrival_counts",
    "hallway_options",
    "initial_q",
    "log_policies",
    "log_policies_and_values",
    "no_options",
    "optimal_steps",
    "q_backup",
    "rollout",
    "smdp_target",
    "soft_value_iteration",
    "steps_to_goal",
    "train",
    "train_seeds",
    "concatenate_trajectories",
    "trajectories_from_lists",
    "value_iteration",
]
