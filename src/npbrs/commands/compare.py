"""``npbrs compare``: NPBRS inference settings on the same demonstrations, several seeds."""

from __future__ import annotations

import argparse

from npbrs.commands.arguments import add_env_arguments, count, seed, with_bounds
from npbrs.demos import load_demonstrations_on_env
from npbrs.envs.features import FEATURE_MAPS
from npbrs.experiments.compare import (
    MAX_SETTINGS,
    RUN_KEYS,
    check_run,
    compare,
    parse_setting,
)
from npbrs.limits import MAX_CHAINS, MAX_SEEDS, MAX_SWEEPS

HELP = (
    "compare NPBRS inference settings (birth proposal, reward update, kappa, K_max, "
    "chains, ...) on the same demonstrations over several seeds: timing, R-hat, ESS, "
    "K+, Hamming"
)

EPILOG = """\
Example (prior vs data-driven birth vs exact MALA reward updates, 3 seeds each, on 2
processes):

  npbrs synth --env four-rooms --skills 3 --trajectories 16 --length 64 --out demos.json
  npbrs compare demos.json --env four-rooms --seeds 3 --workers 2 --out runs/compare \\
      --setting prior:birth_proposal=prior --setting data:birth_proposal=data \\
      --setting mala:reward_update=mala,mala_step_size=0.02

--env is a built-in world or any Gymnasium env with a tabular model (gymnasium:ID), with
the parameters the demonstrations record; e.g. Taxi's skills with one-hot state rewards
vs rewards of its decoded variables (row, col, passenger, destination):

  npbrs synth --env gymnasium:Taxi-v4 --trajectories 16 --length 32 --out taxi.json
  npbrs compare taxi.json --env gymnasium:Taxi-v4 --out runs/taxi --setting states \\
      --setting variables:reward_features=variables

A setting is NAME:key=value,key=value (NAME alone: the defaults). Keys: every field of
NPBRSConfig (max_skills, concentration, fixed_mass/fixed_alpha/fixed_kappa (a number or
none), reward_update (map, mala, fixed), birth_proposal (prior, data), map_steps, ...),
its Gamma hyperpriors and soft value iteration as dotted keys (mass_prior.shape,
kappa_prior.rate, soft_vi.discount, soft_vi.inverse_temperature, ...), and the run keys
chains, samples, warmup (defaults: --chains, --samples, --warmup), max_skills_limit,
reward_features, the skills' reward features (default states; npbrs.envs.features):
{maps}, and start, where the chains start: global (default, NPBRS's one skill fitted to
all demonstrations) or per-trajectory (every trajectory on its own skill; needs max_skills
>= the trajectories), to see how fast a setting's moves merge skills. An unknown key
lists the valid ones.

Seed j of every setting is --seed + j (the seed `npbrs segment --seed` takes: a setting
of default model keys reruns as `npbrs segment --seed S`). Writes DIR/comparison.md,
comparison.csv (one row per setting and seed), comparison.json (rows, per-setting
mean/min/max, config, version, wall time) and comparison.png. Hamming is n/a when the
demonstrations carry no true_z. Only the timing columns (wall s, chain-sweeps/s, ESS/s)
depend
on the executor: local (this process with --workers 1, else a pool of processes) or ray
(a local Ray instance of --workers CPUs, or the cluster at --address;
pip install "npbrs[ray]").
""".replace("{maps}", ", ".join(FEATURE_MAPS))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from npbrs.executors import add_executor_arguments

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument(
        "demos",
        metavar="DEMOS",
        help="demonstrations file (.json or .npz), read with the domain of "
        "--env made with the env_params it records (--env-kwargs, when "
        "given, must equal them)",
    )
    add_env_arguments(parser, what="the environment the demonstrations were made in")
    parser.add_argument(
        "--setting",
        action="append",
        dest="settings",
        required=True,
        metavar="NAME:KEY=VALUE,...",
        help=f"an inference setting, repeatable up to {MAX_SETTINGS} times (see below)",
    )
    parser.add_argument("--out", required=True, help="output folder")
    seeds, first, chains = count(1, MAX_SEEDS), seed(), count(1, MAX_CHAINS)
    samples, warmup = count(1, MAX_SWEEPS), count(0, MAX_SWEEPS)
    parser.add_argument(
        "--seeds", type=seeds, default=2, help=with_bounds("seeds per setting (default 2)", seeds)
    )
    parser.add_argument(
        "--seed", type=first, default=0, help=with_bounds("the first seed (default 0)", first)
    )
    parser.add_argument(
        "--chains",
        type=chains,
        default=RUN_KEYS["chains"],
        help=with_bounds("chains of a setting that does not set chains (default 4)", chains),
    )
    parser.add_argument(
        "--samples",
        type=samples,
        default=RUN_KEYS["samples"],
        help=with_bounds(
            "kept sweeps per chain, unless a setting sets samples (default 200)", samples
        ),
    )
    parser.add_argument(
        "--warmup",
        type=warmup,
        default=RUN_KEYS["warmup"],
        help=with_bounds(
            "warmup sweeps per chain, unless a setting sets warmup (default 100)", warmup
        ),
    )
    add_executor_arguments(parser, "the NPBRS jobs")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from npbrs.executors import executor_from_args
    from npbrs.folders import claim

    # Everything is checked before anything runs or is written.
    settings = [
        parse_setting(text, chains=args.chains, samples=args.samples, warmup=args.warmup)
        for text in args.settings
    ]
    check_run(settings, args.seeds, args.seed)
    demos, _ = load_demonstrations_on_env(
        args.demos, args.env, args.env_kwargs, given="--env-kwargs"
    )
    out = Path(args.out)
    with claim(out), executor_from_args(args) as executor:  # refuse a second writer up front
        result = compare(
            demos,
            args.env,
            settings,
            env_params=demos.env_params,
            seeds=args.seeds,
            seed=args.seed,
            executor=executor,
            progress=True,
            description=Path(args.demos).name,
        )
        result.write(out)
    print(result.to_markdown().split("\n## Per run")[0].rstrip())
    print(
        f"\nwrote {out}/comparison.md, comparison.csv, comparison.json, comparison.png "
        f"({result.metadata['wall_seconds']:.1f} s)"
    )
    return 0
