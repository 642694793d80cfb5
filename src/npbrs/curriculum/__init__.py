"""The curriculum (Algorithm 4) and Taylor & Stone's transfer metrics.

Modules: `metrics` (jumpstart, asymptotic performance, total reward, transfer ratio, time
to threshold and the threshold reduction, with bootstrap intervals over seeds); `config`
(`CurriculumConfig` with its blocks, e.g. `NPBRSRun` from `npbrs.runner`, the ``quick``
and ``paper`` presets, task names); `pipeline` (Algorithm 4: `run`); `scoring` (a task's
arms scored against Q-learning, the sensitivity table); `summaries` (what a task's phases
record); `checkpoint` (resumable, verified phase checkpoints); `figures`.

    from npbrs.curriculum import preset, run
    results = run(preset("quick", seeds=5), "out/curriculum", progress=True)
    results["task8_reduction"]["mean"], results["sensitivity"]["cells"]
    preset("quick", **{"npbrs.chains": 2, "learner.q_init": 0.0})  # a block's settings

    from npbrs.executors import make_executor      # the learning arms' seeds in parallel,
    with make_executor("local", workers=2) as ex:  # the same results
        results = run(preset("quick"), "out/curriculum-2", executor=ex)
"""

from npbrs.curriculum import metrics
from npbrs.curriculum.checkpoint import Checkpoints, derive_seed
from npbrs.curriculum.config import (
    DEFAULT_TASKS,
    PRESETS,
    CurriculumConfig,
    preset,
    resolve_task,
)
from npbrs.curriculum.metrics import (
    DEFAULT_NUM_RESAMPLES,
    MetricsConfig,
    asymptotic_performance,
    bootstrap_mean,
    jumpstart,
    smoothed_steps,
    threshold_reduction,
    threshold_steps,
    time_to_threshold,
    total_reward,
    transfer_metrics,
    transfer_ratio,
)
from npbrs.curriculum.pipeline import ARMS, Curriculum, arm_seeds, run
from npbrs.runner import NPBRSRun, seed_chunks

__all__ = [
    "ARMS",
    "Checkpoints",
    "Curriculum",
    "CurriculumConfig",
    "DEFAULT_NUM_RESAMPLES",
    "DEFAULT_TASKS",
    "MetricsConfig",
    "NPBRSRun",
    "PRESETS",
    "arm_seeds",
    "derive_seed",
    "preset",
    "resolve_task",
    "run",
    "seed_chunks",
    "asymptotic_performance",
    "bootstrap_mean",
    "jumpstart",
    "metrics",
    "smoothed_steps",
    "threshold_reduction",
    "threshold_steps",
    "time_to_threshold",
    "total_reward",
    "transfer_metrics",
    "transfer_ratio",
]
