"""Scoring the arms of a curriculum task (`npbrs.curriculum.pipeline`) against Q-learning.

- `CurriculumTask`: a task of the curriculum resolved on the domain, with what its scores
  need (its MDP, its optimal steps, the return of an episode cut off at ``max_steps``);
- `optimal_curves`: the optimal policy's arm, a constant curve at the task's optimal steps;
- `arm_metrics`: the five transfer metrics of an arm (`METRICS`,
  `npbrs.curriculum.metrics.transfer_metrics`);
- `reduction`: 1 - TTT(arm) / TTT(Q-learning) with its bound flag (the ``task8_reduction``);
- `sensitivity_cells`: the rows of the sensitivity table, that reduction and the mean
  times to threshold per q_init x learner cell.

Plain functions of the task, the curves (``{"steps", "returns"}`` [seed, episode]), the
`MetricsConfig` and a bootstrap seed: the pipeline derives every seed from (seed, task
index, name), so a score is the same in an uninterrupted and a resumed run.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from npbrs.curriculum.config import resolve_task
from npbrs.curriculum.metrics import (
    MetricsConfig,
    threshold_reduction,
    threshold_steps,
    time_to_threshold,
    transfer_metrics,
)
from npbrs.envs import make_mdp
from npbrs.envs.tabular import Domain, TabularMDP
from npbrs.errors import InputError
from npbrs.rl import optimal_steps
from npbrs.runner import GridCell

__all__ = [
    "METRICS",
    "CurriculumTask",
    "optimal_curves",
    "arm_metrics",
    "reduction",
    "mean_time_to_threshold",
    "sensitivity_cells",
]

#: The transfer metrics of every arm, in the order of results.json.
METRICS = ("time_to_threshold", "transfer_ratio", "jumpstart", "asymptotic", "total_reward")


@dataclass
class CurriculumTask:
    """A task of the curriculum on its domain: names, its MDP, its optimal steps, ``floor``
    (the return of an episode cut off at ``max_steps``) and its rewards."""

    name: str
    description: str
    start: str
    goal: str
    mdp: TabularMDP
    optimal_steps: float
    floor: float
    goal_reward: float
    step_reward: float

    @classmethod
    def resolve(cls, domain: Domain, name: str, max_steps: int) -> CurriculumTask:
        """The task ``name`` (`npbrs.curriculum.config.resolve_task`) on ``domain``; an
        `InputError` unless its goal can be reached from every start state."""
        task = resolve_task(domain, name, max_steps)
        mdp = make_mdp(domain, task, max_steps)
        steps = optimal_steps(mdp)
        if not np.isfinite(steps):
            raise InputError(f"task {name!r}: the goal cannot be reached from every start state")
        return cls(
            name,
            task.description,
            task.start.describe(),
            task.goal.describe(),
            mdp,
            float(steps),
            float(task.step_reward) * max_steps,
            float(task.goal_reward),
            float(task.step_reward),
        )


def _threshold(task: CurriculumTask, settings: MetricsConfig) -> float:
    return threshold_steps(task.optimal_steps, settings.threshold_factor)


def optimal_curves(task: CurriculumTask, episodes: int) -> dict[str, np.ndarray]:
    """The optimal policy: every episode takes the optimal steps (one deterministic row)."""
    steps = max(1, int(np.ceil(task.optimal_steps - 1e-9)))
    ret = task.goal_reward + task.step_reward * (steps - 1)
    shape = (1, episodes)
    return {
        "steps": np.full(shape, steps, np.int32),
        "returns": np.full(shape, ret, np.float32),
    }


def arm_metrics(
    task: CurriculumTask, curves: dict, baseline: dict, settings: MetricsConfig, seed: int
) -> dict:
    """The `METRICS` of an arm's curves against the baseline's (Q-learning's)."""
    metrics = transfer_metrics(
        (curves["steps"], curves["returns"]),
        (baseline["steps"], baseline["returns"]),
        threshold_steps=_threshold(task, settings),
        floor=task.floor,
        seed=seed,
        first_episodes=settings.first_episodes,
        last_episodes=settings.last_episodes,
        window=settings.window,
        num_resamples=settings.num_resamples,
    )
    return {name: metrics[name] for name in METRICS}


def reduction(
    task: CurriculumTask, curves: dict, baseline: dict, settings: MetricsConfig, seed: int
) -> dict:
    """1 - TTT(arm) / TTT(baseline) (`npbrs.curriculum.metrics.threshold_reduction`)."""
    return threshold_reduction(
        curves["steps"],
        baseline["steps"],
        threshold_steps=_threshold(task, settings),
        seed=seed,
        window=settings.window,
        num_resamples=settings.num_resamples,
    )


def mean_time_to_threshold(task: CurriculumTask, curves: dict, settings: MetricsConfig) -> float:
    """The mean over seeds of an arm's time to threshold (no bootstrap)."""
    per_seed = time_to_threshold(
        curves["steps"],
        threshold_steps=_threshold(task, settings),
        seed=0,
        window=settings.window,
        num_resamples=1,
    )["per_seed"]
    return float(np.mean(per_seed))


def sensitivity_cells(
    task: CurriculumTask,
    q_inits: Sequence[float],
    learners: Sequence[str],
    default: GridCell,
    curves: Mapping[GridCell, dict],
    settings: MetricsConfig,
    seeds: Mapping[GridCell, int],
) -> list[dict]:
    """The sensitivity table's rows, by q_init then learner: the `reduction` of the final
    library's options (``GridCell(q_init, "options", learner)``) against Q-learning at the
    same q_init (``GridCell(q_init, None, "smdp")``), with each ``seeds[cell]``, and both
    arms' mean times to threshold. ``default``: the run's own cell; ``curves``: every
    cell's, without options cells when the final library is empty."""
    cells = []
    for q_init in q_inits:
        baseline = curves[GridCell(q_init, None, "smdp")]
        for learner in learners:
            key = GridCell(q_init, "options", learner)
            cell = {"q_init": q_init, "learner": learner, "default": key == default}
            if key not in curves:
                cells.append({**cell, "reduction": None, "note": "the final library is empty"})
                continue
            arm = curves[key]
            result = reduction(task, arm, baseline, settings, seeds[key])
            cells.append(
                {
                    **cell,
                    "reduction": {k: result[k] for k in ("mean", "ci95", "bound")},
                    "q_learning_all_reached": result["baseline_all_reached"],
                    "options_all_reached": result["arm_all_reached"],
                    "ttt_q_learning_mean": mean_time_to_threshold(task, baseline, settings),
                    "ttt_options_mean": mean_time_to_threshold(task, arm, settings),
                }
            )
    return cells
