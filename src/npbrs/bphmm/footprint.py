"""How much memory an NPBRS run will need, estimated before it starts, and whether the
machine has it.

    need = segment_footprint(num_trajectories=N, max_length=T, max_skills=K, num_chains=C,
                             num_draws=D)
    check_footprint(need, "--chains, --samples")    # InputError when it will not fit

The estimate (`segment_footprint`) adds what `npbrs.bphmm.segment.segment` and the writing
of its results hold at their peak:

- a fixed `BASE_BYTES`: Python, JAX, ArviZ and the compilation of the sweep;
- the kept draws, from sampling to the end: the modes of every draw of every chain as int8
  (N x T) and three per-trajectory numbers, on the device and on the host;
- then the largest of three phases that follow one another:
  sampling -- per chain (vectorized chains are all in memory at once) the N-sized arrays
  of the state and of a sweep's temporaries: transition weights eta (N x K x K, about 25
  live copies), emission tables and forward messages (N x T x K), the modes (N x T), and
  the 25 draws a compiled block buffers; the segmentation posterior -- its
  co-segmentation compares the modes of every draw at every pair of steps of up to 16
  trajectories (draws x 16 x T x T bytes: on long trajectories the largest term of all);
  and ``segments.json``, about 1 kB per step as Python objects while it is encoded.

K is the largest K_max the run may reach (its ``max_skills_limit``). Measured: the peak
resident set size (``/usr/bin/time``, CPU, x64 off, no compilation cache) of
``npbrs segment --warmup 0`` on four-rooms, N x T from 10**5 x 1 to 20 x 1000, K 10 to 30,
1 to 4 chains, 2 to 200 draws, 1.4 to 4.7 GB: the estimate was 1.01 to 1.05 times the
measured peak on the seven runs its coefficients were fitted to, and 0.996 to 1.12 times
it on three held out (``tests/test_bounds.py`` keeps the table). It is a guard for the
order of magnitude, not an exact account: other platforms, x64 or a warm compilation
cache (200-300 MB less) move it by some tens of percent.
"""

from __future__ import annotations

import os
from pathlib import Path

from npbrs.errors import InputError

__all__ = ["BASE_BYTES", "segment_footprint", "available_memory", "check_footprint", "format_bytes"]

#: Python, JAX, ArviZ and one compilation of the sweep (1.25 to 1.3 GB measured).
BASE_BYTES = int(1.3 * 2**30)
#: Per chain and trajectory, bytes per K^2: eta, float32, about 25 live copies at the peak
#: (the state, the best state, a sweep's proposals and batched forward passes).
_PER_K2 = 100
#: Per chain and step, bytes per skill slot: emission tables and forward messages (float32).
_PER_TK = 70
#: Per chain and step: the modes (int32) and the data, a few copies.
_PER_T = 40
#: Draws a compiled block buffers per chain (`npbrs.bphmm.chains`, ``block_size``).
_BLOCK = 25
#: Trajectories whose co-segmentation is kept (`MAX_COSEGMENTATION_ROWS`).
_COSEGMENTED = 16
#: ``segments.json`` as Python objects while it is encoded: per trajectory and per step.
_JSON_TRAJECTORY, _JSON_STEP = 2000, 1000
#: Linux's account of the memory free for new allocations.
MEMINFO = Path("/proc/meminfo")


def segment_footprint(
    num_trajectories: int, max_length: int, max_skills: int, num_chains: int, num_draws: int
) -> int:
    """Estimated peak bytes of `segment` and its outputs on N = ``num_trajectories``
    (previous ones included) of up to T = ``max_length`` actions, with K_max up to
    ``max_skills``, ``num_chains`` vectorized chains and ``num_draws`` draws kept per chain
    (with ``until_rhat``: every sweep after the warmup up to ``max_sweeps``, which it
    holds).

    The kept draws stay in memory from sampling to the end; on top of them the peak is the
    largest of three phases, which follow each other (their arrays are freed in between):
    sampling, the segmentation posterior and the encoding of ``segments.json``."""
    n, t, k = int(num_trajectories), int(max_length), int(max_skills)
    chains, draws = int(num_chains), int(num_draws)
    per_draw = n * (t + 12)  # int8 modes; int32 skills, segments; float32 log-likelihood
    recorded = 2 * chains * draws * per_draw + 8 * chains * draws * n  # + host, float64 copies
    chain = n * (_PER_K2 * k * k + _PER_TK * t * k + _PER_T * t) + _BLOCK * per_draw
    rows = min(n, _COSEGMENTED)
    posterior = chains * draws * rows * t * t + 12 * rows * t * t  # bool pairs; float64 mean
    written = n * (_JSON_TRAJECTORY + _JSON_STEP * t)
    return BASE_BYTES + recorded + max(chains * chain, posterior, written)


def available_memory() -> int:
    """Bytes this process may still allocate: ``MemAvailable`` of ``/proc/meminfo`` (Linux:
    free memory plus the caches the kernel can drop), else the physical memory."""
    try:
        for line in MEMINFO.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def format_bytes(count: float) -> str:
    """``1.5 GB``, ``320 MB`` (powers of 1024)."""
    for unit, size in (("TB", 2**40), ("GB", 2**30), ("MB", 2**20)):
        if count >= size:
            return f"{count / size:.1f} {unit}"
    return f"{count / 2**10:.0f} kB"


def check_footprint(need: int, reduce: str) -> None:
    """Raise an `InputError` naming the estimate, the available memory and ``reduce`` (what
    to make smaller) when ``need`` bytes exceed `available_memory`."""
    room = available_memory()
    if need > room:
        raise InputError(
            f"this run would need about {format_bytes(need)} of memory "
            f"(estimated), more than the {format_bytes(room)} available; "
            f"reduce {reduce}"
        )
