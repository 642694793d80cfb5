"""`NPBRSKernel`: the NPBRS sweep as a `numpyro.infer.mcmc.MCMCKernel`.

    kernel = NPBRSKernel(data, config)
    mcmc = numpyro.infer.MCMC(kernel, num_warmup=100, num_samples=200, num_chains=4,
                              chain_method="sequential")
    mcmc.run(jax.random.key(0))
    draws = mcmc.get_samples(group_by_chain=True)      # dict of [chain, draw, ...] arrays
    stats = mcmc.get_extra_fields(group_by_chain=True)  # per-move proposals / acceptances
    idata = arviz.from_numpyro(mcmc)

One MCMC draw is one sweep. The collected sample is a dict of label-invariant quantities
and the per-trajectory log-likelihood (see `draw_fields`), plus F, eta, z and w when
``record_latents`` is on (small problems); the full chain state (with the emission cache)
stays in the kernel state, which also keeps the post-warmup state of highest log joint
(``best``, NPBRS's choice of segmentation). Every ``chain_method`` works:
``"sequential"``, ``"vectorized"`` (the kernel batches itself), a callable such as
``jax.vmap``, and ``"parallel"`` with one device per chain (NumPyro falls back to
sequential otherwise).

ArviZ reads the run through the kernel's ``model``: the recorded ``log_likelihood`` is the
model's deterministic site of that name, so ``az.from_numpyro(mcmc)`` substitutes it and
its ``log_likelihood`` group (observed site ``actions``, dims ``chain, draw, trajectory``)
is the chain's own, with or without ``record_latents``.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpyro
from jax.typing import ArrayLike
from numpyro.infer.mcmc import MCMCKernel

from npbrs.bphmm.data import initial_state
from npbrs.bphmm.likelihood import collapsed_log_joint, trajectory_log_likelihoods
from npbrs.bphmm.model import npbrs_model
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState, SweepInfo
from npbrs.bphmm.sweep import sweep
from npbrs.errors import InputError

__all__ = [
    "NPBRSKernel",
    "KernelState",
    "confusion_counts",
    "draw_fields",
    "kernel_step",
    "segments_per_trajectory",
]


class KernelState(NamedTuple):
    """draw: the collected sample (dict); info: the sweep's `SweepInfo`; chain: the state;
    best: the post-warmup state of highest `collapsed_log_joint` so far (``best_score``),
    reached by sweep ``best_iteration`` (1-based, warmup included); iteration: sweeps done."""

    draw: dict
    info: SweepInfo
    chain: NPBRSState
    best: NPBRSState
    best_score: jax.Array
    best_iteration: jax.Array
    iteration: jax.Array
    rng_key: jax.Array


def segments_per_trajectory(modes: jax.Array, lengths: jax.Array) -> jax.Array:
    """int[N]: the number of maximal runs of one mode in each trajectory (``modes`` int[N, T],
    ``lengths`` int[N])."""
    t = jnp.arange(modes.shape[1])
    changes = (modes[:, 1:] != modes[:, :-1]) & (t[None, 1:] < lengths[:, None])
    return 1 + jnp.sum(changes, axis=1)


def confusion_counts(
    modes: jax.Array, reference_modes: jax.Array, num_skills: int, num_reference: int
) -> jax.Array:
    """int32[K, K_ref]: how often mode k was drawn where the reference has mode r (``modes``,
    ``reference_modes`` int[N, T], -1 where not counted)."""
    valid = (modes >= 0) & (reference_modes >= 0)
    index = jnp.where(valid, modes * num_reference + reference_modes, num_skills * num_reference)
    counts = jnp.bincount(index.ravel(), length=num_skills * num_reference + 1)
    return counts[:-1].reshape(num_skills, num_reference).astype(jnp.int32)


def draw_fields(
    state: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    record_latents: bool = True,
    reference_modes: jax.Array | None = None,
    num_reference: int = 0,
    record_modes: bool = False,
) -> dict:
    """What one draw records: the state's log joint (eta integrated out, `collapsed_log_joint`:
    a sweep leaves it in ``state.log_joint``), K+, skills and segments per trajectory,
    hyperparameters, the per-trajectory log-likelihood log p(a_i | s_i, f_i, eta_i, w)
    (`npbrs.bphmm.likelihood.trajectory_log_likelihoods`); F (as int8 0/1, so that
    summaries can average it), eta, z and w when ``record_latents``; z alone (as int8) when
    ``record_modes`` (for the segmentation posterior); the confusion counts against
    ``reference_modes`` (int[N, T], values < ``num_reference``) when given."""
    active = jnp.any(state.features, axis=0)
    fields = {
        "log_joint": state.log_joint,
        "num_skills": jnp.sum(active).astype(jnp.int32),
        "skills_per_trajectory": jnp.sum(state.features, axis=1).astype(jnp.int32),
        "segments_per_trajectory": segments_per_trajectory(state.modes, data.lengths),
        "mass": state.mass,
        "alpha": state.alpha,
        "kappa": state.kappa,
        "log_likelihood": trajectory_log_likelihoods(
            state.log_policies, data, state.features, state.transition_weights
        ),
    }
    if record_latents:
        fields.update(
            features=state.features.astype(jnp.int8),
            modes=state.modes,
            transition_weights=state.transition_weights,
            reward_weights=state.reward_weights,
        )
    elif record_modes:
        fields["modes"] = state.modes.astype(jnp.int8)
    if reference_modes is not None:
        fields["confusion"] = confusion_counts(
            state.modes, reference_modes, state.features.shape[1], num_reference
        )
    return fields


@partial(jax.jit, static_argnames=("config", "record_latents", "num_reference", "record_modes"))
def _start(
    chain: NPBRSState,
    data: NPBRSData,
    config: NPBRSConfig,
    record_latents: bool,
    reference_modes,
    num_reference: int,
    record_modes: bool,
):
    """A chain's starting state with its recorded log joint, and its draw (one program)."""
    chain = chain._replace(log_joint=collapsed_log_joint(chain, data, config))
    return chain, draw_fields(
        chain, data, config, record_latents, reference_modes, num_reference, record_modes
    )


