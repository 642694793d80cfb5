"""The largest sizes npbrs accepts, shared by the command line and the Python API.

Each bound is far above the dissertation's settings and low enough that what it sizes fits
a 24 GB machine and no count overflows the int32 loop counters of a compiled program (a
larger value used to end in an ``OverflowError`` traceback, a ``MemoryError`` minutes
later, or a silent hang). The products that size an array are bounded as well: learner
curves are seeds x episodes <= 10**7 per arm, demonstrations N x max_steps and synthetic
N x T <= 10**8 steps. NPBRS's own footprint (chains x draws x N x T, N x K^2 per chain)
depends on the data; `npbrs.bphmm.footprint` estimates it.

    check_int("seeds", seeds, 1, MAX_SEEDS)
    check_seeds(seeds, seed)            # seed .. seed + seeds - 1 are all 32-bit
"""

from __future__ import annotations

import numbers

from npbrs.errors import InputError

__all__ = [
    "SEED_MAX",
    "MAX_SEEDS",
    "MAX_EPISODES",
    "MAX_STEPS",
    "MAX_DEMOS",
    "MAX_CHAINS",
    "MAX_SWEEPS",
    "MAX_SKILLS",
    "MAX_TRAJECTORIES",
    "MAX_LENGTH",
    "MAX_TOTAL_STEPS",
    "MAX_OPTION_STEPS",
    "check_int",
    "check_counts",
    "check_seeds",
]

#: Seeds are 32-bit: `jax.random.key` keeps the low 32 bits (2**32 is seed 0 again) and
#: vectorized seeds are uint32.
SEED_MAX = 2**32 - 1
#: Learner seeds per arm (the dissertation: 10).
MAX_SEEDS = 100
#: Learning episodes per run (the curriculum: 1500); seeds x episodes <= 10**7.
MAX_EPISODES = 100_000
#: Episode cap, in primitive steps (default 1000): a rollout records this many per episode.
MAX_STEPS = 10_000
#: Demonstrations per task (the dissertation: 1000); x MAX_STEPS <= 10**8 recorded steps.
MAX_DEMOS = 10_000
#: NPBRS chains (vectorized: each one holds its own state).
MAX_CHAINS = 64
#: NPBRS sweeps per chain (warmup, kept draws, run-until-converged cap).
MAX_SWEEPS = 1_000_000
#: K_max, NPBRS's skill slots (default 10).
MAX_SKILLS = 1000
#: Synthetic demonstrations: trajectories, actions each, and their product.
MAX_TRAJECTORIES = 100_000
MAX_LENGTH = 100_000
MAX_TOTAL_STEPS = 10**8
#: An option runs at most this many primitive steps (default 100).
MAX_OPTION_STEPS = 10_000


def check_int(name: str, value: object, low: int, high: int) -> int:
    """``value`` as an int, or an `InputError` unless it is an integer (not a bool) in
    [low, high]."""
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Integral)
        or not (low <= value <= high)
    ):
        raise InputError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return int(value)


def check_counts(owner: object, bounds: dict[str, int], low: int = 1) -> None:
    """`check_int` on each attribute ``name`` of ``owner`` against [low, bounds[name]] (a
    config's counts, checked in its ``__post_init__``)."""
    for name, high in bounds.items():
        check_int(name, getattr(owner, name), low, high)


def check_seeds(seeds: int, seed: object) -> None:
    """Seeds ``seed .. seed + seeds - 1`` (``seeds`` >= 1, checked by the caller against its
    own bound) must all be 32-bit seeds (`SEED_MAX`)."""
    check_int("seed", seed, 0, SEED_MAX)
    if seed + seeds - 1 > SEED_MAX:
        raise InputError(
            f"seeds {seed}..{seed + seeds - 1} pass SEED_MAX = {SEED_MAX}: give a smaller seed"
        )
