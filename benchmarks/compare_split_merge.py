"""Birth/death alone against birth/death + split-merge, with `npbrs compare`.

    python benchmarks/compare_split_merge.py --out models/split-merge [--seeds 5] [--seed 0]

Writes the two benchmark problems of `bench_npbrs.py` as demonstrations files (with their
true segmentations) and runs `npbrs compare` on each, 4 chains x (100 + 200) sweeps, the
same sampler seeds for every setting:

- ``paper`` (four-rooms, 3 skills, 16 x 128): ``bd`` (birth/death and flips, the default
  moves) and ``sm`` (4 split-or-merge proposals a sweep), each from NPBRS's start (one
  global skill) and from every trajectory on its own skill (``-own``); K_max 16 in all four,
  so that the model is the same and the second start fits;
- ``curriculum`` (code-game-world, 3 skills, 1000 x 60): ``bd`` and ``sm`` from the global
  start (a skill per trajectory would need K_max 1000).

``--seed S`` > 0 writes into ``PROBLEM-from-seed-S`` (more seeds beside an earlier run).
Each comparison's folder holds comparison.md/.csv/.json/.png (ESS per second of the log
joint and of K+, R-hat, K+, Hamming, elpd_loo per run).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np

from npbrs.cli import main as npbrs
from npbrs.demos import Demonstrations, save_demonstrations

PAPER = [
    "bd:max_skills=16",
    "sm:max_skills=16,split_merge_per_sweep=4",
    "bd-own:max_skills=16,start=per-trajectory",
    "sm-own:max_skills=16,split_merge_per_sweep=4,start=per-trajectory",
]
CURRICULUM = ["bd", "sm:split_merge_per_sweep=4"]


def _bench():
    """`bench_npbrs.py` beside this file, for its problem definitions."""
    path = Path(__file__).with_name("bench_npbrs.py")
    spec = importlib.util.spec_from_file_location("bench_npbrs", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_problem(name: str, path: Path, data_seed: int = 0) -> Path:
    domain, _, demos = _bench()._problem(name, data_seed)
    save_demonstrations(
        path,
        Demonstrations(
            env=domain.name,
            env_params=dict(domain.params),
            trajectories=demos.trajectories,
            true_z=np.asarray(demos.true_modes),
        ),
    )
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0, help="the first sampler seed")
    parser.add_argument(
        "--problems", nargs="+", default=["paper", "curriculum"], choices=("paper", "curriculum")
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.problems:
        demos = write_problem(name, args.out / f"{name}_demos.npz")
        settings = PAPER if name == "paper" else CURRICULUM
        env = "four-rooms" if name == "paper" else "code-game-world"
        folder = name if args.seed == 0 else f"{name}-from-seed-{args.seed}"
        code = npbrs(
            [
                "compare",
                str(demos),
                "--env",
                env,
                "--seeds",
                str(args.seeds),
                "--seed",
                str(args.seed),
                "--out",
                str(args.out / folder),
                *[a for s in settings for a in ("--setting", s)],
            ]
        )
        if code:
            return code
    return 0


if __name__ == "__main__":
    sys.exit(main())
