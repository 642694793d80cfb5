"""Running several `NPBRSKernel` chains in compiled blocks of sweeps.

    states = init_chains(kernel, jax.random.key(0), num_chains=4, num_warmup=100)
    warm = run_chains(kernel, states, 100)                 # warmup: draws discarded
    run = run_chains(kernel, warm.states, 200)              # run.draws: [chain, draw, ...]

`segment()` drives the kernel this way instead of through `numpyro.infer.MCMC` (which runs
the same kernel, see `npbrs.bphmm.kernel`), for three reasons:

- chains are vectorized with one ``jax.vmap``: a sweep is many small array operations whose
  cost on the CPU is mostly per-operation overhead, so four vectorized chains take about
  1.4 times the time of one (``"sequential"`` runs them one after another instead);
- a block of up to ``block_size`` sweeps is one compiled call whatever its length (a
  dynamic trip count into fixed-size buffers), so any number of sweeps costs one
  compilation, a progress bar can move between blocks, and Ctrl-C keeps the finished
  blocks (`ChainRun.interrupted`);
- the caller can look at the warmup before sampling (`segment` grows K_max there).
"""

from __future__ import annotations

import time
from functools import partial
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.kernel import KernelState, NPBRSKernel, kernel_step
from npbrs.bphmm.state import NPBRSState, SweepInfo
from npbrs.errors import InputError
from npbrs.signals import raise_if_interrupted

__all__ = ["CHAIN_METHODS", "ChainRun", "init_chains", "run_chains"]

CHAIN_METHODS = ("vectorized", "sequential")


class ChainRun(NamedTuple):
    """states: the chains' `KernelState`s (leading chain axis); draws: dict of
    [chain, draw, ...] arrays (NumPy); info: `SweepInfo` of [chain, draw, ...] arrays;
    num_sweeps: sweeps done per chain; interrupted: Ctrl-C stopped the run early;
    seconds: wall time; compile_seconds: the part of it spent compiling the block (0 when
    this process had compiled it already)."""

    states: KernelState
    draws: dict
    info: SweepInfo
    num_sweeps: int
    interrupted: bool
    seconds: float = 0.0
    compile_seconds: float = 0.0


# Signatures of the blocks this process has compiled: `run_chains` tells its progress
# object before a call that will compile (far longer than running a block).
_COMPILED: set = set()


def _signature(states, kernel: NPBRSKernel, block_size: int, chain_method: str):
    shapes = jax.tree.map(
        lambda x: (getattr(x, "shape", ()), str(getattr(x, "dtype", type(x)))),
        (states, kernel.data),
    )
    return (
        str(jax.tree.structure((states, kernel.data))),
        str(jax.tree.leaves(shapes)),
        kernel.config,
        kernel.record_latents,
        kernel.record_modes,
        kernel.num_reference,
        block_size,
        chain_method,
    )


def init_chains(
    kernel: NPBRSKernel,
    key: jax.Array,
    num_chains: int,
    num_warmup: int,
    init_states: NPBRSState | None = None,
) -> KernelState:
    """Kernel states of ``num_chains`` chains (leading chain axis), each with its own key.

    ``init_states`` (an `NPBRSState` with a leading chain axis) overrides the kernel's
    starting state, e.g. to continue re-padded chains. key: a JAX PRNG key.
    """
    keys = jax.random.split(key, num_chains)
    chains = []
    for c in range(num_chains):
        start = None if init_states is None else jax.tree.map(lambda x, c=c: x[c], init_states)
        chains.append(kernel.init(keys[c], num_warmup, start, (), {}))
    return jax.tree.map(lambda *xs: jnp.stack(xs), *chains)


class _Progress(Protocol):
    """What `run_chains` tells of its progress (e.g. a ``tqdm`` bar); ``compiling()`` is
    optional (looked up with ``hasattr``)."""

    def update(self, n: int) -> object: ...


