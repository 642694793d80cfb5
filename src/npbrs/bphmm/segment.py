"""`segment()`: NPBRS on a set of demonstrations, several chains, the chosen segmentation.

    problem = SegmentProblem(trajectories, mdp, features)
    result = segment(problem, NPBRSConfig(), RunSettings(num_chains=4))
    result.num_skills, result.modes[i], result.skill_log_policies
    idata = result.to_inference_data()          # arviz.InferenceData, label-invariant
    result.save("out/")                         # JSON + npz + netCDF, no pickles
    later = segment(SegmentProblem(new_trajectories, mdp, features,
                                   previous_trajectories=trajectories), previous=result)

The chosen state is the post-warmup draw of highest log joint across all chains (NPBRS's
choice). In iterative mode (``previous``), the previous trajectories come first, keep their
feature rows and modes (frozen), and still count in the IBP counts and in the reward
updates of their skills; the previous skills seed the skill set with their slot labels, so
new segments of a shared skill take the previous label.

The result and its files are `npbrs.bphmm.result`; the warmup, the sampling phase and the
run settings `npbrs.bphmm.run`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.convergence import RHAT_MAX
from npbrs.bphmm.data import initial_state, own_skills, prepare_data
from npbrs.bphmm.result import (
    PER_TRAJECTORY_DRAWS,
    SegmentationResult,
    config_from_dict,
    hamming_distance,
)
from npbrs.bphmm.run import ITERATIVE_STARTS, STARTS, RunSettings, best_state, sample
from npbrs.bphmm.segmentation_posterior import (
    cosegmentation,
    cosegmentation_rows,
    switch_probabilities,
)
from npbrs.bphmm.slots import grow_slots
from npbrs.bphmm.state import NPBRSConfig, NPBRSData, NPBRSState
from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.rl.trajectories import Trajectories, concatenate_trajectories

__all__ = [
    "ITERATIVE_STARTS",
    "STARTS",
    "RunSettings",
    "SegmentProblem",
    "SegmentationResult",
    "segment",
    "hamming_distance",
    "config_from_dict",
]


@dataclass(frozen=True, eq=False)
class SegmentProblem:
    """What `segment` segments (validated on construction).

    Attributes:
        trajectories: the (new) demonstrations.
        mdp: the skills' dynamics (its rewards and terminal set are not used by the
            emissions; pass an MDP without terminal states for segments that end anywhere).
        features: float[S, d] reward features phi.
        reference_modes: int[N, T] reference segmentation of ``trajectories`` (e.g. the
            truth of synthetic data) for Hamming distances, or None.
        domain: a description of the MDP stored with the result (name, parameters), or None.
        previous_trajectories: in iterative mode (`segment`'s ``previous``), the
            demonstrations the previous result segmented; they come first, frozen (unused
            without ``previous``).
    """

    trajectories: Trajectories
    mdp: TabularMDP
    features: jax.Array
    reference_modes: np.ndarray | None = None
    domain: dict | None = None
    previous_trajectories: Trajectories | None = None

    def __post_init__(self):
        if self.reference_modes is not None:
            shape = np.shape(self.reference_modes)
            if shape != tuple(self.trajectories.actions.shape):
                raise InputError(
                    f"reference_modes must have shape {tuple(self.trajectories.actions.shape)}, "
                    f"got {shape}"
                )


def _pad_modes(modes: np.ndarray, length: int) -> np.ndarray:
    return np.pad(modes, ((0, 0), (0, length - modes.shape[1])), constant_values=-1)


def _check_previous(
    problem: SegmentProblem, previous: SegmentationResult, config: NPBRSConfig | None
) -> NPBRSConfig:
    """Check iterative mode's inputs; the config it runs (the previous one by default)."""
    if problem.previous_trajectories is None:
        raise InputError(
            "iterative mode needs previous_trajectories, the demonstrations "
            "the previous result segmented"
        )
    if problem.previous_trajectories.num_trajectories != previous.modes.shape[0]:
        raise InputError(
            f"previous_trajectories has {problem.previous_trajectories.num_trajectories} "
            f"trajectories, the previous result {previous.modes.shape[0]}"
        )
    domain = problem.domain
    if domain is not None and previous.domain and previous.domain != domain:
        raise InputError(f"the previous result was made on {previous.domain}, not on {domain}")
    config = previous.config if config is None else config
    if config.max_skills < previous.features.shape[1]:
        raise InputError(
            f"iterative mode cannot shrink K_max: the previous result has "
            f"{previous.features.shape[1]} skill slots, the config {config.max_skills}"
        )
    return config


def _continued_state(
    key,
    data: NPBRSData,
    config: NPBRSConfig,
    previous: SegmentationResult,
    num_new: int,
    iterative_start: str,
) -> NPBRSState:
    """Iterative mode's starting state: the previous rows as they were, the new rows on a
    new skill or the first known one (``iterative_start``), the previous skills' rewards
    and hyperparameters, then re-padded to ``config.max_skills`` slots."""
    length = data.max_length
    num_padding = data.num_trajectories - previous.modes.shape[0] - num_new
    known = previous.features.any(axis=0)
    previous_slots = previous.features.shape[1]
    new_rows = np.broadcast_to(known, (num_new, previous_slots)).copy()
    weights = np.array(previous.reward_weights, np.float32)
    unused = np.flatnonzero(~known)
    if iterative_start == "new-skill" and unused.size:
        # The new demonstrations start as one new skill, as the first task's do; the
        # chains then move their steps to the known skills where those explain them.
        start_slot = int(unused[0])
        new_rows[:, start_slot] = True
        weights[start_slot] = np.asarray(data.global_weights)  # fit to the new rows
    else:
        start_slot = int(np.flatnonzero(known)[0])
    init_features = np.concatenate(
        [previous.features, new_rows, np.zeros((num_padding, previous_slots), bool)]
    )
    new_modes = np.full((num_new, length), start_slot, np.int32)
    init_modes = np.concatenate(
        [
            _pad_modes(previous.modes, length),
            new_modes,
            np.full((num_padding, length), -1, np.int32),
        ]
    )
    previous_config = replace(config, max_skills=previous_slots)
    key_init, key_pad = jax.random.split(key)
    init = initial_state(
        key_init,
        data,
        previous_config,
        features=init_features,
        modes=init_modes,
        reward_weights=weights,
    )
    init = init._replace(
        mass=jnp.float32(previous.mass),
        alpha=jnp.float32(previous.alpha),
        kappa=jnp.float32(previous.kappa),
    )
    return grow_slots(key_pad, init, data, config)  # a larger K_max than before


def segment(
    problem: SegmentProblem,
    config: NPBRSConfig | None = None,
    run: RunSettings | None = None,
    previous: SegmentationResult | None = None,
) -> SegmentationResult:
    """Segment demonstrations into skills with NPBRS.

    Args:
        problem: `SegmentProblem`, the demonstrations, the skills' MDP and reward features
            (and, in iterative mode, the previous result's demonstrations).
        config: `NPBRSConfig` (defaults; in iterative mode, the previous result's config).
        run: `RunSettings`, how the chains run (chains, sweeps, seed, start, convergence);
            None: ``RunSettings()``.
        previous: an earlier `SegmentationResult` to continue from (iterative mode); then
            ``problem.previous_trajectories`` must be the demonstrations it segmented.

    ``result.run`` records the kept draws (``num_warmup`` discarded, ``num_samples`` kept per
    chain), R-hat and bulk ESS of the log joint and K+ (``rhat_log_joint``, ...), whether
    they pass (``converged``: R-hat <= ``until_rhat``, or 1.05 for a fixed-length run, and
    ESS >= ``min_ess``), the chosen state's chain and sweep, and the compile seconds.

    Ctrl-C during sampling returns the draws of the blocks finished so far (marked
    ``run["interrupted"]``); during the warmup, or before any draw, it re-raises
    ``KeyboardInterrupt``.
    """
    started = time.perf_counter()
    run = RunSettings() if run is None else run
    trajectories = problem.trajectories
    if previous is not None:
        config = _check_previous(problem, previous, config)
    config = NPBRSConfig() if config is None else config
    if run.start != "global" and previous is not None:
        raise InputError(
            f"start={run.start!r} is for a first run; iterative mode starts from "
            "the previous result (see iterative_start)"
        )
    if run.start == "per-trajectory" and config.max_skills < trajectories.num_trajectories:
        raise InputError(
            f"start='per-trajectory' needs max_skills (K_max) >= the number of trajectories "
            f"({trajectories.num_trajectories}), got {config.max_skills}"
        )
    key = jax.random.key(int(run.seed))
    key_data, key_init, key_run = jax.random.split(key, 3)
    num_new = trajectories.num_trajectories
    reference = None
    if problem.reference_modes is not None:
        reference = np.asarray(problem.reference_modes, np.int32)

    if previous is None:
        all_trajectories = trajectories
        frozen = np.zeros(num_new, bool)
    else:
        all_trajectories = concatenate_trajectories([problem.previous_trajectories, trajectories])
        frozen = np.concatenate([np.ones(previous.modes.shape[0], bool), np.zeros(num_new, bool)])
    padded_shape = run.padded_shape
    if padded_shape is not None and (
        int(padded_shape[0]) < all_trajectories.num_trajectories
        or int(padded_shape[1]) < all_trajectories.max_length
    ):
        raise InputError(
            f"padded_shape {tuple(padded_shape)} is smaller than the data "
            f"({all_trajectories.num_trajectories} trajectories of up to "
            f"{all_trajectories.max_length} steps)"
        )
    data = prepare_data(
        key_data,
        all_trajectories,
        problem.mdp,
        problem.features,
        config,
        frozen=frozen,
        padded_shape=padded_shape,
    )
    length = data.max_length
    num_padding = data.num_trajectories - all_trajectories.num_trajectories
    if reference is not None:
        reference = np.concatenate(
            [
                np.full((int(frozen.sum()), length), -1, np.int32),
                _pad_modes(reference, length),
                np.full((num_padding, length), -1, np.int32),
            ]
        )

    if previous is not None:
        init = _continued_state(key_init, data, config, previous, num_new, run.iterative_start)
    elif run.start == "global":
        # One starting state for every chain (NPBRS's: a global skill fitted to all the
        # demonstrations); the chains part through their own random streams.
        init = initial_state(key_init, data, config)
    else:
        key_init, key_own = jax.random.split(key_init)
        init = initial_state(key_init, data, config, **own_skills(key_own, data, config))

    limit = 4 * config.max_skills if run.max_skills_limit is None else int(run.max_skills_limit)
    if limit < config.max_skills:
        raise InputError(
            f"max_skills_limit ({limit}) must be at least max_skills (K_max = {config.max_skills})"
        )
    sampling = sample(data, config, init, reference, key_run, run, limit)
    config, diagnostics = sampling.config, sampling.diagnostics
    draws, info = sampling.chains.draws, sampling.chains.info
    best, best_score, best_chain, best_sweep = best_state(sampling.chains.states)
    num_real = all_trajectories.num_trajectories
    if num_real < data.num_trajectories or all_trajectories.max_length < data.max_length:
        # strip the padding: the result describes the demonstrations only
        best = best._replace(
            features=best.features[:num_real],
            modes=best.modes[:num_real, : all_trajectories.max_length],
        )
        draws = {
            k: (v[:, :, :num_real] if k in PER_TRAJECTORY_DRAWS else v) for k, v in draws.items()
        }
        draws["modes"] = draws["modes"][:, :, :num_real, : all_trajectories.max_length]
        if reference is not None:
            reference = reference[:num_real, : all_trajectories.max_length]
    # the segmentation posterior, then the per-draw modes go (N*T per draw)
    mode_draws = np.asarray(draws.pop("modes"))
    mode_draws = mode_draws.reshape(-1, *mode_draws.shape[2:])
    lengths = np.asarray(all_trajectories.lengths)
    until_rhat, min_ess = run.until_rhat, run.min_ess
    record = {
        "num_chains": int(run.num_chains),
        "num_samples": int(draws["log_joint"].shape[1]),
        "num_warmup": int(sampling.num_warmup),
        "seed": int(run.seed),
        "chain_method": run.chain_method,
        "num_previous_trajectories": int(frozen.sum()),
        "iterative_start": run.iterative_start if previous is not None else None,
        "max_skills_history": sampling.max_skills_history,
        "births_blocked": int(np.asarray(info.births_blocked).sum()),
        "interrupted": bool(sampling.chains.interrupted),
        "until_rhat": None if until_rhat is None else float(until_rhat),
        "max_sweeps": None if until_rhat is None else int(run.max_sweeps),
        "min_ess": None if until_rhat is None else float(min_ess),
        "converged": diagnostics.passes(RHAT_MAX if until_rhat is None else until_rhat, min_ess)
        if diagnostics
        else False,
        **({k: _finite_or_none(v) for k, v in diagnostics.items()} if diagnostics else {}),
        "chosen": {"chain": best_chain, "sweep": best_sweep},
        "padded_shape": None if padded_shape is None else [int(v) for v in padded_shape],
        "compile_seconds": round(sampling.compile_seconds, 3),
    }
    record["wall_seconds"] = round(time.perf_counter() - started, 3)
    return SegmentationResult(
        config=config,
        run=record,
        features=np.asarray(best.features),
        modes=np.asarray(best.modes),
        reward_weights=np.asarray(best.reward_weights),
        lengths=np.asarray(all_trajectories.lengths),
        frozen=frozen,
        mass=float(best.mass),
        alpha=float(best.alpha),
        kappa=float(best.kappa),
        log_joint=best_score,
        draws=draws,
        proposed=np.asarray(info.proposed),
        accepted=np.asarray(info.accepted),
        reference_modes=reference,
        domain=dict(problem.domain or {}),
        states=np.asarray(all_trajectories.states),
        actions=np.asarray(all_trajectories.actions),
        switch_probabilities=switch_probabilities(mode_draws, lengths).astype(np.float32),
        cosegmentation=cosegmentation(mode_draws, lengths, cosegmentation_rows(frozen)).astype(
            np.float32
        ),
    )


def _finite_or_none(value: float):
    return float(value) if np.isfinite(value) else None
