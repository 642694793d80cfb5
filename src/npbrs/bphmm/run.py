"""How `npbrs.bphmm.segment.segment` runs its chains: the run settings, the warmup (growing
K_max when births find every slot in use), the sampling phase (fixed length, or
run-until-converged windows), the progress bar and the choice of the segmentation.

    settings = RunSettings(num_chains=4, num_samples=200, num_warmup=100, seed=0)
    sampling = sample(data, config, init, reference, key, settings, max_skills=40)
    best, score, chain, sweep = best_state(sampling.chains.states)
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, replace
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from npbrs.bphmm.chains import CHAIN_METHODS, ChainRun, init_chains, run_chains
from npbrs.bphmm.convergence import (
    CHECKED,
    ESS_MIN,
    Convergence,
    check_convergence_settings,
    convergence,
)
from npbrs.bphmm.data import with_frozen_statistics
from npbrs.bphmm.kernel import KernelState, NPBRSKernel
from npbrs.bphmm.slots import grow_slots, next_max_skills
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState
from npbrs.errors import InputError, check_choice

__all__ = ["ITERATIVE_STARTS", "STARTS", "RunSettings", "Sampling", "best_state", "sample"]

#: Where iterative mode starts the new demonstrations (`RunSettings.iterative_start`).
ITERATIVE_STARTS = ("new-skill", "known-skills")
#: Where a first (not iterative) run starts its chains: NPBRS's one global skill, or every
#: trajectory on a skill of its own (a deliberately wrong start, to see chains escape).
STARTS = ("global", "per-trajectory")

logger = logging.getLogger("npbrs")


@dataclass(frozen=True, kw_only=True)
class RunSettings:
    """How `npbrs.bphmm.segment.segment` runs NPBRS (validated on construction).

    Attributes:
        num_chains, num_samples, num_warmup, seed: the MCMC run.
        progress_bar: a progress bar over sweeps (on stderr).
        chain_method: ``"vectorized"`` (the chains in one ``jax.vmap``, fastest on a CPU) or
            ``"sequential"`` (see `npbrs.bphmm.chains`).
        block_size: sweeps per compiled call (progress and Ctrl-C granularity).
        max_skills_limit: how far K_max may grow (default 4 x ``config.max_skills``). If
            births still find every slot in use in the second half of the warmup, K_max
            grows (`npbrs.bphmm.slots.next_max_skills`), every chain is re-padded, the growth
            is logged (logger ``"npbrs"``) and recorded in ``run["max_skills_history"]``, and
            the warmup is run again; K_max never changes after the warmup, so every kept
            draw targets one model.
        iterative_start: where iterative mode starts the new demonstrations: ``"new-skill"``
            (default), every one has the known skills and one new skill, the MAP MaxEnt-IRL
            fit to all of them, which takes every step (the first task's start); or
            ``"known-skills"``, every step in the first known skill. The target is the same;
            with few sweeps the start decides much: from "known-skills" a new task's
            behaviour is absorbed into an old skill, whose reward the shared update then
            bends towards it.
        start: where a first (not iterative) run starts: ``"global"`` (NPBRS's one skill,
            the MAP MaxEnt-IRL fit to all demonstrations, taking every step) or
            ``"per-trajectory"`` (every trajectory on its own skill, fitted to it alone;
            needs ``config.max_skills`` >= the number of trajectories). Both are starts of
            the same chain; the second is far from any posterior with few skills, which
            shows how fast a setting's moves merge skills.
        until_rhat, max_sweeps, min_ess: run-until-converged mode when ``until_rhat`` is
            given (in (1, 2]): after the warmup, blocks of ``block_size`` sweeps until
            R-hat(log joint) and R-hat(K+) are at most ``until_rhat`` and both bulk ESS at
            least ``min_ess`` on the last half of the sweeps (at least ``num_samples`` of
            them), or until ``max_sweeps`` sweeps per chain (warmup included, required).
            The first half is discarded as warmup (`npbrs.bphmm.convergence`).
        padded_shape: (rows, steps): pad the data (`npbrs.bphmm.data.pad_data`) so that runs
            on data sets up to that size reuse one compiled sweep (a curriculum pads every
            task to its last task's size). The result has no padding.
    """

    num_chains: int = 4
    num_samples: int = 200
    num_warmup: int = 100
    seed: int = 0
    progress_bar: bool = False
    chain_method: str = "vectorized"
    block_size: int = 25
    max_skills_limit: int | None = None
    iterative_start: str = "new-skill"
    start: str = "global"
    until_rhat: float | None = None
    max_sweeps: int | None = None
    min_ess: float = ESS_MIN
    padded_shape: tuple[int, int] | None = None

    def __post_init__(self):
        for name in ("num_chains", "num_samples"):
            value = getattr(self, name)
            if int(value) < 1:
                raise InputError(f"{name} must be a positive integer, got {value}")
        if int(self.num_warmup) < 0:
            raise InputError(f"num_warmup must be non-negative, got {self.num_warmup}")
        if int(self.block_size) < 1:
            raise InputError(f"block_size must be a positive integer, got {self.block_size}")
        check_choice("iterative_start", self.iterative_start, ITERATIVE_STARTS)
        check_choice("start", self.start, STARTS)
        check_convergence_settings(
            self.until_rhat,
            self.max_sweeps,
            self.min_ess,
            self.num_warmup,
            self.num_samples,
            self.num_chains,
        )
        check_choice("chain_method", self.chain_method, CHAIN_METHODS)


class Sampling(NamedTuple):
    """What `sample` returns. chains: the `ChainRun` of the kept draws; num_warmup: sweeps
    discarded per chain; diagnostics: the `Convergence` of the kept draws, or None when
    there are too few; config: the config sampled (K_max grown or not);
    max_skills_history: K_max of each warmup; compile_seconds: time spent compiling."""

    chains: ChainRun
    num_warmup: int
    diagnostics: Convergence | None
    config: NPBRSConfig
    max_skills_history: list[int]
    compile_seconds: float


def sample(
    data: NPBRSData,
    config: NPBRSConfig,
    init: NPBRSState,
    reference: ArrayLike | None,
    key: jax.Array,
    run: RunSettings,
    max_skills: int,
) -> Sampling:
    """Warm up every chain from ``init`` (re-padded to a larger K_max, up to ``max_skills``,
    and warmed up again while the truncation binds, see `RunSettings.max_skills_limit`),
    then sample (`RunSettings`: fixed length or run-until-converged).

    Args:
        data: `NPBRSData`, the padded demonstrations.
        config: `NPBRSConfig` of the first warmup.
        init: the chains' starting `NPBRSState`.
        reference: int[N, T] reference modes of the rows (-1 where none), or None.
        key: a JAX PRNG key, of the chains and of the re-padding.
        run: `RunSettings`.
        max_skills: how far K_max may grow.

    Raises ``KeyboardInterrupt`` after Ctrl-C during the warmup or before any draw.
    """
    data = with_frozen_statistics(data, init)
    kernel = NPBRSKernel(
        data,
        config,
        init_state=init,
        record_latents=False,
        reference_modes=reference,
        record_modes=True,
    )
    num_chains, num_warmup = int(run.num_chains), int(run.num_warmup)
    key_chains, key_grow = jax.random.split(key)
    states = init_chains(kernel, key_chains, num_chains, num_warmup)
    total = num_warmup + int(run.num_samples) if run.until_rhat is None else int(run.max_sweeps)
    bar = _progress_bar(total) if run.progress_bar else None
    history = [config.max_skills]
    compile_seconds = 0.0
    try:
        while True:
            warm = run_chains(
                kernel,
                states,
                num_warmup,
                block_size=run.block_size,
                chain_method=run.chain_method,
                progress=bar,
                keep_draws=False,
            )
            compile_seconds += warm.compile_seconds
            if warm.interrupted:
                raise KeyboardInterrupt
            if not _needs_more_slots(warm, num_warmup) or config.max_skills >= max_skills:
                break
            # Births still found every slot in use late in the warmup: the truncation binds.
            grown = min(next_max_skills(config.max_skills), max_skills)
            logger.warning(
                "NPBRS: births found all K_max = %d skill slots in use in the second half of "
                "the warmup; re-padding to K_max = %d and warming up again",
                config.max_skills, grown,
            )  # fmt: skip
            config = replace(config, max_skills=grown)
            key_grow, key_pad, key_chains = jax.random.split(key_grow, 3)
            chains = warm.states.chain
            padded = [
                grow_slots(k, jax.tree.map(lambda x, c=c: x[c], chains), data, config)
                for c, k in enumerate(jax.random.split(key_pad, num_chains))
            ]
            padded = jax.tree.map(lambda *xs: jnp.stack(xs), *padded)
            data = with_frozen_statistics(
                data._replace(frozen_modes=None, frozen_steps=None),
                jax.tree.map(lambda x: x[0], padded),
            )
            kernel = NPBRSKernel(
                data, config, record_latents=False, reference_modes=reference, record_modes=True
            )
            states = init_chains(kernel, key_chains, num_chains, num_warmup, init_states=padded)
            history.append(grown)
            if bar is not None:
                bar.grow(num_warmup)
        sampled, warmup_kept, diagnostics = _sample(
            kernel,
            warm.states,
            num_warmup,
            int(run.num_samples),
            run.until_rhat,
            run.max_sweeps,
            run.min_ess,
            run.block_size,
            run.chain_method,
            bar,
        )
        compile_seconds += sampled.compile_seconds
    finally:
        if bar is not None:
            bar.close()
    if sampled.num_sweeps == 0:
        raise KeyboardInterrupt
    return Sampling(sampled, warmup_kept, diagnostics, config, history, compile_seconds)


def _sample(
    kernel,
    states,
    num_warmup: int,
    num_samples: int,
    until_rhat,
    max_sweeps,
    min_ess,
    block_size: int,
    chain_method: str,
    bar,
):
    """The sampling phase: (`ChainRun` of the kept draws, sweeps discarded per chain,
    `Convergence` of the kept draws or None when there are too few).

    Fixed length (``until_rhat`` None): ``num_samples`` sweeps after the warmup, all kept.
    Run-until-converged: blocks of ``block_size`` sweeps; after each, the draws of the last
    half of all sweeps so far (never fewer discarded than ``num_warmup``) are checked, and
    sampling stops when they pass (`Convergence.passes` with ``until_rhat`` and ``min_ess``,
    at least ``num_samples`` of them) or when ``max_sweeps`` sweeps per chain are done. The
    discarded first half is a longer warmup: the chains started far from the posterior.
    """
    if until_rhat is None:
        run = run_chains(
            kernel,
            states,
            num_samples,
            block_size=block_size,
            chain_method=chain_method,
            progress=bar,
        )
        checked = run.draws if run.num_sweeps >= 4 else None
        return run, num_warmup, None if checked is None else convergence(checked)
    runs, done, diagnostics = [], num_warmup, None
    while done < max_sweeps:
        run = run_chains(
            kernel,
            states,
            min(block_size, max_sweeps - done),
            block_size=block_size,
            chain_method=chain_method,
            progress=bar,
        )
        states, done = run.states, done + run.num_sweeps
        runs.append(run)
        if run.interrupted:
            break
        keep = _kept(done, num_warmup)
        if keep >= max(num_samples, 4):  # only the checked draws, not every trajectory's
            diagnostics = convergence(
                {name: _last(keep, *[r.draws[name] for r in runs]) for name in CHECKED}
            )
            if bar is not None:
                bar.convergence(diagnostics)
            if diagnostics.passes(until_rhat, min_ess):
                break
    window = _window(runs, done, num_warmup)
    if diagnostics is None and window.num_sweeps >= 4:
        diagnostics = convergence(window.draws)
    return window, done - window.num_sweeps, diagnostics


def _kept(done: int, num_warmup: int) -> int:
    """Sweeps per chain run-until-converged keeps: the last half, after the warmup."""
    return done - max(num_warmup, done // 2)


def _last(keep: int, *blocks):
    joined = np.concatenate(blocks, axis=1)
    return joined[:, joined.shape[1] - keep :]


def _window(runs, done: int, num_warmup: int):
    """The runs' kept sweeps (`_kept`) as one `ChainRun`."""
    keep = _kept(done, num_warmup)
    return runs[-1]._replace(
        draws=jax.tree.map(partial(_last, keep), *[r.draws for r in runs]),
        info=jax.tree.map(partial(_last, keep), *[r.info for r in runs]),
        num_sweeps=keep,
        interrupted=any(r.interrupted for r in runs),
        compile_seconds=sum(r.compile_seconds for r in runs),
    )


def _needs_more_slots(warm, num_warmup: int) -> bool:
    """Were births blocked (every slot in use) in the second half of the warmup?

    Early births fill free slots while the single starting skill is split up, so blocked
    births in the first half are expected; in the second half they mean K+ keeps pressing
    against K_max.
    """
    if num_warmup == 0 or not warm.info:
        return False
    blocked = np.asarray(warm.info.births_blocked)  # [chain, sweep]
    return bool(blocked[:, num_warmup // 2 :].sum() > 0)


class _Progress:
    """The sweeps bar on stderr: says when the sweep is being compiled, shows sweeps/s
    measured on compiled blocks only and, in run-until-converged mode, the last R-hats."""

    def __init__(self, total: int):
        from tqdm import tqdm

        self.bar = tqdm(
            total=total,
            desc="NPBRS sweeps",
            unit="sweep",
            file=sys.stderr,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} {postfix}",
        )
        self.compiling_since = None
        self.last = time.perf_counter()
        self.rate = None
        self.text = ""

    def compiling(self):
        self.compiling_since = time.perf_counter()
        self.bar.set_description_str("NPBRS compiling the sweep (once per run shape)")

    def update(self, count: int):
        now = time.perf_counter()
        if self.compiling_since is not None:
            self.bar.set_description_str(
                f"NPBRS sweeps (compiled in {now - self.compiling_since:.0f} s)"
            )
            self.compiling_since = None
        else:
            rate = count / max(now - self.last, 1e-9)
            self.rate = rate if self.rate is None else 0.7 * self.rate + 0.3 * rate
        self.last = now
        self._postfix()
        self.bar.update(count)

    def convergence(self, diagnostics):
        self.text = diagnostics.line()
        self._postfix()

    def _postfix(self):
        parts = [] if self.rate is None else [f"{self.rate:.1f} sweeps/s"]
        self.bar.set_postfix_str(
            ", ".join(parts + ([self.text] if self.text else [])), refresh=False
        )

    def grow(self, count: int):
        self.bar.total += count
        self.bar.refresh()

    def close(self):
        self.bar.close()


def _progress_bar(total: int) -> _Progress:
    return _Progress(total)


def best_state(states: KernelState) -> tuple[NPBRSState, float, int, int]:
    """The chosen state: of the chains' best post-warmup states, the highest log joint;
    with its chain and the sweep (1-based, warmup included) that reached it. ``states``: the
    chains' `KernelState`s (leading chain axis)."""
    scores = np.asarray(states.best_score)
    chain = int(np.argmax(scores))
    return (
        jax.tree.map(lambda x: x[chain], states.best),
        float(scores[chain]),
        chain,
        int(np.asarray(states.best_iteration)[chain]),
    )
