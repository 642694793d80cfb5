"""``npbrs protocol``: how q_init and the learner decide the target task's headline."""

from __future__ import annotations

from pathlib import Path

from npbrs.experiments.protocol import Config
from npbrs.experiments.protocol import run as run_experiment

HELP = ("q_init x learner on the curriculum's target task: Q-learning, ideal options, and "
        "optionally a saved library")


def _grid(text: str) -> tuple[float, ...]:
    import argparse

    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers such as 0,-9.9,-10, got {text!r}") from None


def add_arguments(parser):
    defaults = Config()
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--library", default=None,
                        help="a saved option library to compare too (e.g. a curriculum run's "
                             "DIR/library)")
    parser.add_argument("--task", action="append", dest="tasks", metavar="TASK",
                        help="a curriculum task, repeatable, in order; the last is the target "
                             "(default: tasks 1-8)")
    parser.add_argument("--q-init", type=_grid, default=defaults.q_inits, dest="q_inits",
                        metavar="Q,Q,...",
                        help="the q_init grid (default: "
                             f"{','.join(f'{q:g}' for q in defaults.q_inits)})")
    parser.add_argument("--seeds", type=int, default=defaults.seeds,
                        help="learner seeds (default %(default)s)")
    parser.add_argument("--seed", type=int, default=defaults.seed,
                        help="first seed (default %(default)s)")
    parser.add_argument("--episodes", type=int, default=defaults.episodes,
                        help="episodes per run (default %(default)s)")
    parser.add_argument("--password", default=defaults.password,
                        help="code-game password (default %(default)s)")
    parser.add_argument("--all-tasks", action="store_true",
                        help="also run Q-learning on every task of the curriculum")


def run(args) -> int:
    config = Config(q_inits=args.q_inits, seeds=args.seeds, seed=args.seed,
                    episodes=args.episodes, password=args.password, library=args.library,
                    all_tasks=args.all_tasks,
                    **({"tasks": tuple(args.tasks)} if args.tasks else {}))
    results = run_experiment(config, args.out, progress=True)
    print(Path(args.out, "protocol.md").read_text(), end="")
    print(f"wrote {args.out}/protocol.json and protocol.md ({results['wall_seconds']:.1f} s)")
    return 0