@partial(jax.jit, static_argnames=("config", "record_latents", "num_reference", "record_modes"))
def kernel_step(
    state: KernelState,
    data: NPBRSData,
    config: NPBRSConfig,
    num_warmup: ArrayLike,
    record_latents: bool,
    reference_modes: jax.Array | None,
    num_reference: int,
    record_modes: bool = False,
) -> KernelState:
    """One sweep of one chain, with the draw's fields and the best-state bookkeeping
    (``num_warmup`` int[], traced; ``reference_modes`` int[N, T] as in `draw_fields`)."""
    rng_key, key_sweep = jax.random.split(state.rng_key)
    chain, info = sweep(key_sweep, state.chain, data, config)
    iteration = state.iteration + 1
    draw = draw_fields(
        chain, data, config, record_latents, reference_modes, num_reference, record_modes
    )
    score = draw["log_joint"]
    better = (iteration > num_warmup) & (
        (score > state.best_score) | (state.iteration <= num_warmup)
    )
    best = jax.tree.map(lambda new, old: jnp.where(better, new, old), chain, state.best)
    best_score = jnp.where(better, score, state.best_score)
    best_iteration = jnp.where(better, iteration, state.best_iteration)
    return KernelState(draw, info, chain, best, best_score, best_iteration, iteration, rng_key)


