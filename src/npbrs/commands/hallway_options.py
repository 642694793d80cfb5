"""``npbrs hallway-options``: experiment 4.3, hand-crafted hallway options in four-rooms."""

from __future__ import annotations

import argparse

from npbrs.commands.arguments import (
    add_config_flags,
    add_set_argument,
    apply_set,
    config_from_flags,
)
from npbrs.experiments.hallway_options import GOALS, Config
from npbrs.experiments.hallway_options import run as run_experiment

HELP = "experiment 4.3: SMDP Q-learning with hallway options vs primitives (four-rooms)"

#: --flag -> (the config key it sets, help).
FLAGS = {
    "--seeds": ("seeds", "number of seeds"),
    "--seed": ("seed", "first seed"),
    "--episodes": ("learner.episodes", "episodes per run"),
    "--max-steps": ("max_steps", "episode cap"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = Config()
    parser.add_argument("--out", required=True, help="output folder for figures and results.json")
    add_config_flags(parser, defaults, FLAGS)
    add_set_argument(parser, defaults)


def run(args: argparse.Namespace) -> int:
    config = apply_set(config_from_flags(Config(), args, FLAGS), args.set)
    results = run_experiment(config, args.out, progress=True)
    for goal in GOALS:
        r = results[goal]
        print(
            f"{goal} {tuple(r['cell'])}: mean steps over the first "
            f"{config.metrics.first_episodes} episodes "
            f"primitives {r['primitives']['mean_steps_first_episodes']:.1f}, "
            f"options {r['options']['mean_steps_first_episodes']:.1f}"
        )
    print(f"wrote {args.out}/results.json and figures ({results['wall_seconds']:.1f} s)")
    return 0