@partial(
    jax.jit,
    static_argnames=(
        "config",
        "record_latents",
        "record_modes",
        "num_reference",
        "block_size",
        "chain_method",
    ),
)
def _block(
    states: KernelState,
    count,
    data,
    config,
    num_warmup,
    record_latents,
    record_modes,
    reference_modes,
    num_reference,
    block_size,
    chain_method,
):
    def one_chain(state: KernelState):
        buffers = jax.tree.map(
            lambda x: jnp.zeros((block_size,) + x.shape, x.dtype), (state.draw, state.info)
        )

        def body(i, carry):
            state, buffers = carry
            state = kernel_step(
                state,
                data,
                config,
                num_warmup,
                record_latents,
                reference_modes,
                num_reference,
                record_modes,
            )
            buffers = jax.tree.map(
                lambda buffer, x: buffer.at[i].set(x), buffers, (state.draw, state.info)
            )
            return state, buffers

        return jax.lax.fori_loop(0, count, body, (state, buffers))

    if chain_method == "vectorized":
        return jax.vmap(one_chain)(states)
    return jax.lax.map(one_chain, states)


def run_chains(
    kernel: NPBRSKernel,
    states: KernelState,
    num_sweeps: int,
    *,
    block_size: int = 25,
    chain_method: str = "vectorized",
    progress: _Progress | None = None,
    keep_draws: bool = True,
) -> ChainRun:
    """Run every chain ``num_sweeps`` sweeps from ``states``.

    Args:
        kernel: the `NPBRSKernel` (data, config, what a draw records).
        states: `KernelState`s with a leading chain axis (`init_chains`, or a previous run's).
        num_sweeps: sweeps per chain.
        block_size: sweeps per compiled call (the granularity of progress and of Ctrl-C).
        chain_method: ``"vectorized"`` (one ``jax.vmap``) or ``"sequential"``.
        progress: an object with ``update(n)`` (e.g. a ``tqdm`` bar), told after each block,
            and, if it has one, ``compiling()``, called before a block that will compile.
        keep_draws: collect the draws (off for warmup); the per-sweep info is always kept.

    Returns:
        `ChainRun`; after Ctrl-C or SIGTERM (`npbrs.signals`), the blocks finished so far
        with ``interrupted=True``; the signal stays pending until the caller acknowledges it.
        A block that compiles runs one sweep, so that ``compile_seconds`` is its time less
        one sweep's (measured by the next block).
    """
    if chain_method not in CHAIN_METHODS:
        raise InputError(
            f"chain_method must be one of {', '.join(CHAIN_METHODS)}, got {chain_method!r}"
        )
    started = time.perf_counter()
    draws, infos, done, interrupted = [], [], 0, False
    compile_call = None  # seconds of the call that compiled
    sweep_seconds = 0.0
    try:
        while done < num_sweeps:
            raise_if_interrupted()  # a Ctrl-C whose KeyboardInterrupt was swallowed elsewhere
            count = min(int(block_size), num_sweeps - done)
            signature = _signature(states, kernel, int(block_size), chain_method)
            compiles = signature not in _COMPILED
            if compiles:
                count = 1
                if hasattr(progress, "compiling"):
                    progress.compiling()
            call_started = time.perf_counter()
            states, (block_draws, block_info) = _block(
                states, count, kernel.data, kernel.config, kernel.num_warmup,
                kernel.record_latents, kernel.record_modes, kernel.reference_modes,
                kernel.num_reference,
                int(block_size), chain_method,
            )  # fmt: skip
            infos.append(jax.tree.map(lambda x, n=count: np.asarray(x[:, :n]), block_info))
            if keep_draws:
                draws.append(jax.tree.map(lambda x, n=count: np.asarray(x[:, :n]), block_draws))
            seconds = time.perf_counter() - call_started
            if compiles:
                _COMPILED.add(signature)
                compile_call = seconds
            elif not sweep_seconds:
                sweep_seconds = seconds / count
            done += count
            if progress is not None:
                progress.update(count)
    except KeyboardInterrupt:
        interrupted = True
    compile_seconds = 0.0 if compile_call is None else max(compile_call - sweep_seconds, 0.0)
    return ChainRun(
        states=states,
        draws=_concatenate(draws),
        info=_concatenate(infos),
        num_sweeps=done,
        interrupted=interrupted,
        seconds=time.perf_counter() - started,
        compile_seconds=compile_seconds,
    )


def _concatenate(blocks):
    if not blocks:
        return {}
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *blocks)
