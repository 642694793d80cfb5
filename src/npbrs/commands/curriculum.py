"""``npbrs curriculum``: Algorithm 4 over a curriculum of tasks, with transfer metrics."""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace

from npbrs.commands.arguments import (
    NONE,
    add_config_flags,
    add_set_argument,
    apply_set,
    rhat_or_none,
)
from npbrs.curriculum.config import PRESETS, preset
from npbrs.rl.learning import LEARNERS
from npbrs.skills.options_from_skills import INITIATION_SOURCES, TERMINATION_SOURCES

HELP = (
    "experiment 4.5: Algorithm 4 over the code-game-world curriculum (Q-learning, "
    "options before/after each task, the optimal policy); transfer metrics"
)

EPILOG = """\
Presets: quick (all eight tasks, 10 demonstrations per task, 3 seeds) and paper (the
dissertation's 1000 demonstrations per task, 10 seeds). Both run NPBRS on every task with
4 chains until R-hat <= 1.05 on the log joint and K+ with bulk ESS >= 100 (at most 600
sweeps per chain); --until-rhat none runs exactly --warmup + --samples sweeps instead.
Options given on the command line override the preset's values.

Tasks (--task, repeatable, in curriculum order): 'task N' or N for task N of Appendix C.1
(code-game-world), or your own navigation task 'START->GOAL' with corners (bottom-right),
hallways (right-hallway) or cells 'row,col'.

The learning arms' seeds can run in parallel: --workers W (a pool of W processes) or
--executor ray (a local Ray instance of W CPUs, or the cluster at --address). Arms that do
not depend on each other (q_learning and options_before of a task, the sensitivity cells)
then run at once, in chunks of seeds. The results are the same on every executor, and a
run may be resumed on another one.

Every phase (per task: q_learning, options_before, demos, npbrs, options, options_after;
the sensitivity runs of the last task) is checkpointed in DIR/checkpoints/. After Ctrl-C or
a crash, the same command with --resume continues where it stopped, to the same results.
Writes DIR/results.json, DIR/curves.npz (the learning curves), DIR/library/ (the final
option library; `npbrs show-options DIR/library --env code-game-world`) and the figures:
task-NN_curves.png, task-NN_npbrs_traces.png, transfer_ratio.png, time_to_threshold.png,
library.png.
"""

#: --flag -> (the `CurriculumConfig` key it sets, dotted into its blocks, help[, argparse
#: type]); bounds and the presets' defaults come from the config (`add_config_flags`).
FLAGS = {
    "--seeds": ("seeds", "learner seeds per arm"),
    "--seed": ("seed", "root seed"),
    "--password": ("password", "code-game password, a permutation of ABC"),
    "--env": ("env", "domain (code-game-world, four-rooms, grid-world)"),
    "--episodes": ("learner.episodes", "episodes of every learning arm on every task"),
    "--max-steps": ("max_steps", "episode cap"),
    "--q-init": (
        "learner.q_init",
        "initial Q-value of every learning arm (-9.9: just optimistic; 0: the dissertation's)",
        float,
    ),
    "--learner": ("learner.learner", f"update rule of the option arms ({', '.join(LEARNERS)})"),
    "--max-option-steps": (
        "learner.max_option_steps",
        "an option runs at most this many primitive steps",
    ),
    "--teacher-episodes": (
        "demonstrations.teacher_episodes",
        "Q-learning episodes that learn a task before it is demonstrated",
    ),
    "--demos": ("demonstrations.demos", "demonstrations per task"),
    "--chains": ("npbrs.chains", "NPBRS chains"),
    "--warmup": ("npbrs.warmup", "NPBRS warmup sweeps per chain"),
    "--samples": (
        "npbrs.samples",
        "NPBRS kept sweeps per chain (with --until-rhat: at least this many)",
    ),
    "--until-rhat": (
        "npbrs.until_rhat",
        "NPBRS runs blocks of sweeps until R-hat of the log "
        "joint and of K+ is at most this and both "
        "bulk ESS >= 100, or --max-sweeps; none: exactly "
        "--warmup + --samples",
        None,
    ),
    "--max-sweeps": ("npbrs.max_sweeps", "cap on NPBRS sweeps per chain with --until-rhat"),
    "--max-skills": ("npbrs.max_skills", "NPBRS K_max"),
    "--split-merge": ("npbrs.split_merge", "NPBRS split-or-merge proposals per sweep (0: off)"),
    "--iterative-start": (
        "npbrs.iterative_start",
        "where tasks after the first start their "
        "new demonstrations (new-skill: known "
        "skills + one new skill fitted to them; "
        "known-skills: the known skills only)",
    ),
    "--reward-features": (
        "npbrs.reward_features",
        "the skills' reward features (states: "
        "one-hot over states; cells+flags: one-hot "
        "over cells plus the state's flags)",
    ),
}