class NPBRSKernel(MCMCKernel):
    """Runs one NPBRS sweep per MCMC draw on fixed demonstrations.

    Args:
        data: `NPBRSData` (from `npbrs.bphmm.prepare_data`).
        config: `NPBRSConfig`.
        init_state: optional starting `NPBRSState`; by default each chain starts from
            `initial_state` with its own key (one global skill, prior draws elsewhere).
        record_latents: also collect F, eta, z and w at every draw (memory N*(T + K^2)
            per draw).
        reference_modes: int[N, T] reference segmentation (e.g. the truth of synthetic
            data); each draw then records its confusion counts against it.
        record_modes: collect z (as int8) at every draw even without ``record_latents``
            (memory N*T bytes per draw): what the segmentation posterior of `segment` is
            computed from.
    """

    sample_field = "draw"

    def __init__(
        self,
        data: NPBRSData,
        config: NPBRSConfig,
        init_state: NPBRSState | None = None,
        record_latents: bool = True,
        reference_modes: ArrayLike | None = None,
        record_modes: bool = False,
    ):
        self.data = data
        self.config = config
        self._init_state = init_state
        self.record_latents = bool(record_latents)
        self.record_modes = bool(record_modes) and not self.record_latents
        self.reference_modes = None
        self.num_reference = 0
        if reference_modes is not None:
            reference = jnp.asarray(reference_modes, jnp.int32)
            if reference.shape != data.modes_shape:
                raise InputError(
                    f"reference_modes must have shape {data.modes_shape}, got {reference.shape}"
                )
            real = jnp.arange(data.max_length)[None, :] < data.lengths[:, None]
            self.reference_modes = jnp.where(real, reference, -1)
            self.num_reference = int(jnp.max(self.reference_modes)) + 1
        self._num_warmup = 0

    @property
    def model(self):
        """The NumPyro model this kernel samples, bound to its data and config (no arguments,
        so `arviz.from_numpyro` can trace it after ``mcmc.run(key)``).

        ArviZ substitutes each draw into it. The draw's ``log_likelihood`` replaces the
        model's deterministic site of that name, which is all the observed site ``actions``
        reads, so the log-likelihood ArviZ reports is the chain's. The model is seeded
        because a draw need not record every latent site, and those it lacks must still be
        able to sample (their values do not reach the log-likelihood)."""
        return numpyro.handlers.seed(partial(npbrs_model, self.data, self.config), rng_seed=0)

    @property
    def num_warmup(self) -> int:
        """Warmup sweeps of the current run (set by `init`): the best-state search starts after."""
        return self._num_warmup

    @property
    def default_fields(self):
        return ("draw", "info")

    def init(
        self,
        rng_key: jax.Array,
        num_warmup: int,
        init_params: NPBRSState | None,
        model_args: tuple,
        model_kwargs: dict,
    ) -> KernelState:
        """The kernel state of one chain, or of a batch of chains when ``rng_key`` is a batch
        of keys (``chain_method="vectorized"``; ``init_params`` then batched alike).
        ``model_args``, ``model_kwargs`` are not read (the kernel holds its data)."""
        self._num_warmup = int(num_warmup)
        if _is_key_batch(rng_key):  # chain_method="vectorized": one key per chain
            if init_params is None:
                return jax.vmap(lambda key: self._init_one(key, None))(rng_key)
            return jax.vmap(self._init_one)(rng_key, init_params)
        return self._init_one(rng_key, init_params)

    def _init_one(self, rng_key, init_params):
        key_init, key_run = jax.random.split(rng_key)
        if init_params is not None:
            chain = init_params
        elif self._init_state is not None:
            chain = self._init_state
        else:
            chain = initial_state(key_init, self.data, self.config)
        info = SweepInfo.zeros()
        chain, draw = _start(
            chain,
            self.data,
            self.config,
            self.record_latents,
            self.reference_modes,
            self.num_reference,
            self.record_modes,
        )
        return KernelState(
            draw, info, chain, chain, draw["log_joint"], jnp.int32(0), jnp.int32(0), key_run
        )

    def sample(self, state: KernelState, model_args: tuple, model_kwargs: dict) -> KernelState:
        def step(one):
            return kernel_step(
                one,
                self.data,
                self.config,
                self._num_warmup,
                self.record_latents,
                self.reference_modes,
                self.num_reference,
                self.record_modes,
            )

        return jax.vmap(step)(state) if jnp.ndim(state.iteration) else step(state)

    def get_diagnostics_str(self, state: KernelState) -> str:
        draw = state.draw
        if jnp.ndim(draw["log_joint"]):  # a batch of chains
            return f"log joint {float(jnp.mean(draw['log_joint'])):.1f} (mean of chains)"
        return f"K+ {int(draw['num_skills'])}, log joint {float(draw['log_joint']):.1f}"


def _is_key_batch(rng_key) -> bool:
    """Is ``rng_key`` a batch of PRNG keys (typed keys of rank 1, or raw uint32[C, 2])?"""
    if jax.dtypes.issubdtype(rng_key.dtype, jax.dtypes.prng_key):
        return rng_key.ndim == 1
    return rng_key.ndim == 2
