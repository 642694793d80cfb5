"""The sampler's data, settings and state (NamedTuple pytrees; settings frozen and hashable).

Shapes: N trajectories padded to T actions, K = ``max_skills`` skill slots, S states,
A actions, d reward features. A slot is *active* when some trajectory uses it. Inactive
slots still hold values (reward weights, transition weights) drawn from their prior: the
product-space formulation that keeps every shape fixed through births and deaths.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.irl.maxent import MaxEntConfig
from npbrs.limits import MAX_LENGTH, MAX_SKILLS, MAX_TRAJECTORIES, check_int
from npbrs.rl.soft import SoftVIConfig

__all__ = [
    "GammaPrior",
    "NPBRSConfig",
    "NPBRSData",
    "NPBRSState",
    "MoveInfo",
    "SweepInfo",
    "SweepKeys",
    "MOVES",
    "MAX_SPLIT_MERGE",
]

#: Skill-reward updates: approximate MAP steps (NPBRS), exact MALA, or none (rewards held
#: fixed, e.g. to test the other moves against an exact posterior).
REWARD_UPDATES = ("map", "mala", "fixed")

#: The moves of one sweep, in the order of the recorded counts (`SweepInfo`'s fields); each
#: reports (proposed, accepted) counts.
MOVES = (
    "flip",
    "birth",
    "death",
    "modes",
    "transitions",
    "rewards",
    "alpha",
    "kappa",
    "split",
    "merge",
)

#: Split-or-merge proposals per sweep at most (each is a sequential step of every sweep).
MAX_SPLIT_MERGE = 1000
#: (smallest, largest) of `NPBRSConfig`'s counts: each sizes a loop or an array of every sweep
#: (the birth pool is data_pool_size fits; a window or a subset of trajectories is at most
#: the data), and must fit the int32 counters of the compiled sweep.
COUNTS = {
    "max_skills": (1, MAX_SKILLS),
    "map_steps": (1, 1000),
    "data_window": (1, MAX_LENGTH),
    "data_windows_per_trajectory": (1, 1000),
    "data_pool_size": (1, 10_000),
    "birth_death_per_sweep": (1, MAX_TRAJECTORIES),
    "split_merge_per_sweep": (0, MAX_SPLIT_MERGE),
}


@dataclass(frozen=True)
class GammaPrior:
    """Gamma(shape, rate) prior of a positive hyperparameter."""

    shape: float
    rate: float

    def __post_init__(self):
        if not (self.shape > 0 and self.rate > 0):
            raise InputError(f"Gamma prior needs shape > 0 and rate > 0, got {self}")


@dataclass(frozen=True)
class NPBRSConfig:
    """Model and sampler settings (static under ``jit``).

    Model: ``max_skills`` K_max slots; IBP concentration c; hyperpriors of the IBP mass
    gamma, the transition weight alpha and the stickiness kappa; reward prior
    w_k ~ N(0, ``reward_prior_std``^2 I); the emission's soft value iteration
    (``soft_vi``: discount, inverse temperature).

    Sampler: which hyperparameters are sampled (a value in ``fixed_*`` fixes it), the
    skill-reward update (``"map"``: warm-started MaxEnt-IRL gradient steps to the MAP,
    an approximate Gibbs step as in NPBRS; ``"mala"``: one exact Metropolis-adjusted
    Langevin step; ``"fixed"``: no update), the birth proposal for new skill rewards
    (``"prior"`` or ``"data"``, the data-driven mixture of docs/design.md §7: MAP fits to
    ``data_windows_per_trajectory`` windows of ``data_window`` steps of each trajectory,
    or one shared pool of ``data_pool_size`` windows when that would take more fits), how
    many trajectories propose a birth or death per sweep (``birth_death_per_sweep``: all
    of them up to that many, else a random subset of the non-frozen ones, so a sweep's
    cost stays bounded on curriculum-sized data), how many split-or-merge proposals a sweep
    makes (``split_merge_per_sweep``, 0: none; `npbrs.bphmm.moves.split_merge`), and
    random-walk step sizes.
    """

    max_skills: int = 10
    concentration: float = 1.0
    mass_prior: GammaPrior = GammaPrior(1.0, 1.0)
    alpha_prior: GammaPrior = GammaPrior(1.0, 1.0)
    kappa_prior: GammaPrior = GammaPrior(25.0, 0.5)
    fixed_mass: float | None = None
    fixed_alpha: float | None = None
    fixed_kappa: float | None = None
    reward_prior_std: float = 1.0
    soft_vi: SoftVIConfig = SoftVIConfig(discount=0.9, inverse_temperature=1.0, tolerance=1e-5)
    reward_update: str = "map"
    map_steps: int = 1
    map_learning_rate: float = 0.5
    mala_step_size: float = 0.05
    birth_proposal: str = "data"
    data_window: int = 10
    data_windows_per_trajectory: int = 2
    data_pool_size: int = 64
    data_proposal_std: float = 0.3
    birth_death_per_sweep: int = 16
    split_merge_per_sweep: int = 0
    hyper_step_size: float = 0.4

    def __post_init__(self):
        for name, (low, high) in COUNTS.items():
            check_int(name, getattr(self, name), low, high)
        positive = {
            "concentration": self.concentration,
            "reward_prior_std": self.reward_prior_std,
            "map_learning_rate": self.map_learning_rate,
            "mala_step_size": self.mala_step_size,
            "data_proposal_std": self.data_proposal_std,
            "hyper_step_size": self.hyper_step_size,
        }
        for name in ("fixed_mass", "fixed_alpha", "fixed_kappa"):
            if getattr(self, name) is not None:
                positive[name] = getattr(self, name)
        for name, value in positive.items():
            if not (float(value) > 0 and np.isfinite(value)):
                raise InputError(f"{name} must be positive and finite, got {value}")
        if self.reward_update not in REWARD_UPDATES:
            raise InputError(
                f"reward_update must be one of {', '.join(REWARD_UPDATES)}, "
                f"got {self.reward_update!r}"
            )
        if self.birth_proposal not in ("prior", "data"):
            raise InputError(
                f"birth_proposal must be 'prior' or 'data', got {self.birth_proposal!r}"
            )

    def map_config(self) -> MaxEntConfig:
        """The MaxEnt-IRL settings of the ``"map"`` reward step (constant learning rate)."""
        return MaxEntConfig(
            soft_vi=self.soft_vi,
            learning_rate=self.map_learning_rate,
            decay_rate=0.0,
            tolerance=1e-6,
            max_iterations=self.map_steps,
            prior_std=self.reward_prior_std,
        )


class NPBRSData(NamedTuple):
    """Demonstrations as the sampler sees them.

    Attributes:
        states: int32[N, T + 1]; actions: int32[N, T]; lengths: int32[N] (>= 1).
        frozen: bool[N], trajectories whose feature row and modes stay fixed (iterative
            mode); they still count in the IBP counts and the reward updates.
        birth_pool: float[M, d], centres of the data-driven birth proposal: MAP MaxEnt-IRL
            fits to M windows of the demonstrations (zeros when unused).
        birth_sets: int32[N, W], the pool entries whose mixture is trajectory i's proposal
            (its own windows when the pool is per trajectory, else the whole pool).
        mdp: the skills' MDP (dynamics; its own rewards are unused).
        reward_features: float[S, d], phi in R_k(s) = w_k . phi(s).
        free: int32[N_free], the non-frozen rows in increasing order (`prepare_data` fills
            it; None means every row). The per-trajectory moves (modes, flips, transition
            weights) run on these rows only, so a sweep of iterative mode costs what the
            new demonstrations cost, however many earlier ones are kept.
        present: bool[N], the rows that are demonstrations (None: all of them). Rows that
            are not are padding, so that one compiled sweep serves data sets of different
            sizes: they are frozen, have length 0 and an empty feature row, and the model
            does not count them (N in the IBP is `num_present`).
        frozen_modes, frozen_steps: the frozen rows' `npbrs.bphmm.likelihood.ModeStatistics`
            and step counts float[S, A, K] (`npbrs.bphmm.data.with_frozen_statistics`), so
            that a sweep counts only the free rows; None: counted every sweep.
        global_weights: float[d], the MAP MaxEnt-IRL reward of one skill that takes every
            step of the non-frozen demonstrations (the chain's start, `prepare_data`).
        birth_pool_values: float[S, M], the soft values of the birth pool's rewards (the
            warm start of a data-driven birth's soft value iteration), or None.
    """

    states: jax.Array
    actions: jax.Array
    lengths: jax.Array
    frozen: jax.Array
    birth_pool: jax.Array
    birth_sets: jax.Array
    mdp: TabularMDP
    reward_features: jax.Array
    free: jax.Array | None = None
    present: jax.Array | None = None
    frozen_modes: tuple | None = None
    frozen_steps: jax.Array | None = None
    global_weights: jax.Array | None = None
    birth_pool_values: jax.Array | None = None

    @property
    def num_present(self):
        """N, the number of demonstrations (rows that are not padding): an int, or a traced
        int32 scalar when rows may be padding."""
        if self.present is None:
            return self.states.shape[0]
        return jnp.sum(self.present).astype(jnp.int32)

    @property
    def free_rows(self) -> jax.Array:
        """int32[N_free]: the rows the per-trajectory moves visit (see ``free``)."""
        if self.free is None:
            return jnp.arange(self.states.shape[0], dtype=jnp.int32)
        return self.free

    @property
    def num_trajectories(self) -> int:
        return self.states.shape[0]

    @property
    def max_length(self) -> int:
        return self.actions.shape[1]

    @property
    def modes_shape(self) -> tuple[int, int]:
        return tuple(self.actions.shape)


class NPBRSState(NamedTuple):
    """One state of the chain.

    Attributes:
        features: bool[N, K], F (row i: the skills trajectory i may use).
        transition_weights: float[N, K, K], eta_i[j, k] > 0.
        modes: int32[N, T], z (-1 in the padding).
        reward_weights: float[K, d], w_k.
        log_policies: float[S, A, K], the emission table log pi_k(a | s) of ``reward_weights``
            (a cache, always consistent with them).
        soft_values: float[S, K], the soft values V_k of ``reward_weights`` (a cache: the
            warm start of the next soft value iteration of each slot).
        mass, alpha, kappa: float[] hyperparameters (gamma, alpha, kappa).
        log_joint: float[], the recorded score of the state:
            `npbrs.bphmm.likelihood.collapsed_log_joint` (eta integrated out, unused slots
            left out), refreshed by every sweep.
    """

    features: jax.Array
    transition_weights: jax.Array
    modes: jax.Array
    reward_weights: jax.Array
    log_policies: jax.Array
    soft_values: jax.Array
    mass: jax.Array
    alpha: jax.Array
    kappa: jax.Array
    log_joint: jax.Array


class MoveInfo(NamedTuple):
    """One move's counts in a sweep: proposals and acceptances (int32[], or int32[...] over
    chains and draws)."""

    proposed: jax.Array
    accepted: jax.Array


class SweepInfo(NamedTuple):
    """Diagnostics of one sweep: a `MoveInfo` per move of `MOVES`, by name.

    ``births_blocked`` counts births that found no free slot (K_max exhausted). `proposed`
    and `accepted` stack the moves' counts in `MOVES` order (the recorded arrays).
    """

    flip: MoveInfo
    birth: MoveInfo
    death: MoveInfo
    modes: MoveInfo
    transitions: MoveInfo
    rewards: MoveInfo
    alpha: MoveInfo
    kappa: MoveInfo
    split: MoveInfo
    merge: MoveInfo
    births_blocked: jax.Array

    @classmethod
    def zeros(cls) -> SweepInfo:
        """No proposals, no acceptances: the info of a chain before its first sweep."""
        zero = jnp.int32(0)
        return cls(*(MoveInfo(zero, zero) for _ in MOVES), births_blocked=zero)

    @property
    def moves(self) -> dict[str, MoveInfo]:
        """``{move: MoveInfo}`` in `MOVES` order."""
        return {move: getattr(self, move) for move in MOVES}

    @property
    def proposed(self) -> jax.Array:
        """int32[..., len(MOVES)]: every move's proposals, in `MOVES` order (last axis)."""
        return jnp.stack([move.proposed for move in self.moves.values()], axis=-1)

    @property
    def accepted(self) -> jax.Array:
        """int32[..., len(MOVES)]: every move's acceptances, in `MOVES` order (last axis)."""
        return jnp.stack([move.accepted for move in self.moves.values()], axis=-1)


assert SweepInfo._fields == (*MOVES, "births_blocked")


class SweepKeys(NamedTuple):
    """The subkeys of one sweep, one per move, from ``jax.random.split(key, 8)`` in this
    order (split-merge takes ``jax.random.fold_in(key, 8)``, so that a sweep without it
    draws every other number as before)."""

    flips: jax.Array
    birth_death: jax.Array
    modes: jax.Array
    transitions: jax.Array
    rewards: jax.Array
    mass: jax.Array
    alpha: jax.Array
    kappa: jax.Array

    @classmethod
    def split(cls, key: jax.Array) -> SweepKeys:
        return cls(*jax.random.split(key, len(cls._fields)))
