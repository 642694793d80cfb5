"""``npbrs taxi``: Taxi's sub-tasks found by NPBRS in optimal demonstrations, as options."""

from __future__ import annotations

import argparse

from npbrs.commands.arguments import (
    add_config_flags,
    add_set_argument,
    apply_set,
    config_from_flags,
    number,
)
from npbrs.envs.features import FEATURE_MAPS
from npbrs.experiments.taxi import RENAMED_KEYS, Config
from npbrs.experiments.taxi import run as run_experiment

HELP = (
    "Taxi-v4: NPBRS on optimal demonstrations, switches at the pickup, skill purity, "
    "and SMDP Q-learning with the skills' options vs Q-learning"
)

EPILOG = """\
The defaults are the run shipped in models/taxi (docs/results.md; most of its time is
NPBRS run until R-hat <= 1.05 or --max-sweeps). Writes DIR/results.json,
DIR/demonstrations.json (with each step's row, col, passenger, destination),
DIR/segmentation/ (`npbrs diagnose DIR/segmentation`), DIR/library/ (`npbrs show-options`),
skills.png, switches.png and learning.png.
"""


#: --flag -> (the config key it sets, dotted into its blocks, help[, argparse type]).
FLAGS = {
    "--demos": ("demos", "optimal demonstrations from random starts"),
    "--seed": ("seed", "root seed"),
    "--chains": ("npbrs.chains", "NPBRS chains"),
    "--warmup": ("npbrs.warmup", "NPBRS warmup sweeps per chain"),
    "--samples": ("npbrs.samples", "NPBRS sweeps kept per chain"),
    "--until-rhat": (
        "npbrs.until_rhat",
        "go on in blocks until R-hat of the log joint and K+ is at most this",
        number(1.0, 2.0, low_open=True),
    ),
    "--max-sweeps": ("npbrs.max_sweeps", "cap on sweeps per chain with --until-rhat"),
    "--max-skills": ("npbrs.max_skills", "NPBRS K_max"),
    "--seeds": ("seeds", "learner seeds of the comparison"),
    "--episodes": ("learner.episodes", "episodes per learning run"),
    "--max-option-steps": ("learner.max_option_steps", "an option runs at most this many steps"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    import argparse

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    defaults = Config()
    parser.add_argument("--out", required=True, help="output folder")

    parser.add_argument(
        "--features",
        choices=FEATURE_MAPS,
        default=defaults.npbrs.reward_features,
        help="the skills' reward features (default %(default)s: the taxi's "
        "position only; the families are compared in docs/results.md, Taxi's sub-tasks)",
    )
    add_config_flags(parser, defaults, FLAGS)
    add_set_argument(parser, defaults)


def config_of(args: argparse.Namespace) -> Config:
    """The run's `Config`: the defaults, the flags (`FLAGS`, ``--features``), then ``--set``."""
    flags = {**FLAGS, "--features": ("npbrs.reward_features", "")}  # its own argument above
    return apply_set(config_from_flags(Config(), args, flags), args.set, RENAMED_KEYS)


def run(args: argparse.Namespace) -> int:
    config = config_of(args)
    results = run_experiment(config, args.out, progress=True)
    seg, tasks = results["segmentation"], results["subtasks"]
    switch = tasks["switch_at_pickup"]
    print(
        f"NPBRS: {seg['num_skills']} skills after {seg['sweeps_per_chain']} sweeps per chain; "
        f"R-hat log joint {_rhat(seg['rhat_log_joint'])}, K+ {_rhat(seg['rhat_num_skills'])}"
        f"{'' if seg['converged'] else f' (not converged: see {args.out}/segmentation)'}"
    )
    print(
        f"switch within 1 step of the pickup: {switch['within']} of "
        f"{switch['demonstrations_with_pickup']} ({switch['fraction_within']:.1%}); purity "
        f"against the target {tasks['purity_target']:.3f}, against (phase, target) "
        f"{tasks['purity_phase_and_target']:.3f}"
    )
    for skill in tasks["skills"]:
        print(
            f"  skill {skill['skill']}: {skill['actions']} actions, target {skill['target']} "
            f"({skill['target_share']:.0%})"
        )
    learning = results["learning"]
    ttt = learning["options_vs_q_learning"]["time_to_threshold"]
    base = learning["q_learning_time_to_threshold"]
    jump = learning["options_vs_q_learning"]["jumpstart"]
    print(
        f"{results['options']['num_options']} options; samples to the threshold of "
        f"{learning['threshold_steps']:.1f} steps: {ttt['mean']:.0f} {_ci(ttt)} with them, "
        f"{base['mean']:.0f} {_ci(base)} with Q-learning; jumpstart {jump['mean']:+.1f} "
        f"{_ci(jump)}"
    )
    print(f"wrote {args.out}/results.json and figures ({results['wall_seconds']:.1f} s)")
    return 0


def _rhat(value) -> str:
    return "undefined (a value that never changed)" if value is None else f"{value:.3f}"


def _ci(metric: dict) -> str:
    low, high = metric["ci95"]
    text = f"[{low:.0f}, {high:.0f}]" if abs(high) >= 100 else f"[{low:.1f}, {high:.1f}]"
    if metric.get("lower_bound"):
        text += " (a lower bound: some seeds never reached the threshold)"
    return text
