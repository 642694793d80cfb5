"""``npbrs protocol``: how q_init and the learner decide the target task's headline."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from npbrs.commands.arguments import (
    CommaSeparated,
    add_config_flags,
    add_set_argument,
    apply_set,
    config_from_flags,
    number,
    with_bounds,
)
from npbrs.experiments.protocol import MAX_Q_INITS, MAX_TASKS, Q_INIT_MAX, Config
from npbrs.experiments.protocol import run as run_experiment

HELP = (
    "q_init x learner on the curriculum's target task: Q-learning, ideal options, and "
    "optionally a saved library"
)


#: --flag -> (the config key it sets, help).
FLAGS = {
    "--seeds": ("seeds", "learner seeds"),
    "--seed": ("seed", "first seed"),
    "--episodes": ("episodes", "episodes per run"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = Config()
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--library",
        default=None,
        help="a saved option library to compare too (e.g. a curriculum run's DIR/library)",
    )
    parser.add_argument(
        "--task",
        action="append",
        dest="tasks",
        metavar="TASK",
        help=f"a curriculum task, repeatable up to {MAX_TASKS} times, in "
        "order; the last is the target (default: tasks 1-8)",
    )
    grid = CommaSeparated(number(-Q_INIT_MAX, Q_INIT_MAX), MAX_Q_INITS)
    parser.add_argument(
        "--q-init",
        type=grid,
        default=defaults.q_inits,
        dest="q_inits",
        metavar="Q,Q,...",
        help=with_bounds(
            f"the q_init grid (default: {','.join(f'{q:g}' for q in defaults.q_inits)})", grid
        ),
    )
    add_config_flags(parser, defaults, FLAGS)
    parser.add_argument(
        "--password", default=defaults.password, help="code-game password (default %(default)s)"
    )
    parser.add_argument(
        "--all-tasks",
        action="store_true",
        help="also run Q-learning on every task of the curriculum",
    )
    add_set_argument(parser, defaults)


def run(args: argparse.Namespace) -> int:
    config = replace(
        config_from_flags(Config(), args, FLAGS),
        q_inits=args.q_inits,
        password=args.password,
        library=args.library,
        all_tasks=args.all_tasks,
        **({"tasks": tuple(args.tasks)} if args.tasks else {}),
    )
    config = apply_set(config, args.set)
    results = run_experiment(config, args.out, progress=True)
    print(Path(args.out, "protocol.md").read_text(), end="")
    print(f"wrote {args.out}/protocol.json and protocol.md ({results['wall_seconds']:.1f} s)")
    return 0
