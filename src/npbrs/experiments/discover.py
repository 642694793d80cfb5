"""Experiment 4.4: option discovery in four-rooms (dissertation §4.4, Fig. 4.9, 4.10).

Two tasks share the start, the bottom-right corner (11, 11): task 1 goes to the bottom-left
corner (11, 1), task 2 to the top-right corner (1, 11) (-1 per step, +1 on entering the
goal). For each task in turn:

1. **learn** it with Q-learning (``demonstrations.teacher_episodes`` episodes, the learner
   settings below);
2. **demonstrate**: ``demonstrations.demos`` episodes of the learned greedy policy (1000 in
   the dissertation). Q-values equal to ``demonstrations.demo_tie_decimals`` decimals count
   as ties, broken
   uniformly at random, so that where several moves are optimal the demonstrations show
   them all, as the optimal policy with random tie-breaking would (Q-learning brings
   equally good actions to equal values only up to its last updates);
3. **segment** with NPBRS (`npbrs.bphmm.segment.segment`, the ``npbrs`` settings): task 1's
   demonstrations alone, then task 2's in iterative mode (``previous=`` the task-1 result,
   whose trajectories keep their segments);
4. **options** from the skills (`npbrs.skills.build_options`): one-class SVMs on the
   segments' start and end states (nu, gamma of Cockcroft et al. 2020), the policy greedy
   in each skill's soft Q.

The library after task 2 (and the one after task 1) is then used by SMDP Q-learning on
both tasks and compared with Q-learning over primitives (``seeds`` seeds, gamma 0.9,
alpha 0.125, epsilon 0.1 as in experiment 4.3; an option runs at most
``max_option_steps`` steps). The reported number is the mean number of steps of the first
``metrics.first_episodes`` episodes (the jumpstart).

The defaults are a small run of fixed length (2 chains of 40 warmup + 40 kept sweeps); the
dissertation's scale is 1000 demonstrations with as many NPBRS sweeps as convergence needs
(e.g. 4 chains of 100 warmup + 200 kept sweeps, or ``npbrs.until_rhat=1.05``;
`npbrs diagnose DIR/segmentation` shows R-hat and ESS).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from npbrs.bphmm.segment import SegmentationResult, SegmentProblem, segment
from npbrs.curriculum.metrics import MetricsConfig
from npbrs.demos import Demonstrations, save_demonstrations
from npbrs.envs import (
    CORNERS,
    HALLWAYS,
    StateSet,
    Task,
    free_running_mdp,
    make_four_rooms,
    make_mdp,
)
from npbrs.envs.features import reward_features
from npbrs.envs.tabular import Domain, TabularMDP
from npbrs.errors import InputError
from npbrs.folders import output_folder
from npbrs.io import atomic_savefig, atomic_write_json, run_metadata, say
from npbrs.limits import MAX_DEMOS, MAX_SEEDS, MAX_STEPS, SEED_MAX, check_seeds
from npbrs.rl import LearnerConfig, optimal_steps
from npbrs.rl.trajectories import Trajectories, concatenate_trajectories
from npbrs.runner import (
    Arm,
    DemonstrationSettings,
    NPBRSRun,
    Stages,
    demonstrate,
    jumpstart_summary,
    learn_arms,
    teach,
)
from npbrs.settings import Validated, setting
from npbrs.skills import (
    OptionBuild,
    OptionLibrary,
    OptionsConfig,
    build_options,
    describe_inputs,
    initiation_starts,
    option_outcomes,
    svm_inputs,
)

__all__ = ["Config", "RENAMED_KEYS", "TASKS", "run", "describe_options", "termination_cells"]

#: The two tasks of §4.4: (start corner, goal corner).
TASKS = {"task 1": ("bottom-right", "bottom-left"), "task 2": ("bottom-right", "top-right")}
HALLWAY_CELLS = {tuple(cell) for cell in HALLWAYS.values()}


#: The keys of the older, flat `Config` that are named otherwise now (those moved into a
#: block under their own name are found without it): old key -> key now, for the hint of
#: ``--set`` (`npbrs.commands.arguments.apply_set`).
RENAMED_KEYS = {"learn_episodes": "demonstrations.teacher_episodes"}


@dataclass(frozen=True)
class Config(Validated):
    """Settings of experiment 4.4 (defaults: a small run; see the module docstring).

    Attributes:
        seeds: learner seeds of the SMDP-Q / Q-learning comparison (10).
        seed: root seed: the demonstrator's Q-learning and demonstrations, NPBRS (seed for
            task 1, seed + 1 for task 2), and the first comparison seed.
        demonstrations: the teacher and its demonstrations of each task
            (`npbrs.runner.DemonstrationSettings`): ``demos`` per task (20; 1000 in the
            dissertation), ``teacher_episodes`` Q-learning episodes that learn each task
            before it is demonstrated (1000), and ``demo_tie_decimals`` (4): Q-values equal
            to this many decimals are ties in the demonstrations (``None``: exact ties
            only).
        npbrs: both NPBRS runs (`npbrs.runner.NPBRSRun`): here 2 chains of exactly 40
            warmup + 40 kept sweeps (``until_rhat`` None; a number runs until converged, up
            to ``max_sweeps``), K_max 10, one-hot ``states`` reward features;
            ``iterative_start`` is task 2's.
        metrics: the jumpstart's episodes, ``metrics.first_episodes`` (10;
            `npbrs.curriculum.metrics.MetricsConfig`, whose other settings are those of the
            curriculum's and taxi's transfer metrics, not used here).
        max_steps: episode cap.
        learner: the tabular learners of the comparison (experiment 4.3's, 50 episodes
            each); the teacher's are the same but for ``demonstrations.teacher_episodes``.
        options: how skills become options (`npbrs.skills.OptionsConfig`).
        figure_trajectories: trajectories per task drawn in the segmentation figure.
    """

    seeds: int = setting(10, low=1, high=MAX_SEEDS)
    seed: int = setting(0, low=0, high=SEED_MAX)
    demonstrations: DemonstrationSettings = field(
        default_factory=lambda: DemonstrationSettings(
            teacher_episodes=1000, demos=20, demo_tie_decimals=4
        )
    )
    npbrs: NPBRSRun = field(
        default_factory=lambda: NPBRSRun(
            chains=2, warmup=40, samples=40, max_skills=10, until_rhat=None
        )
    )
    metrics: MetricsConfig = field(default_factory=lambda: MetricsConfig(first_episodes=10))
    max_steps: int = setting(1000, low=1, high=MAX_STEPS)
    learner: LearnerConfig = field(default_factory=lambda: LearnerConfig(episodes=50))
    options: OptionsConfig = field(default_factory=OptionsConfig)
    figure_trajectories: int = setting(2, low=0, high=MAX_DEMOS)

    def check(self) -> None:
        check_seeds(max(self.seeds, 2), self.seed)  # task 2's NPBRS runs with seed + 1
        self.metrics.check_episodes(self.learner.episodes, ("first_episodes",))


def task_mdp(domain: Domain, name: str, max_steps: int) -> TabularMDP:
    start, goal = TASKS[name]
    return make_mdp(
        domain,
        Task(name, StateSet(start), StateSet(goal), f"{start} -> {goal}", max_steps=max_steps),
    )


def termination_cells(
    domain: Domain,
    termination: ArrayLike,
    threshold: float = 0.5,
) -> list[list[int]]:
    """[row, col] of the cells where some state has beta >= threshold (``termination``
    float[S]), in state order."""
    cells: list[list[int]] = []
    for s in np.flatnonzero(np.asarray(termination) >= threshold):
        cell = [int(v) for v in domain.positions[s]]
        if cell not in cells:
            cells.append(cell)
    return cells


def describe_options(library: OptionLibrary, domain: Domain, max_option_steps: int) -> list:
    """Per option: initiation size, mean duration, termination cells and where it stops.

    ``mean_duration`` is the exact expected number of primitive steps when the option is
    called from a uniformly random state of its initiation set (on the domain's dynamics
    without terminal states, capped at ``max_option_steps``); ``stops_in`` lists the cells
    where it then stops with probability at least 0.05.
    """
    if not library.num_options:
        return []
    outcomes = option_outcomes(
        library.options,
        free_running_mdp(domain),
        max_option_steps,
        initiation_starts(library.options),
    )
    records = []
    for k, record in enumerate(library.provenance):
        initiation = np.asarray(library.options.initiation[k])
        cells = termination_cells(domain, library.options.termination[k])
        stop = outcomes.end[k, 0]
        stops_in = [
            {"cell": [int(v) for v in domain.positions[s]], "probability": round(float(stop[s]), 4)}
            for s in np.argsort(-stop)
            if stop[s] >= 0.05
        ]
        records.append(
            {
                "index": k,
                "name": library.names[k],
                "provenance": record,
                "initiation_size": int(initiation.sum()),
                "initiation_cells": [
                    [int(v) for v in domain.positions[s]] for s in np.flatnonzero(initiation)
                ],
                "mean_duration": round(float(outcomes.duration[k, 0]), 4),
                "termination_cells": cells,
                "terminates_in_hallway": any(tuple(c) in HALLWAY_CELLS for c in cells),
                "stops_in": stops_in,
            }
        )
    return records


def _demonstrate(domain: Domain, name: str, index: int, config: Config) -> tuple:
    """Learn a task with Q-learning and roll out its greedy policy
    ``config.demonstrations.demos`` times."""
    settings = config.demonstrations
    mdp = task_mdp(domain, name, config.max_steps)
    teacher = teach(mdp, replace(config.learner, episodes=settings.teacher_episodes), config.seed)
    key = jax.random.fold_in(jax.random.key(config.seed), index)
    rollouts = demonstrate(
        teacher, mdp, settings.demos, key, tie_decimals=settings.demo_tie_decimals
    )
    demos, reached = rollouts
    if not reached.all():
        raise InputError(
            f"{name}: after {settings.teacher_episodes} Q-learning episodes the greedy policy "
            f"does not reach the goal ({int((~reached).sum())} of {settings.demos} "
            "demonstrations ran out of steps); raise --learn-episodes "
            "(demonstrations.teacher_episodes)"
        )
    lengths = np.asarray(demos.lengths)
    summary = {
        "optimal_steps": optimal_steps(mdp),
        "demonstrations": int(settings.demos),
        "mean_demonstration_length": round(float(lengths.mean()), 4),
        "distinct_paths": len(
            {tuple(np.asarray(demos.states)[i, : n + 1]) for i, n in enumerate(lengths)}
        ),
        "teacher_last_10_episode_steps": np.asarray(teacher.steps[0, -10:]).tolist(),
    }
    return mdp, demos, summary


def _segmentation_summary(result: SegmentationResult, first_new: int) -> dict:
    segments = [len(result.segments(i)) for i in range(first_new, result.modes.shape[0])]
    return {
        "num_skills": result.num_skills,
        "active_skills": [int(k) for k in result.active_skills],
        "log_joint": result.log_joint,
        "mean_segments_per_new_trajectory": round(float(np.mean(segments)), 4),
        "births_blocked": int(result.run.get("births_blocked", 0)),
        "sampling_seconds": result.run.get("wall_seconds"),
    }


def _build(result, trajectories, tasks, skills_mdp, domain, features, inputs, description, config):
    return build_options(
        result,
        trajectories,
        skills_mdp,
        features,
        inputs,
        config.options,
        trajectory_tasks=tasks,
        domain=description,
        inputs_description=describe_inputs(domain),
        max_option_steps=config.learner.max_option_steps,
    )


def _compare(mdp: TabularMDP, arms: dict, config: Config, seeds: list[int]) -> dict:
    """Each library's (``None``: primitives') jumpstart on ``mdp`` (`npbrs.runner`)."""
    learner = config.learner
    curves = learn_arms(
        {
            arm: Arm(None if library is None else library.options, learner)
            for arm, library in arms.items()
        },
        mdp,
        seeds,
    )
    return {
        arm: jumpstart_summary(
            curves[arm],
            config.metrics.first_episodes,
            num_options=0 if library is None else library.num_options,
        )
        for arm, library in arms.items()
    }


def run(config: Config, out_dir: str | os.PathLike, progress: bool = False) -> dict:
    """Run experiment 4.4, write figures, the libraries and ``results.json``; return results."""
    with output_folder(out_dir, command="discover") as out:
        return _run(config, out, progress)


def _run(config: Config, out: Path, progress: bool = False) -> dict:
    started = time.perf_counter()
    domain = make_four_rooms()
    description = {"env": domain.name, "params": dict(domain.params)}
    skills_mdp = free_running_mdp(domain)
    inputs = svm_inputs(domain)
    features = jnp.asarray(reward_features(domain, config.npbrs.reward_features))
    npbrs, demos_per_task = config.npbrs, config.demonstrations.demos
    names = list(TASKS)

    def build(result, trajectories, tasks):
        return _build(
            result, trajectories, tasks, skills_mdp, domain, features, inputs, description, config
        )

    stages = Stages()

    mdps, demos, teacher = {}, {}, {}
    for index, name in enumerate(names):
        say(
            progress,
            f"{name}: Q-learning ({config.demonstrations.teacher_episodes} episodes) and "
            f"{demos_per_task} demonstrations",
        )
        mdps[name], demos[name], teacher[name] = _demonstrate(domain, name, index, config)
    stages.lap("learn_and_demonstrate")

    say(progress, "task 1: NPBRS")
    first = segment(
        SegmentProblem(demos["task 1"], skills_mdp, features, domain=description),
        npbrs.model(),
        npbrs.settings(config.seed, progress_bar=progress),
    )
    tasks_first = ["task 1"] * demos_per_task
    build_first = build(first, demos["task 1"], tasks_first)
    stages.lap("npbrs_task_1_and_options")
    say(progress, "task 2: NPBRS, iterative (task 1's segments kept)")
    second = segment(
        SegmentProblem(
            demos["task 2"],
            skills_mdp,
            features,
            domain=description,
            previous_trajectories=demos["task 1"],
        ),
        run=npbrs.settings(config.seed + 1, progress_bar=progress),
        previous=first,
    )
    both = concatenate_trajectories([demos["task 1"], demos["task 2"]])
    tasks_both = tasks_first + ["task 2"] * demos_per_task
    build_second = build(second, both, tasks_both)
    stages.lap("npbrs_task_2_and_options")

    say(progress, f"SMDP Q-learning with the options vs Q-learning ({config.seeds} seeds)")
    seeds = [config.seed + i for i in range(config.seeds)]
    library = build_second.library
    evaluation = {}
    for name in names:
        arms = {"primitives": None, "options": library}
        if name == "task 2":
            arms["options_after_task_1"] = build_first.library
        evaluation[name] = _compare(mdps[name], arms, config, seeds)
    stages.lap("comparison")

    say(progress, "writing figures and files")
    library.save(out / "library")
    build_first.library.save(out / "library_after_task_1")
    _save_segmentation(out / "segmentation", second, both, description)
    options = describe_options(library, domain, config.learner.max_option_steps)
    options_first = describe_options(build_first.library, domain, config.learner.max_option_steps)
    _figures(out, domain, second, both, config, build_first, build_second, evaluation)
    stages.lap("files_and_figures")

    results: dict = {
        "tasks": {},
        "segmentation": {
            "task 1": _segmentation_summary(first, 0),
            "task 2": _segmentation_summary(second, demos_per_task),
        },
        "options": options,
        "skipped_skills": build_second.skipped,
        "merged_options": build_second.merged,
        "options_after_task_1": options_first,
        "library": "library",
        "library_after_task_1": "library_after_task_1",
    }
    for name in names:
        start, goal = TASKS[name]
        results["tasks"][name] = {
            "start": list(CORNERS[start]),
            "goal": list(CORNERS[goal]),
            **teacher[name],
            **evaluation[name],
        }
    task_2 = evaluation["task 2"]
    results["summary"] = {
        "num_options": library.num_options,
        "any_option_terminates_in_hallway": any(o["terminates_in_hallway"] for o in options),
        "task_2_options_beat_primitives": (
            task_2["options"]["mean_steps_first_episodes"]
            < task_2["primitives"]["mean_steps_first_episodes"]
        ),
        "first_episodes": config.metrics.first_episodes,
        **{
            f"{name}_mean_steps_first_episodes": {
                arm: evaluation[name][arm]["mean_steps_first_episodes"] for arm in evaluation[name]
            }
            for name in names
        },
    }
    results = {
        **run_metadata(config, config.seed, time.perf_counter() - started),
        "stage_seconds": stages.seconds,
        "seeds": seeds,
        **results,
    }
    atomic_write_json(out / "results.json", results)
    return results


def _save_segmentation(
    directory: Path, result: SegmentationResult, trajectories: Trajectories, description: dict
) -> None:
    """The task-2 segmentation (both tasks' trajectories), so a later run can continue it."""
    result.save(directory)
    save_demonstrations(
        directory / "demonstrations.npz",
        Demonstrations(description["env"], description["params"], trajectories),
    )


def _figures(
    out: Path,
    domain: Domain,
    segmentation,
    trajectories,
    config: Config,
    build_first: OptionBuild,
    build_second: OptionBuild,
    evaluation: dict,
) -> None:
    from npbrs.plotting import plot_curves, plt
    from npbrs.skills.figures import plot_library, plot_segmented_trajectories

    demos = config.demonstrations.demos
    shown = min(config.figure_trajectories, demos)
    indices = list(range(shown)) + [demos + i for i in range(shown)]
    if indices:
        titles = [f"task 1, demonstration {i}" for i in range(shown)] + [
            f"task 2, demonstration {i}" for i in range(shown)
        ]
        plot_segmented_trajectories(
            domain,
            segmentation,
            trajectories,
            indices,
            out / "fig4_9_segmented_trajectories.png",
            titles,
            columns=max(shown, 1),
        )
    plot_library(
        build_second.library,
        domain,
        out / "fig4_10_options_after_task_2.png",
        config.learner.max_option_steps,
        title="options after task 2",
    )
    plot_library(
        build_first.library,
        domain,
        out / "options_after_task_1.png",
        config.learner.max_option_steps,
        title="options after task 1",
    )
    fig, axes = plt.subplots(1, len(evaluation), figsize=(5.5 * len(evaluation), 4))
    for ax, (name, arms) in zip(np.atleast_1d(axes), evaluation.items(), strict=True):
        plot_curves(
            ax,
            {arm: np.asarray(v["steps_per_episode"], float) for arm, v in arms.items()},
            "steps per episode",
            log=True,
        )
        start, goal = TASKS[name]
        ax.set_title(f"{name}: {start} -> {goal}")
    fig.tight_layout()
    atomic_savefig(fig, out / "steps_per_episode.png", dpi=110)
    plt.close(fig)
