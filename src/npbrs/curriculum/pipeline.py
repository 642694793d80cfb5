"""Algorithm 4: progressively building a library of options along a curriculum of tasks.

For each task tau_i of the curriculum, in order (dissertation ch. 3, §4.5, App. C;
docs/design.md §9):

1. ``q_learning``: Q-learning over primitive actions (the red arm; no transfer);
2. ``options_before``: the option learner with the library built on tau_1..tau_{i-1} (blue;
   none for the first task, nor while that library is empty);
3. ``demos``: a teacher learns tau_i with Q-learning (``q_init`` 0, the
   ``demonstrations`` block's ``teacher_episodes``) and its greedy policy is rolled out
   ``demos`` times (Q-values equal to ``demo_tie_decimals`` decimals are ties, broken at
   random, as in `npbrs discover`);
   rollouts that do not reach the goal are left out (the teacher may not have learned
   every start state), and fewer than ``demos`` successes in ``2 x demos`` rollouts is an
   error;
4. ``npbrs``: NPBRS (`npbrs.bphmm.segment.segment`) on tau_i's demonstrations in
   iterative mode, ``previous=`` the segmentation after tau_{i-1} (whose trajectories
   keep their segments, whose skills seed the run);
5. ``options``: the library after tau_i, built from the skills of the segmentation of all
   demonstrations so far (`npbrs.skills.build_options`: one-class SVMs, greedy soft-Q
   policies, duplicates merged) -- as `npbrs discover` builds its library after task 2;
6. ``options_after``: the option learner with that library (green);
7. ``optimal``: the optimal policy (gold), a constant curve at the task's optimal steps.

Every learning arm runs ``seeds`` seeds; samples are primitive environment steps, also
inside options. Per task and arm the five transfer metrics of `npbrs.curriculum.metrics`
are reported against the Q-learning arm, each ``{"per_seed", "mean", "ci95"}`` (the scores:
`npbrs.curriculum.scoring`; what the phases record: `npbrs.curriculum.summaries`). On the last
task, ``task8_reduction`` = 1 - TTT(options_after) / TTT(q_learning) with its bound flag,
and a sensitivity table re-runs that task's learners with the final library under
``q_init`` in {0, -1/(1-gamma)} x learner in {smdp, intra-option}.

Every phase is checkpointed (`npbrs.curriculum.checkpoint`) and read back from its
checkpoint before it is used, so a resumed run continues from exactly the objects an
uninterrupted one uses; every phase's random stream is derived from (seed, task index,
phase name). Hence ``resume=True`` gives the same results as an uninterrupted run.

The learning arms can run on an executor (`npbrs.executors`: a process pool or Ray). Arms
of a task that do not depend on each other -- ``q_learning`` and ``options_before``; the
sensitivity cells -- then run concurrently, each split into chunks of seeds. `train_seeds`
gives every seed the curve it gets in any other batch (each seed's learner is a vmapped,
independent computation; a test checks the bits), so the curves, and hence every result,
are the same on every executor and for any number of workers; the executor is not part of
the config, so a run may be resumed on another one. The default (serial, in this process)
runs each arm as one `train_seeds` call, in phase order.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.segment import SegmentationResult, SegmentProblem, segment
from npbrs.curriculum import scoring, summaries
from npbrs.curriculum.checkpoint import (
    Checkpoints,
    derive_seed,
    load_curves,
    load_trajectories,
    save_curves,
    save_trajectories,
)
from npbrs.curriculum.config import CurriculumConfig
from npbrs.curriculum.metrics import threshold_steps
from npbrs.envs import free_running_mdp
from npbrs.envs.features import reward_features
from npbrs.envs.tabular import Domain
from npbrs.errors import InputError
from npbrs.executors import Executor, SerialExecutor
from npbrs.folders import claim
from npbrs.io import atomic_save_npz, atomic_write_json, run_metadata, say, to_jsonable
from npbrs.rl import LearnerConfig
from npbrs.rl.trajectories import Trajectories, concatenate_trajectories
from npbrs.runner import Arm, GridCell, demonstrate, grid_arms, learn_arms, teach
from npbrs.signals import raise_if_interrupted
from npbrs.skills import OptionLibrary, build_options, describe_inputs, svm_inputs

__all__ = ["ARMS", "LEARNING_ARMS", "run", "arm_seeds", "task_key", "Curriculum"]

#: The arms of every task, in the order of the figures.
ARMS = ("q_learning", "options_before", "options_after", "optimal")
LEARNING_ARMS = ("q_learning", "options_before", "options_after")


def task_key(index: int) -> str:
    """The checkpoint folder of task ``index`` (0-based): ``task-01``, ``task-02``, ..."""
    return f"task-{index + 1:02d}"


def arm_seeds(config: CurriculumConfig, index: int, arm: str) -> list[int]:
    """The learner seeds of an arm on task ``index``, derived from (seed, index, arm)."""
    return [derive_seed(config.seed, index, f"{arm}/seed-{j}") for j in range(config.seeds)]


@dataclass
class _Arm:
    """A learning phase to run: the arm (which names its seeds), its library, its learner
    settings (``None``: the run's; SMDP Q-learning without a library), its phase name."""

    arm: str
    library: OptionLibrary | None
    learner: LearnerConfig | None = None
    phase: str | None = None

    @property
    def key(self) -> str:
        return self.phase or self.arm


class _LearningPhases:
    """`npbrs.runner.Phases` of a task's learning arms: each arm a checkpointed phase."""

    def __init__(
        self, curriculum: Curriculum, index: int, requests: list[_Arm], arms: dict, seeds: dict
    ):
        self.curriculum, self.index = curriculum, index
        self.requests = {request.key: request for request in requests}
        self.arms, self.seeds = arms, seeds

    def done(self, name: str) -> bool:
        return self.curriculum.checkpoints.done(f"{task_key(self.index)}/{name}")

    def run(self, name: str, compute) -> dict[str, np.ndarray]:
        """The phase's curves from its checkpoint, else ``compute()``d and saved there."""
        config, library = self.curriculum.config, self.requests[name].library
        learner = self.arms[name].learner

        def writer(folder: Path) -> dict:
            curves, seconds = compute()
            save_curves(folder, curves)
            return {
                **({} if seconds is None else {"seconds": seconds}),
                "seeds": self.seeds[name],
                "learner": learner.learner,
                "q_init": learner.q_init,
                "num_options": 0 if library is None else library.num_options,
            }

        what = (
            f"{'Q-learning' if library is None else learner.learner + ' learner'} "
            f"({config.seeds} seeds x {learner.episodes} episodes"
            + ("" if library is None else f", {library.num_options} options")
            + f", q_init {learner.q_init:g})"
        )
        folder, _ = self.curriculum._phase(self.index, name, writer, what)
        return load_curves(folder)


class Curriculum:
    """One run of Algorithm 4 into an output folder (use `run`)."""

    def __init__(
        self,
        config: CurriculumConfig,
        out_dir: str | Path,
        *,
        resume: bool = False,
        progress: bool = False,
        executor: Executor | None = None,
    ):
        if not isinstance(config, CurriculumConfig):
            raise InputError(f"config must be a CurriculumConfig, got {type(config).__name__}")
        self.config = config
        self.progress = progress
        self.executor = SerialExecutor() if executor is None else executor
        self.domain: Domain = config.make_domain()
        self.description = {"env": self.domain.name, "params": dict(self.domain.params)}
        self.tasks = [
            scoring.CurriculumTask.resolve(self.domain, name, config.max_steps)
            for name in config.tasks
        ]
        self.out = Path(out_dir)
        if self.out.exists() and not self.out.is_dir():
            raise InputError(f"--out {str(out_dir)!r} exists and is not a directory")
        # created by the checkpoints once they accept the run (not on a refused --resume)
        self.checkpoints = Checkpoints(self.out / "checkpoints", to_jsonable(config), resume)
        self.skills_mdp = free_running_mdp(self.domain)
        self.features = jnp.asarray(reward_features(self.domain, config.npbrs.reward_features))
        self.inputs = svm_inputs(self.domain)
        self.phase_seconds: dict[str, float] = {}
        self.resumed: list[str] = []

    # ------------------------------------------------------------------ phases

    def _phase(self, index: int, phase: str, writer, what: str):
        """(folder, data) of a phase: from its checkpoint if finished, else run and save."""
        raise_if_interrupted()  # a Ctrl-C whose KeyboardInterrupt was swallowed stops here
        key = f"{task_key(index)}/{phase}"
        label = f"[task {index + 1}/{len(self.tasks)} {self.tasks[index].name}] {phase}"
        if self.checkpoints.done(key):
            folder, data = self.checkpoints.read(key)
            self.resumed.append(key)
            self.phase_seconds[key] = data.get("seconds")
            say(self.progress, f"{label}: done (checkpoint)")
            return folder, data
        say(self.progress, f"{label}: {what}")
        started = time.perf_counter()

        def timed(folder: Path) -> dict:
            data = dict(writer(folder) or {})
            # A phase computed in a batch on an executor brings its own (its jobs') seconds.
            data["seconds"] = round(data.get("seconds", time.perf_counter() - started), 3)
            return data

        folder, data = self.checkpoints.write(key, timed)
        self.phase_seconds[key] = data["seconds"]
        return folder, data

    def _learn(self, index: int, arm: str, library: OptionLibrary | None) -> dict[str, np.ndarray]:
        request = _Arm(arm, library)
        return self._learn_arms(index, [request])[request.key]

    def _learn_arms(self, index: int, requests: list[_Arm]) -> dict[str, dict[str, np.ndarray]]:
        """The curves of independent learning phases of task ``index``, by phase name
        (`npbrs.runner.learn_arms`, each phase checkpointed)."""
        config, task = self.config, self.tasks[index]
        arms, seeds = {}, {}
        for request in requests:
            library, learner = request.library, request.learner
            if learner is None:
                learner = config.arm_learner(learner="smdp") if library is None else config.learner
            arms[request.key] = Arm(None if library is None else library.options, learner)
            seeds[request.key] = arm_seeds(config, index, request.arm)
        label = f"[task {index + 1}/{len(self.tasks)} {task.name}]"
        return learn_arms(
            arms,
            task.mdp,
            seeds,
            self.executor,
            phases=_LearningPhases(self, index, requests, arms, seeds),
            say=lambda message: say(self.progress, f"{label} {message}"),
        )

    def _demonstrate(self, index: int) -> tuple[Trajectories, dict]:
        config, settings = self.config, self.config.demonstrations
        task = self.tasks[index]

        def writer(folder: Path) -> dict:
            teacher = teach(
                task.mdp,
                config.arm_learner(q_init=0.0, learner="smdp", episodes=settings.teacher_episodes),
                derive_seed(config.seed, index, "teacher"),
            )
            key = jax.random.key(derive_seed(config.seed, index, "demos"))
            rollouts = demonstrate(
                teacher, task.mdp, 2 * settings.demos, key, tie_decimals=settings.demo_tie_decimals
            )
            demos, reached = rollouts.successful(settings.demos), int(rollouts.reached.sum())
            if demos.num_trajectories < settings.demos:
                raise InputError(
                    f"task {task.name!r}: after {settings.teacher_episodes} Q-learning "
                    f"episodes only {reached} of {2 * settings.demos} greedy rollouts reach "
                    f"the goal, fewer than the {settings.demos} demonstrations needed; raise "
                    "demonstrations.teacher_episodes (--teacher-episodes)"
                )
            save_trajectories(folder / "demonstrations.npz", demos)
            return summaries.demonstrations_summary(rollouts, demos, task.optimal_steps)

        folder, data = self._phase(
            index,
            "demos",
            writer,
            f"teacher ({settings.teacher_episodes} Q-learning episodes) "
            f"and {settings.demos} demonstrations",
        )
        demos = load_trajectories(folder / "demonstrations.npz")
        demos.validate(self.domain.num_states, self.domain.num_actions)
        return demos, {k: v for k, v in data.items() if k != "seconds"}

    def _segment(
        self,
        index: int,
        demos: Trajectories,
        previous: SegmentationResult | None,
        previous_trajectories: Trajectories | None,
        padded_shape: tuple[int, int],
    ) -> tuple[SegmentationResult, dict]:
        config, npbrs = self.config, self.config.npbrs

        def writer(folder: Path) -> dict:
            result = segment(
                SegmentProblem(
                    demos,
                    self.skills_mdp,
                    self.features,
                    domain=self.description,
                    previous_trajectories=previous_trajectories,
                ),
                npbrs.model() if previous is None else None,
                npbrs.settings(
                    derive_seed(config.seed, index, "npbrs"), padded_shape, self.progress
                ),
                previous,
            )
            if result.run.get("interrupted"):
                raise KeyboardInterrupt  # a partial chain is not a finished phase
            result.save(folder / "segmentation")
            return summaries.segmentation_summary(result, demos.num_trajectories)

        what = (
            f"NPBRS on {demos.num_trajectories} new demonstrations"
            + (f" (+{previous.modes.shape[0]} earlier, kept)" if previous is not None else "")
            + f", {npbrs.chains} chains, "
            + (
                f"{npbrs.warmup} + {npbrs.samples} sweeps"
                if npbrs.until_rhat is None
                else f"until R-hat <= {npbrs.until_rhat:g} (at most {npbrs.max_sweeps} sweeps)"
            )
        )
        folder, data = self._phase(index, "npbrs", writer, what)
        summary = dict(data)
        warning = summaries.unconverged_message(summary)
        if warning is not None:
            say(self.progress, f"task {index + 1}: {warning}")
        return SegmentationResult.load(folder / "segmentation"), summary

    def _options(
        self,
        index: int,
        segmentation: SegmentationResult,
        trajectories: Trajectories,
        trajectory_tasks: list[str],
    ):
        config = self.config

        def writer(folder: Path) -> dict:
            build = build_options(
                segmentation,
                trajectories,
                self.skills_mdp,
                self.features,
                self.inputs,
                config.options,
                trajectory_tasks=trajectory_tasks,
                domain=self.description,
                inputs_description=describe_inputs(self.domain),
                max_option_steps=config.learner.max_option_steps,
            )
            build.library.save(folder / "library")
            return {"skipped_skills": build.skipped, "merged_options": build.merged}

        folder, data = self._phase(index, "options", writer, "options from the skills")
        library = OptionLibrary.load(
            folder / "library",
            num_states=self.domain.num_states,
            num_actions=self.domain.num_actions,
            domain=self.description,
        )
        return library, {k: v for k, v in data.items() if k != "seconds"}

    # ------------------------------------------------------------------ the run

    def run(self) -> dict:
        config = self.config
        started = time.perf_counter()
        tasks_out, all_curves = [], {}
        previous: SegmentationResult | None = None
        trajectories: Trajectories | None = None
        trajectory_tasks: list[str] = []
        library: OptionLibrary | None = None
        segmentations, libraries = [], []
        # Every task's demonstrations first (no task's teacher depends on another task), so
        # that NPBRS can pad every task's data to the last task's size and compile once.
        demonstrations = [self._demonstrate(index) for index in range(len(self.tasks))]
        padded_shape = (
            sum(d.num_trajectories for d, _ in demonstrations),
            max(d.max_length for d, _ in demonstrations),
        )
        for index, task in enumerate(self.tasks):
            arms = [_Arm("q_learning", None)]
            if library is not None and library.num_options:
                arms.append(_Arm("options_before", library))
            curves = self._learn_arms(index, arms)  # independent of this task's NPBRS
            demos, demo_summary = demonstrations[index]
            previous, seg_summary = self._segment(
                index, demos, previous, trajectories, padded_shape
            )
            segmentations.append(previous)
            trajectories = (
                demos if trajectories is None else concatenate_trajectories([trajectories, demos])
            )
            trajectory_tasks += [task.name] * demos.num_trajectories
            num_before = 0 if library is None else library.num_options
            library, build_summary = self._options(index, previous, trajectories, trajectory_tasks)
            libraries.append(library)
            if library.num_options:
                curves["options_after"] = self._learn(index, "options_after", library)
            curves["optimal"] = scoring.optimal_curves(task, config.learner.episodes)
            all_curves[index] = curves
            arms = {
                arm: (
                    scoring.arm_metrics(
                        task,
                        curves[arm],
                        curves["q_learning"],
                        config.metrics,
                        derive_seed(config.seed, index, f"metrics/{arm}"),
                    )
                    if arm in curves
                    else None
                )
                for arm in ARMS
            }
            tasks_out.append(
                {
                    "task": task.name,
                    "description": task.description,
                    "start": task.start,
                    "goal": task.goal,
                    "optimal_steps": task.optimal_steps,
                    "threshold_steps": threshold_steps(
                        task.optimal_steps, config.metrics.threshold_factor
                    ),
                    "num_options_before": num_before,
                    "num_options": library.num_options,
                    "options": summaries.describe_library(library),
                    "demonstrations": demo_summary,
                    "segmentation": seg_summary,
                    **build_summary,
                    "arms": arms,
                }
            )

        last = len(self.tasks) - 1
        final = all_curves[last]
        reduction = None
        if "options_after" in final:
            reduction = scoring.reduction(
                self.tasks[last],
                final["options_after"],
                final["q_learning"],
                config.metrics,
                derive_seed(config.seed, last, "reduction/options_after"),
            )
            reduction = {"task": self.tasks[last].name, **reduction}
        sensitivity = self._sensitivity(last, library, final) if config.sensitivity else None

        raise_if_interrupted()
        self._write_outputs(all_curves, libraries, segmentations)
        results = {
            **run_metadata(config, config.seed, time.perf_counter() - started),
            "env": self.description,
            "protocol": {
                "q_init": config.learner.q_init,
                "learner": config.learner.learner,
                "episodes": config.learner.episodes,
                "max_steps": config.max_steps,
                "seeds": config.seeds,
                "samples": "primitive environment steps, also inside options",
            },
            "tasks": tasks_out,
            "task8_reduction": reduction,
            "sensitivity": sensitivity,
            "num_options_per_task": [t["num_options"] for t in tasks_out],
            "npbrs_unconverged_tasks": [
                t["task"] for t in tasks_out if not t["segmentation"].get("converged", False)
            ],
            "library": "library",
            "curves": "curves.npz",
            "phase_seconds": self.phase_seconds,
        }
        atomic_write_json(self.out / "results.json", results)
        return results

    def _sensitivity(self, index: int, library: OptionLibrary, final: dict) -> dict:
        """The last task's reduction under q_init in {the default, 0, -1/(1-gamma)} x both
        learners."""
        config, default_q = self.config, self.config.learner.q_init
        q_inits = list(dict.fromkeys([default_q, 0.0, config.pessimistic_q_init]))
        learners = ("smdp", "intra-option")
        default = GridCell(default_q, "options", config.learner.learner)
        grid = grid_arms(
            {"options": library.options} if library.num_options else {},
            config.learner,
            q_inits,
            learners,
        )
        # Every cell's learners are independent, and the default q_init's Q-learning and
        # default cell ran already: one batch of the others.
        requests = {}
        for cell, arm in grid.items():
            if cell.library is None and cell.q_init != default_q:
                requests[cell] = _Arm(
                    "q_learning",
                    None,
                    arm.learner,
                    f"sensitivity-q_learning-q_init={cell.q_init:g}",
                )
            elif cell.library is not None and cell != default:
                requests[cell] = _Arm(
                    "options_after",
                    library,
                    arm.learner,
                    f"sensitivity-options-q_init={cell.q_init:g}-{cell.learner}",
                )
        learned = self._learn_arms(index, list(requests.values())) if requests else {}
        curves = {cell: learned[request.key] for cell, request in requests.items()}
        curves[GridCell(default_q, None, "smdp")] = final["q_learning"]
        if library.num_options:
            curves[default] = final["options_after"]
        seeds = {
            cell: derive_seed(
                config.seed, index, f"reduction/sensitivity/{cell.q_init:g}/{cell.learner}"
            )
            for cell in grid
            if cell.library is not None
        }
        cells = scoring.sensitivity_cells(
            self.tasks[index], q_inits, learners, default, curves, config.metrics, seeds
        )
        return {"task": self.tasks[index].name, "cells": cells}

    def _write_outputs(self, all_curves: dict, libraries: list, segmentations) -> None:
        from npbrs.curriculum.figures import write_figures

        arrays = {
            f"{task_key(i)}/{arm}/{kind}": values
            for i, curves in all_curves.items()
            for arm, c in curves.items()
            for kind, values in c.items()
        }
        atomic_save_npz(self.out / "curves.npz", **arrays)
        libraries[-1].save(self.out / "library")
        write_figures(
            self.out, self.config, self.domain, self.tasks, all_curves, libraries, segmentations
        )


def run(
    config: CurriculumConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    progress: bool = False,
    executor: Executor | None = None,
) -> dict:
    """Run the curriculum into ``out_dir``; return the results (also in ``results.json``).

    ``resume=True`` continues a run in ``out_dir`` made with the same config, skipping its
    finished phases (an `InputError` names the fields that differ otherwise). Ctrl-C
    (``KeyboardInterrupt``) propagates; the phases finished so far stay checkpointed. Under
    `npbrs.signals.handle_signals`, a signal whose ``KeyboardInterrupt`` was lost stops the
    run at the next phase boundary, and no phase is committed after it.
    ``executor`` (`npbrs.executors.make_executor`; default serial, in this process) runs
    the learning arms' seeds; the results do not depend on it.
    """
    with claim(out_dir):  # one writer per folder (`npbrs.folders`)
        return Curriculum(
            config, out_dir, resume=resume, progress=progress, executor=executor
        ).run()
