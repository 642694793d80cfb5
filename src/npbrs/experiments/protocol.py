"""How the learning protocol decides the headline: q_init x learner on the target task.

The curriculum's headline (samples to threshold on the last task, options against
Q-learning) depends as much on the learners' initial Q-value as on the library. This
experiment separates the two. On the target task of a curriculum it runs, for every
q_init of a grid,

- **Q-learning** (the baseline), and, optionally, Q-learning on every task of the
  curriculum (which q_init suits the baseline);
- the option learners (SMDP and intra-option) with **ideal options**: one per earlier
  task, whose policy is that task's optimal greedy policy (value iteration), whose
  termination is 1 on that task's goal set and 0 elsewhere, and whose initiation set is
  every state outside the goal from which the policy surely reaches the goal within
  ``max_option_steps`` (`npbrs.skills.competence`) -- the best library skill extraction
  could produce, one skill per task;
- the option learners with a saved library (``library``), for instance a curriculum run's.

Each arm's time to threshold (mean over seeds, how many seeds reached it) and its
reduction against Q-learning under the same q_init are written to ``protocol.json`` and
``protocol.md``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from npbrs.curriculum.config import DEFAULT_TASKS, CurriculumConfig, resolve_task
from npbrs.curriculum.metrics import threshold_reduction, threshold_steps, time_to_threshold
from npbrs.envs import free_running_mdp, make_mdp
from npbrs.errors import InputError
from npbrs.folders import output_folder
from npbrs.io import atomic_write_json, atomic_write_text, run_metadata, say
from npbrs.limits import MAX_EPISODES, MAX_SEEDS, SEED_MAX, check_seeds
from npbrs.rl import Options, optimal_steps, value_iteration
from npbrs.runner import Arm, grid_arms, learn_arms
from npbrs.settings import Validated, setting
from npbrs.skills import OptionLibrary, extend_initiation

if TYPE_CHECKING:
    from npbrs.envs.tabular import Domain, TabularMDP

__all__ = ["Config", "ideal_options", "run"]

LEARNERS = ("smdp", "intra-option")
#: The q_init grid: at most MAX_Q_INITS values (each is a row of runs), |q_init| <= Q_INIT_MAX.
MAX_Q_INITS = 20
Q_INIT_MAX = 1e6
#: Tasks at most (every earlier task is an ideal option of the last).
MAX_TASKS = 100


@dataclass(frozen=True)
class Config(Validated):
    """Settings of the protocol experiment (learner settings: `CurriculumConfig`'s defaults).

    Attributes:
        tasks: the curriculum; the last task is the target, the earlier ones give the ideal
            options.
        q_inits: the grid of initial Q-values.
        seeds, seed, episodes, password: as in `CurriculumConfig`.
        library: a saved option library to compare as well (``None``: ideal options only).
        all_tasks: also run Q-learning on every task of the curriculum.
    """

    tasks: tuple[str, ...] = DEFAULT_TASKS
    q_inits: tuple[float, ...] = (0.0, -5.0, -9.0, -9.9, -10.0)
    seeds: int = setting(10, low=1, high=MAX_SEEDS)
    seed: int = setting(0, low=0, high=SEED_MAX)
    episodes: int = setting(1500, low=2, high=MAX_EPISODES)
    password: str = "ABC"
    library: str | None = None
    all_tasks: bool = setting(False)

    def __post_init__(self):
        try:
            q_inits = tuple(float(q) for q in self.q_inits)
        except (TypeError, ValueError, OverflowError):  # OverflowError: an int past float's
            q_inits = None
        if (
            q_inits is None
            or not 1 <= len(q_inits) <= MAX_Q_INITS
            or not all(abs(q) <= Q_INIT_MAX for q in q_inits)
        ):  # NaN fails too
            raise InputError(
                f"q_inits must be 1 to {MAX_Q_INITS} finite numbers in "
                f"[-{Q_INIT_MAX:g}, {Q_INIT_MAX:g}], got {self.q_inits!r}"
            )
        object.__setattr__(self, "q_inits", q_inits)
        super().__post_init__()

    def check(self) -> None:
        if len(tuple(self.tasks)) < 2:
            raise InputError(
                "tasks must name at least two tasks: earlier tasks give the "
                "ideal options of the last one"
            )
        if len(tuple(self.tasks)) > MAX_TASKS:
            raise InputError(
                f"tasks must name at most {MAX_TASKS} tasks, got {len(tuple(self.tasks))}"
            )
        check_seeds(self.seeds, self.seed)
        curriculum = self.curriculum()  # validates seeds, episodes, password
        domain = curriculum.make_domain()
        for name in curriculum.tasks:
            resolve_task(domain, name, curriculum.max_steps)

    def curriculum(self) -> CurriculumConfig:
        return CurriculumConfig(
            tasks=tuple(self.tasks), seeds=self.seeds, seed=self.seed, password=self.password
        ).replace(**{"learner.episodes": self.episodes})


def ideal_options(
    domain: Domain, mdps: Sequence[TabularMDP], discount: float, max_option_steps: int
) -> Options:
    """One option per task MDP: its optimal policy, beta = its goal, initiation = where that
    policy surely reaches the goal within ``max_option_steps`` (outside the goal)."""
    policies, goals = [], []
    for mdp in mdps:
        policies.append(np.asarray(value_iteration(mdp, discount).policy, np.int32))
        goals.append(np.asarray(mdp.terminal, np.float32))
    nowhere = np.zeros((len(mdps), domain.num_states), bool)
    options = Options(nowhere, np.stack(policies), np.stack(goals))
    return extend_initiation(options, free_running_mdp(domain), max_option_steps, 1.0)


def run(config: Config, out_dir: str | os.PathLike, progress: bool = False) -> dict:
    """Run the grid and write ``protocol.json`` and ``protocol.md``; return the results."""
    started = time.perf_counter()
    curriculum = config.curriculum()
    domain = curriculum.make_domain()
    library = (
        None
        if config.library is None
        else OptionLibrary.load(
            config.library, num_states=domain.num_states, num_actions=domain.num_actions
        )
    )
    with output_folder(out_dir, command="protocol") as out:
        mdps = [
            make_mdp(domain, resolve_task(domain, name, curriculum.max_steps), curriculum.max_steps)
            for name in curriculum.tasks
        ]
        target = mdps[-1]
        learner, metrics = curriculum.learner, curriculum.metrics
        threshold = threshold_steps(optimal_steps(target), metrics.threshold_factor)
        libraries = {
            "ideal": ideal_options(domain, mdps[:-1], learner.discount, learner.max_option_steps)
        }
        if library is not None:
            libraries["library"] = library.options
        seeds = [config.seed + i for i in range(config.seeds)]

        def ttt(steps, limit=threshold):
            return time_to_threshold(
                steps,
                threshold_steps=limit,
                seed=config.seed,
                window=metrics.window,
                num_resamples=1000,
            )

        rows, target_baselines = [], {}
        for q_init in config.q_inits:
            grid = grid_arms(libraries, learner, [q_init], LEARNERS)
            arms = {
                ("q_learning" if cell.library is None else f"{cell.library}/{cell.learner}"): arm
                for cell, arm in grid.items()
            }
            cells = {f"{name}/{rule}": (name, rule) for name in libraries for rule in LEARNERS}
            curves = learn_arms(arms, target, seeds)
            baseline = curves["q_learning"].steps
            base = target_baselines[q_init] = ttt(baseline)
            rows.append(_row(q_init, "q_learning", "-", base, None))
            say(progress, f"q_init {q_init:g}: Q-learning {base['mean']:.0f}")
            for arm, (name, rule) in cells.items():
                steps = curves[arm].steps
                reduction = threshold_reduction(
                    steps,
                    baseline,
                    threshold_steps=threshold,
                    seed=config.seed,
                    window=metrics.window,
                    num_resamples=1000,
                )
                rows.append(_row(q_init, name, rule, ttt(steps), reduction))
                say(progress, f"q_init {q_init:g}: {name} {rule} {rows[-1]['ttt_mean']:.0f}")
        results = {
            "task": curriculum.tasks[-1],
            "threshold_steps": threshold,
            "num_ideal_options": int(libraries["ideal"].initiation.shape[0]),
            "rows": rows,
        }
        if config.all_tasks:
            results["q_learning_per_task"] = {}
            for i, (name, mdp) in enumerate(zip(curriculum.tasks, mdps, strict=True)):
                limit = threshold_steps(optimal_steps(mdp), metrics.threshold_factor)
                if i == len(mdps) - 1:  # the target's baselines ran above
                    per_q = {q: target_baselines[q] for q in config.q_inits}
                else:
                    curves = learn_arms(
                        {
                            repr(q): Arm(None, curriculum.arm_learner(q_init=q))
                            for q in config.q_inits
                        },
                        mdp,
                        seeds,
                    )
                    per_q = {q: ttt(curves[repr(q)].steps, limit) for q in config.q_inits}
                results["q_learning_per_task"][name] = {
                    f"{q:g}": _summary(ttt_) for q, ttt_ in per_q.items()
                }
                say(progress, f"Q-learning on {name} done")
        results = {
            **run_metadata(config, config.seed, time.perf_counter() - started),
            "learner_settings": {
                **{k: getattr(learner, k) for k in ("discount", "learning_rate", "epsilon")},
                "max_steps": curriculum.max_steps,
                "max_option_steps": learner.max_option_steps,
                "threshold_factor": metrics.threshold_factor,
                "window": metrics.window,
            },
            "seeds": seeds,
            **results,
        }
        atomic_write_json(out / "protocol.json", results)
        atomic_write_text(out / "protocol.md", _table(results))
        return results


def _summary(ttt: dict) -> dict:
    return {"mean": float(ttt["mean"]), "reached": int(np.sum(ttt["reached"]))}


def _row(q_init, arm, learner, ttt, reduction) -> dict:
    row = {
        "q_init": q_init,
        "arm": arm,
        "learner": learner,
        "ttt_mean": float(ttt["mean"]),
        "ttt_ci95": [float(v) for v in ttt["ci95"]],
        "seeds_reaching_threshold": int(np.sum(ttt["reached"])),
        "num_seeds": len(ttt["reached"]),
    }
    if reduction is not None:
        row["reduction"] = {k: reduction[k] for k in ("mean", "ci95", "bound")}
    return row


def _table(results: dict) -> str:
    lines = [
        f"# {results['task']}: time to threshold ({results['threshold_steps']:g} steps) "
        f"by q_init and arm, {len(results['seeds'])} seeds",
        "",
        "| q_init | arm | learner | samples to threshold | seeds reaching it | "
        "reduction vs Q-learning |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in results["rows"]:
        red = r.get("reduction")
        text = "-" if red is None else f"{100 * red['mean']:.2f}% ({red['bound']})"
        lines.append(
            f"| {r['q_init']:g} | {r['arm']} | {r['learner']} | {r['ttt_mean']:.0f} | "
            f"{r['seeds_reaching_threshold']}/{r['num_seeds']} | {text} |"
        )
    if "q_learning_per_task" in results:
        grid = list(next(iter(results["q_learning_per_task"].values())))
        lines += [
            "",
            "Q-learning's samples to threshold per task:",
            "",
            "| task | " + " | ".join(f"q_init {q}" for q in grid) + " |",
            "| --- |" + " --- |" * len(grid),
        ]
        for task, cells in results["q_learning_per_task"].items():
            lines.append(
                f"| {task} | "
                + " | ".join(
                    f"{c['mean']:.0f}"
                    + (
                        ""
                        if c["reached"] == len(results["seeds"])
                        else f" ({c['reached']} reached)"
                    )
                    for c in cells.values()
                )
                + " |"
            )
    return "\n".join(lines) + "\n"
