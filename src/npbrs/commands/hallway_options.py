"""``npbrs hallway-options``: experiment 4.3, hand-crafted hallway options in four-rooms."""

from __future__ import annotations

from npbrs.experiments.hallway_options import GOALS, Config
from npbrs.experiments.hallway_options import run as run_experiment

HELP = "experiment 4.3: SMDP Q-learning with hallway options vs primitives (four-rooms)"


def add_arguments(parser):
    defaults = Config()
    parser.add_argument("--out", required=True, help="output folder for figures and results.json")
    parser.add_argument("--seeds", type=int, default=defaults.seeds, help="number of seeds")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="first seed")
    parser.add_argument("--episodes", type=int, default=defaults.episodes, help="episodes per run")
    parser.add_argument("--max-steps", type=int, default=defaults.max_steps, help="episode cap")


def run(args) -> int:
    config = Config(seeds=args.seeds, seed=args.seed, episodes=args.episodes,
                    max_steps=args.max_steps)
    results = run_experiment(config, args.out, progress=True)
    for goal in GOALS:
        r = results[goal]
        print(
            f"{goal} {tuple(r['cell'])}: mean steps over the first "
            f"{config.first_episodes} episodes "
            f"primitives {r['primitives']['mean_steps_first_10_episodes']:.1f}, "
            f"options {r['options']['mean_steps_first_10_episodes']:.1f}"
        )
    print(f"wrote {args.out}/results.json and figures ({results['wall_seconds']:.1f} s)")
    return 0
