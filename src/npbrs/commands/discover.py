"""``npbrs discover``: experiment 4.4, options discovered by NPBRS in four-rooms."""

from __future__ import annotations

import argparse
from dataclasses import replace
from functools import partial

from npbrs.commands.arguments import (
    add_bounded,
    add_config_flags,
    add_set_argument,
    apply_set,
    config_from_flags,
    count,
    number,
    probability,
)
from npbrs.experiments.discover import RENAMED_KEYS, Config
from npbrs.experiments.discover import run as run_experiment
from npbrs.limits import MAX_DEMOS, MAX_STEPS
from npbrs.skills import OptionsConfig

HELP = (
    "experiment 4.4: NPBRS skills from two four-rooms tasks become options "
    "(one-class SVMs); SMDP-Q with them vs Q-learning"
)

EPILOG = """\
The defaults are a small run. The dissertation's scale:
  --demos 1000 --seeds 10, with NPBRS run to convergence, e.g. --chains 4 --warmup 100
  --samples 200 (check it with `npbrs diagnose DIR/segmentation`).
Writes DIR/results.json, DIR/library/ (the option library after task 2; load it with
npbrs.skills.OptionLibrary.load or draw it with `npbrs show-options`),
DIR/library_after_task_1/, DIR/segmentation/, fig4_9_segmented_trajectories.png,
fig4_10_options_after_task_2.png, options_after_task_1.png and steps_per_episode.png.
"""


#: --flag -> (the config key it sets, dotted into its blocks, help).
FLAGS = {
    "--seeds": ("seeds", "learner seeds of the comparison"),
    "--seed": ("seed", "root seed"),
    "--demos": ("demonstrations.demos", "demonstrations per task, 1000 in the paper"),
    "--learn-episodes": (
        "demonstrations.teacher_episodes",
        "Q-learning episodes that learn each task before it is demonstrated",
    ),
    "--chains": ("npbrs.chains", "NPBRS chains"),
    "--samples": ("npbrs.samples", "NPBRS sweeps kept per chain"),
    "--warmup": ("npbrs.warmup", "NPBRS warmup sweeps per chain"),
    "--max-skills": ("npbrs.max_skills", "NPBRS K_max"),
    "--episodes": ("learner.episodes", "episodes per comparison run"),
    "--max-option-steps": ("learner.max_option_steps", "an option runs at most this many steps"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    import argparse

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    defaults, options = Config(), OptionsConfig()
    parser.add_argument("--out", required=True, help="output folder")
    add_config_flags(parser, defaults, FLAGS)
    add = partial(add_bounded, parser)
    add(
        "--nu",
        probability(low_open=True),
        options.nu,
        "one-class SVM nu (default %(default)s, Cockcroft et al. 2020)",
    )
    add(
        "--rbf-gamma",
        number(0.0, low_open=True),
        options.rbf_gamma,
        "one-class SVM RBF gamma, per cell^2 (default %(default)s)",
    )
    add(
        "--min-segments",
        count(1, MAX_DEMOS * MAX_STEPS),
        options.min_segments,
        "segments a skill needs to become an option (default %(default)s)",
    )
    add(
        "--min-segment-length",
        count(1, MAX_STEPS),
        options.min_segment_length,
        "shorter segments are ignored (default %(default)s actions)",
    )
    add(
        "--initiation-reach",
        probability(low_open=True),
        options.initiation_reach,
        "also let an option be called wherever it reaches its termination region within "
        "--max-option-steps with probability >= P (default: off, the dissertation's "
        "initiation sets)",
        metavar="P",
    )
    add_set_argument(parser, defaults)


def config_of(args: argparse.Namespace) -> Config:
    """The run's `Config`: the defaults, the flags (`FLAGS`, the options'), then ``--set``."""
    options = OptionsConfig(
        nu=args.nu,
        rbf_gamma=args.rbf_gamma,
        min_segments=args.min_segments,
        min_segment_length=args.min_segment_length,
        initiation_reach=args.initiation_reach,
    )
    config = replace(config_from_flags(Config(), args, FLAGS), options=options)
    return apply_set(config, args.set, RENAMED_KEYS)


def run(args: argparse.Namespace) -> int:
    config = config_of(args)
    results = run_experiment(config, args.out, progress=True)
    for name, task in results["tasks"].items():
        arms = ", ".join(
            f"{arm} {task[arm]['mean_steps_first_episodes']:.1f}"
            for arm in task
            if isinstance(task[arm], dict) and "mean_steps_first_episodes" in task[arm]
        )
        print(
            f"{name} {tuple(task['start'])} -> {tuple(task['goal'])}: mean steps over the "
            f"first {config.metrics.first_episodes} episodes: {arms}"
        )
    for name, seg in results["segmentation"].items():
        print(
            f"NPBRS after {name}: {seg['num_skills']} skills, "
            f"{seg['mean_segments_per_new_trajectory']:.2f} segments per new trajectory"
        )
    for option in results["options"]:
        cells = ", ".join(str(tuple(c)) for c in option["termination_cells"]) or "none"
        hallway = " (a hallway)" if option["terminates_in_hallway"] else ""
        print(
            f"option {option['index']} ({option['name']}): initiation {option['initiation_size']}"
            f" states, mean duration {option['mean_duration']:.1f}, terminates in "
            f"{cells}{hallway}"
        )
    if not results["options"]:
        print("no option: no skill had enough segments (see skipped_skills in results.json)")
    print(f"wrote {args.out}/results.json, library/ and figures ({results['wall_seconds']:.1f} s)")
    return 0