#: `OptionsConfig` fields with a flag of their own (``--initiation-reach`` for the last).
OPTION_FLAGS = ("initiation", "termination", "initiation_reach")


def _reach(text: str):
    """``--initiation-reach``: a number, or ``off`` (kept as the word until `_config`)."""
    if text.strip().lower() in ("off", "none"):
        return "off"
    try:
        return float(text)
    except ValueError:
        import argparse

        raise argparse.ArgumentTypeError(
            f"expected a probability in (0, 1] or 'off', got {text!r}"
        ) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    import argparse

    from npbrs.executors import add_executor_arguments

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--preset",
        default="quick",
        choices=list(PRESETS),
        help="scale of the run (default %(default)s)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue an interrupted run in --out (same options)"
    )
    parser.add_argument(
        "--task",
        action="append",
        dest="tasks",
        metavar="TASK",
        help="a curriculum task, repeatable, in order (default: tasks 1-8)",
    )
    flags = {**FLAGS, "--until-rhat": (*FLAGS["--until-rhat"][:2], rhat_or_none())}
    add_config_flags(
        parser, preset("quick"), flags, presets={name: preset(name) for name in PRESETS}
    )
    parser.add_argument(
        "--no-sensitivity",
        dest="sensitivity",
        action="store_false",
        default=None,
        help="skip the q_init x learner table of the last task",
    )
    parser.add_argument(
        "--initiation",
        default=None,
        choices=list(INITIATION_SOURCES),
        help="what the options' initiation sets are fitted on: the segments' "
        "start states (the dissertation's) or every state they act in "
        "(default: the preset's, starts)",
    )
    parser.add_argument(
        "--termination",
        default=None,
        choices=list(TERMINATION_SOURCES),
        help="which segment ends the termination SVMs are fitted on: all but "
        "the censored ones (a demonstration's last step where the skill "
        "is seen acting elsewhere) or every end (the dissertation's) "
        "(default: the preset's, uncensored)",
    )
    parser.add_argument(
        "--initiation-reach",
        dest="initiation_reach",
        type=_reach,
        default=None,
        metavar="P",
        help="also let an option be called wherever it reaches its "
        "termination region within --max-option-steps with probability "
        ">= P; 'off' keeps the fitted initiation sets, the "
        "dissertation's (default: the preset's, 0.9)",
    )
    add_executor_arguments(parser, "the learning arms' seeds")
    add_set_argument(parser, preset("quick"))


def _dest(flag: str) -> str:
    """The attribute of ``args`` a flag of `FLAGS` sets (as `add_config_flags` names it)."""
    return flag.lstrip("-").replace("-", "_")


def _config(args):
    overrides = {
        key: getattr(args, _dest(flag))
        for flag, (key, *_) in FLAGS.items()
        if getattr(args, _dest(flag)) is not None
    }
    if overrides.get("npbrs.until_rhat") == NONE:
        overrides["npbrs.until_rhat"] = None
    if args.tasks:
        overrides["tasks"] = tuple(args.tasks)
    if args.sensitivity is not None:
        overrides["sensitivity"] = args.sensitivity
    options = {
        name: getattr(args, name) for name in OPTION_FLAGS if getattr(args, name) is not None
    }
    if options.get("initiation_reach") == "off":
        options["initiation_reach"] = None
    if options:
        overrides["options"] = replace(preset(args.preset).options, **options)
    return apply_set(preset(args.preset, **overrides), args.set)


