"""``npbrs reward-recovery``: experiment 4.2, Linear IRL vs MaxEnt IRL (Fig. 4.4/4.5, A.1-A.6)."""

from __future__ import annotations

import argparse

from npbrs.commands.arguments import add_set_argument, apply_set, count, seed, with_bounds
from npbrs.experiments.reward_recovery import ENVS, Config
from npbrs.experiments.reward_recovery import run as run_experiment
from npbrs.limits import MAX_DEMOS

HELP = "experiment 4.2: recover the goal reward with Linear IRL and MaxEnt IRL"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = Config()
    parser.add_argument(
        "--env", default=defaults.env,
        help=f"environment, one of {', '.join(ENVS)} (default {defaults.env})",
    )  # fmt: skip
    parser.add_argument("--out", required=True, help="output folder for figures and results.json")
    first, demonstrations = seed(), count(1, MAX_DEMOS)
    parser.add_argument(
        "--seed",
        type=first,
        default=defaults.seed,
        help=with_bounds("seed of the demonstrations", first),
    )
    parser.add_argument(
        "--demonstrations", type=demonstrations, default=defaults.demonstrations,
        help=with_bounds(f"number of MaxEnt demonstrations (default {defaults.demonstrations})",
                         demonstrations),
    )  # fmt: skip
    add_set_argument(parser, defaults)


def run(args: argparse.Namespace) -> int:
    config = apply_set(
        Config(env=args.env, seed=args.seed, demonstrations=args.demonstrations), args.set
    )
    results = run_experiment(config, args.out)
    print(
        f"{config.env}, goal {tuple(results['goal'])}, {results['num_demonstrations']} "
        f"demonstrations (mean length {results['mean_demonstration_length']:.1f})"
    )
    for method in ("linear", "maxent", "maxent_converged"):
        if method not in results:
            continue
        r = results[method]
        line = (
            f"  {method:16s} policy agreement {r['policy_agreement']:.3f}, "
            f"argmax reward at {tuple(r['argmax_reward_cell'])}, {r['wall_seconds']:.2f} s"
        )
        if "hallway_reward" in r:
            above = "above" if r["hallways_above_median"] else "NOT all above"
            line += f"; hallways {above} the median reward {r['median_reward']:.3f}"
        print(line)
    print(f"wrote {args.out}/results.json and figures ({results['wall_seconds']:.1f} s)")
    return 0
