"""``npbrs hallway-options``: experiment 4.3, hand-crafted hallway options in four-rooms."""

from __future__ import annotations

from npbrs.commands.arguments import add_set_argument, apply_set, count, seed, with_bounds
from npbrs.experiments.hallway_options import GOALS, Config
from npbrs.experiments.hallway_options import run as run_experiment
from npbrs.limits import MAX_EPISODES, MAX_SEEDS, MAX_STEPS

HELP = "experiment 4.3: SMDP Q-learning with hallway options vs primitives (four-rooms)"


def add_arguments(parser):
    defaults = Config()
    parser.add_argument("--out", required=True, help="output folder for figures and results.json")
    seeds, first, episodes, cap = (count(1, MAX_SEEDS), seed(), count(1, MAX_EPISODES),
                                   count(1, MAX_STEPS))
    parser.add_argument("--seeds", type=seeds, default=defaults.seeds,
                        help=with_bounds("number of seeds", seeds))
    parser.add_argument("--seed", type=first, default=defaults.seed,
                        help=with_bounds("first seed", first))
    parser.add_argument("--episodes", type=episodes, default=defaults.episodes,
                        help=with_bounds("episodes per run", episodes))
    parser.add_argument("--max-steps", type=cap, default=defaults.max_steps,
                        help=with_bounds("episode cap", cap))
    add_set_argument(parser, defaults)


def run(args) -> int:
    config = apply_set(Config(seeds=args.seeds, seed=args.seed, episodes=args.episodes,
                              max_steps=args.max_steps), args.set)
    results = run_experiment(config, args.out, progress=True)
    for goal in GOALS:
        r = results[goal]
        print(
            f"{goal} {tuple(r['cell'])}: mean steps over the first "
            f"{config.first_episodes} episodes "
            f"primitives {r['primitives']['mean_steps_first_episodes']:.1f}, "
            f"options {r['options']['mean_steps_first_episodes']:.1f}"
        )
    print(f"wrote {args.out}/results.json and figures ({results['wall_seconds']:.1f} s)")
    return 0
