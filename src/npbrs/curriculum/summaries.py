"""What a curriculum run records of a task's phases (`npbrs.curriculum.pipeline`).

The JSON summaries that each phase's checkpoint keeps and results.json reports per task:

- `demonstrations_summary`: the teacher's rollouts and the demonstrations kept of them;
- `segmentation_summary`: the NPBRS run on them (its skills, chains and convergence), and
  `unconverged_message`, the line a run prints when that run did not converge;
- `describe_library`: the option library after the task, one record per option.
"""

from __future__ import annotations

import numpy as np

from npbrs.bphmm.segment import SegmentationResult
from npbrs.rl.trajectories import Trajectories
from npbrs.runner import Rollouts
from npbrs.skills import OptionLibrary

__all__ = [
    "demonstrations_summary",
    "segmentation_summary",
    "unconverged_message",
    "describe_library",
]


def demonstrations_summary(rollouts: Rollouts, demos: Trajectories, optimal_steps: float) -> dict:
    """The demonstrations kept (``demos``, the first rollouts to reach the goal) of the
    teacher's ``rollouts``: how many, their mean length, how many are optimal (at most
    ``optimal_steps``) and how many distinct state paths they take."""
    lengths = np.asarray(demos.lengths)
    return {
        "demonstrations": int(demos.num_trajectories),
        "rollouts": int(rollouts.reached.size),
        "rollouts_reaching_goal": int(rollouts.reached.sum()),
        "mean_demonstration_length": round(float(lengths.mean()), 4),
        "optimal_demonstrations": int((lengths <= optimal_steps + 1e-9).sum()),
        "distinct_paths": len(
            {tuple(np.asarray(demos.states)[i, : n + 1]) for i, n in enumerate(lengths)}
        ),
    }


def segmentation_summary(result: SegmentationResult, num_new: int) -> dict:
    """An NPBRS run whose last ``num_new`` trajectories are the task's demonstrations: its
    chosen state's skills and segments, the chains and sweeps, the convergence diagnostics
    and the posterior of K+, and its timings."""
    run = result.run
    new = range(result.modes.shape[0] - num_new, result.modes.shape[0])
    k_plus = np.asarray(result.draws["num_skills"]).ravel()
    return {
        "num_skills": result.num_skills,
        "active_skills": [int(k) for k in result.active_skills],
        "max_skills": int(result.config.max_skills),
        "log_joint": float(result.log_joint),
        "mean_segments_per_new_trajectory": round(
            float(np.mean([len(result.segments(i)) for i in new])), 4
        ),
        "births_blocked": int(run.get("births_blocked", 0)),
        "chains": int(run["num_chains"]),
        "warmup": int(run["num_warmup"]),
        "samples": int(run["num_samples"]),
        **{
            name: run.get(name)
            for name in ("rhat_log_joint", "rhat_num_skills", "ess_log_joint", "ess_num_skills")
        },
        "num_skills_posterior": {
            str(k): int(n) for k, n in zip(*np.unique(k_plus, return_counts=True), strict=True)
        },
        "converged": bool(run["converged"]),
        "until_rhat": run.get("until_rhat"),
        "chosen": run["chosen"],
        "compile_seconds": run["compile_seconds"],
        "seconds": run["wall_seconds"],
    }


def _number(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def unconverged_message(summary: dict) -> str | None:
    """The diagnostics of a `segmentation_summary` that did not converge, else ``None``."""
    if summary.get("converged", True):
        return None
    return (
        f"NPBRS did NOT converge: R-hat log joint {_number(summary['rhat_log_joint'])}, "
        f"K+ {_number(summary['rhat_num_skills'])}; ESS "
        f"{_number(summary['ess_log_joint'], 0)}, {_number(summary['ess_num_skills'], 0)}"
    )


def describe_library(library: OptionLibrary) -> list[dict]:
    """Per option: name, initiation-set size, the tasks and number of its segments."""
    return [
        {
            "name": library.names[k],
            "initiation_size": int(np.asarray(library.options.initiation[k]).sum()),
            "tasks": record.get("tasks"),
            "num_segments": record.get("num_segments"),
        }
        for k, record in enumerate(library.provenance)
    ]