def resume_command(args: argparse.Namespace) -> str:
    """The command line that continues this run."""
    words = ["npbrs", "curriculum", "--out", str(args.out), "--preset", args.preset]
    for task in args.tasks or []:
        words += ["--task", task]
    for flag in FLAGS:
        if getattr(args, _dest(flag)) is not None:
            words += [flag, str(getattr(args, _dest(flag)))]
    if args.sensitivity is False:
        words.append("--no-sensitivity")
    for name in OPTION_FLAGS:
        if getattr(args, name) is not None:
            words += [f"--{name.replace('_', '-')}", str(getattr(args, name))]
    for assignment in args.set:
        words += ["--set", assignment]
    if args.executor != "local":
        words += ["--executor", args.executor]
    for flag in ("workers", "address"):
        if getattr(args, flag) is not None:
            words += [f"--{flag}", str(getattr(args, flag))]
    return shlex.join(words + ["--resume"])


def _cell(summary) -> str:
    if summary is None:
        return "-"
    return f"{summary['mean']:.0f}" + ("+" if summary.get("lower_bound") else "")


def run(args: argparse.Namespace) -> int:
    from npbrs.curriculum.pipeline import Curriculum
    from npbrs.executors import executor_from_args
    from npbrs.folders import claim
    from npbrs.signals import exit_status

    config = _config(args)
    # one writer per folder (`npbrs.folders`), refused before any work
    with claim(args.out), executor_from_args(args) as executor:
        curriculum = Curriculum(
            config, args.out, resume=args.resume, progress=True, executor=executor
        )
        try:
            results = curriculum.run()
        except KeyboardInterrupt:
            done = len(curriculum.checkpoints.finished())
            print(
                f"npbrs curriculum: interrupted; {done} finished phases are checkpointed in "
                f"{curriculum.checkpoints.root}; continue with: {resume_command(args)}",
                file=sys.stderr,
            )
            return exit_status()
    learner = config.learner
    print(
        f"protocol: q_init {learner.q_init:g}, option learner {learner.learner}, "
        f"{learner.episodes} episodes, cap {config.max_steps}, {config.seeds} seeds"
    )
    for task in results["tasks"]:
        arms = task["arms"]
        ttt = ", ".join(
            f"{arm} {_cell(arms[arm] and arms[arm]['time_to_threshold'])}" for arm in arms
        )
        print(
            f"{task['task']}: {task['num_options']} options; time to threshold "
            f"({task['threshold_steps']:g} steps): {ttt}"
        )
    unconverged = results["npbrs_unconverged_tasks"]
    tasks = len(results["tasks"])
    print(
        f"NPBRS converged (R-hat <= {config.npbrs.until_rhat or 1.05:g}, ESS >= 100) on "
        f"{tasks - len(unconverged)} of {tasks} tasks"
        + (f"; NOT on {', '.join(unconverged)}" if unconverged else "")
    )
    reduction = results["task8_reduction"]
    if reduction is not None:
        bound = {
            "exact": "",
            "lower": " (a lower bound: Q-learning missed the threshold in some seed)",
            "upper": " (an upper bound: the options arm missed the threshold in some seed)",
            "unknown": " (both arms censored: no bound)",
        }
        lo, hi = reduction["ci95"]
        print(
            f"{reduction['task']} reduction in samples to threshold: "
            f"{100 * reduction['mean']:.2f}% (95% CI {100 * lo:.2f}%..{100 * hi:.2f}%)"
            f"{bound[reduction['bound']]}"
        )
    for cell in (results["sensitivity"] or {}).get("cells", []):
        if cell["reduction"] is None:
            continue
        print(
            f"  q_init {cell['q_init']:g}, {cell['learner']}: reduction "
            f"{100 * cell['reduction']['mean']:.2f}% ({cell['reduction']['bound']}; "
            f"Q-learning reached threshold in every seed: {cell['q_learning_all_reached']})"
            + (" [default]" if cell["default"] else "")
        )
    print(
        f"wrote {args.out}/results.json, curves.npz, library/ and figures "
        f"({results['wall_seconds']:.1f} s); NPBRS converged on "
        f"{tasks - len(unconverged)}/{tasks} tasks"
    )
    return 0
