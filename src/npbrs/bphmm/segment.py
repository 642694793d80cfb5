"""`segment()`: NPBRS on a set of demonstrations, several chains, the chosen segmentation.

    result = segment(trajectories, mdp, features, NPBRSConfig(), num_chains=4)
    result.num_skills, result.modes[i], result.skill_log_policies
    idata = result.to_inference_data()          # arviz.InferenceData, label-invariant
    result.save("out/")                         # JSON + npz + netCDF, no pickles
    later = segment(new_trajectories, mdp, features, config, previous=result)

The chosen state is the post-warmup draw of highest log joint across all chains (NPBRS's
choice). In iterative mode (``previous``), the previous trajectories come first, keep their
feature rows and modes (frozen), and still count in the IBP counts and in the reward
updates of their skills; the previous skills seed the skill set with their slot labels, so
new segments of a shared skill take the previous label.
"""

from __future__ import annotations

import errno
import itertools
import logging
import os
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linear_sum_assignment

from npbrs.bphmm.chains import CHAIN_METHODS, init_chains, run_chains
from npbrs.bphmm.convergence import (
    CHECKED,
    ESS_MIN,
    RHAT_MAX,
    check_convergence_settings,
    convergence,
)
from npbrs.bphmm.data import initial_state, own_skills, prepare_data, with_frozen_statistics
from npbrs.bphmm.kernel import NPBRSKernel
from npbrs.bphmm.segmentation_posterior import (
    cosegmentation,
    cosegmentation_rows,
    switch_probabilities,
)
from npbrs.bphmm.slots import grow_slots, next_max_skills
from npbrs.bphmm.state import MOVES, GammaPrior, NPBRSConfig, NPBRSState
from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError, check_choice
from npbrs.io import atomic_save_npz, atomic_write_json, package_version
from npbrs.loading import read_json, read_npz
from npbrs.rl.soft import SoftVIConfig
from npbrs.rl.trajectories import Trajectories, concatenate_trajectories

__all__ = ["SegmentationResult", "segment", "hamming_distance", "config_from_dict"]

SCHEMA_VERSION = 1
#: Where iterative mode starts the new demonstrations (`segment(iterative_start=...)`).
ITERATIVE_STARTS = ("new-skill", "known-skills")
#: Where a first (not iterative) run starts its chains: NPBRS's one global skill, or every
#: trajectory on a skill of its own (a deliberately wrong start, to see chains escape).
STARTS = ("global", "per-trajectory")

logger = logging.getLogger("npbrs")


def hamming_distance(modes, reference, lengths) -> float:
    """Fraction of real steps whose mode differs from ``reference`` after the best one-to-one
    relabelling (Hungarian alignment; unmatched labels count as errors)."""
    modes, reference = np.asarray(modes), np.asarray(reference)
    real = np.arange(modes.shape[1])[None, :] < np.asarray(lengths)[:, None]
    a, b = modes[real], reference[real]
    return _hamming_from_confusion(_confusion(a, b))


def _confusion(a, b) -> np.ndarray:
    table = np.zeros((a.max() + 1, b.max() + 1), np.int64)
    np.add.at(table, (a, b), 1)
    return table


def _hamming_from_confusion(confusion: np.ndarray) -> float:
    total = confusion.sum()
    rows, cols = linear_sum_assignment(-confusion)
    return float(1.0 - confusion[rows, cols].sum() / max(total, 1))


@dataclass
class SegmentationResult:
    """What `segment` returns. Arrays are NumPy; ``draws`` are [chain, draw, ...].

    Attributes:
        config: the `NPBRSConfig` used.
        run: run settings (chains, samples, warmup, seed) and the wall time.
        features: bool[N, K] of the chosen state; modes: int[N, T] (-1 padding);
        reward_weights: float[K, d]; lengths: int[N]; frozen: bool[N].
        mass, alpha, kappa, log_joint: the chosen state's scalars.
        draws: per-draw quantities (log_joint, num_skills, skills/segments per trajectory,
            hyperparameters, confusion counts against a reference when one was given);
            ``log_likelihood`` is float[chain, draw, N], log p(a_i | s_i, f_i, eta_i, w)
            with the modes summed out (the ArviZ ``log_likelihood`` group).
        proposed, accepted: int[chain, draw, len(MOVES)] per-move counts.
        reference_modes: int[N, T] or None.
        domain: optional description of the MDP (name and parameters) for checks on reuse.
        states, actions: the demonstrations segmented (int[N, T + 1], int[N, T]; the ArviZ
            ``observed_data``), or None for a result saved without them.
        switch_probabilities: float[N, T - 1], the posterior probability of a skill switch
            between t and t + 1 (NaN past the length), or None.
        cosegmentation: float[R, T, T], P(z_t = z_u) for the trajectories
            ``cosegmentation_rows`` (the first R moving ones,
            `npbrs.bphmm.segmentation_posterior`), or None.
    """

    config: NPBRSConfig
    run: dict
    features: np.ndarray
    modes: np.ndarray
    reward_weights: np.ndarray
    lengths: np.ndarray
    frozen: np.ndarray
    mass: float
    alpha: float
    kappa: float
    log_joint: float
    draws: dict
    proposed: np.ndarray
    accepted: np.ndarray
    reference_modes: np.ndarray | None = None
    domain: dict = field(default_factory=dict)
    states: np.ndarray | None = None
    actions: np.ndarray | None = None
    switch_probabilities: np.ndarray | None = None
    cosegmentation: np.ndarray | None = None

    @property
    def active_skills(self) -> np.ndarray:
        """int[K+]: the slots some trajectory uses, in slot order."""
        return np.flatnonzero(self.features.any(axis=0))

    @property
    def num_skills(self) -> int:
        return int(self.features.any(axis=0).sum())

    @property
    def num_chains(self) -> int:
        return int(self.draws["log_joint"].shape[0])

    def segments(self, i: int) -> list[tuple[int, int, int]]:
        """Trajectory i's maximal runs as (skill slot, first step, last step + 1)."""
        z = self.modes[i, : int(self.lengths[i])]
        edges = np.flatnonzero(np.diff(z)) + 1
        starts = np.concatenate([[0], edges])
        ends = np.concatenate([edges, [len(z)]])
        return [(int(z[s]), int(s), int(e)) for s, e in zip(starts, ends, strict=True)]

    def skill_log_policies(self, mdp: TabularMDP, features) -> np.ndarray:
        """float[S, A, K]: every slot's soft-VI log-policy (index with `active_skills`)."""
        from npbrs.rl.soft import log_policies

        return np.asarray(log_policies(mdp, features, self.reward_weights, self.config.soft_vi))

    def hamming(self) -> float | None:
        """Hamming distance of the chosen modes to the reference (None without one)."""
        if self.reference_modes is None:
            return None
        return hamming_distance(self.modes, self.reference_modes, self.lengths)

    def hamming_draws(self) -> np.ndarray | None:
        """float[chain, draw] Hamming distances from the recorded confusion counts."""
        if "confusion" not in self.draws:
            return None
        confusion = self.draws["confusion"]
        return np.array([[_hamming_from_confusion(c) for c in chain] for chain in confusion])

    def acceptance_rates(self) -> dict[str, float]:
        """Accepted / proposed per move over all chains and draws (NaN if never proposed)."""
        proposed = self.proposed.sum(axis=(0, 1))
        accepted = self.accepted.sum(axis=(0, 1))
        with np.errstate(invalid="ignore", divide="ignore"):
            rates = accepted / proposed
        return {move: float(r) for move, r in zip(MOVES, rates, strict=True)}

    def switches(self, i: int) -> list[dict]:
        """Trajectory i's skill switches in the chosen state: the step t (a switch between t
        and t + 1), the skills on either side, and the posterior switch probability there
        (None without a segmentation posterior)."""
        found = []
        for (before, _, end), (after, _, _) in itertools.pairwise(self.segments(i)):
            t = end - 1
            probability = None
            if self.switch_probabilities is not None:
                probability = float(self.switch_probabilities[i, t])
            found.append({"step": t, "from": before, "to": after, "probability": probability})
        return found

    @property
    def cosegmentation_rows(self) -> np.ndarray | None:
        """int[R]: the trajectories ``cosegmentation`` holds (`cosegmentation_rows` of the
        frozen mask), or None without it."""
        if self.cosegmentation is None:
            return None
        return cosegmentation_rows(self.frozen)[: len(self.cosegmentation)]

    def to_inference_data(self):
        """`arviz.InferenceData`: label-invariant posterior quantities, move statistics, the
        per-trajectory log-likelihood (group ``log_likelihood``, variable ``actions``, dims
        ``chain, draw, trajectory``; `arviz.loo` and `arviz.waic` read it), the
        demonstrations (``observed_data``) and, in a group ``segmentation``, the switch
        probabilities and co-segmentation matrices."""
        import arviz as az
        import xarray as xr

        posterior = {
            "log_joint": self.draws["log_joint"],
            "num_skills": self.draws["num_skills"],
            "skills_per_trajectory": self.draws["skills_per_trajectory"],
            "segments_per_trajectory": self.draws["segments_per_trajectory"],
        }
        for name in ("mass", "alpha", "kappa"):
            if getattr(self.config, f"fixed_{name}") is None:
                posterior[name] = self.draws[name]
        hamming = self.hamming_draws()
        if hamming is not None:
            posterior["hamming"] = hamming
        with np.errstate(invalid="ignore", divide="ignore"):
            rates = np.where(self.proposed > 0, self.accepted / np.maximum(self.proposed, 1),
                             np.nan)
        sample_stats = {f"accept_rate_{move}": rates[..., k] for k, move in enumerate(MOVES)}
        sample_stats["lp"] = self.draws["log_joint"]
        dims = {name: ["trajectory"] for name in PER_TRAJECTORY_DRAWS}
        groups = {}
        if "log_likelihood" in self.draws:  # float64: ArviZ's PSIS can fail in float32
            groups["log_likelihood"] = {
                "actions": np.asarray(self.draws["log_likelihood"], np.float64)}
        if self.states is not None:
            groups["observed_data"] = {"states": self.states, "actions": self.actions,
                                       "lengths": self.lengths}
            dims.update(states=["trajectory", "state_step"], actions=["trajectory", "step"],
                        lengths=["trajectory"])
        idata = az.from_dict(
            posterior=posterior,
            sample_stats=sample_stats,
            dims=dims,
            attrs={"inference_library": "npbrs", "npbrs_version": package_version()},
            **groups,
        )
        if self.switch_probabilities is not None:
            segmentation = {"switch_probability": (("trajectory", "switch"),
                                                   self.switch_probabilities)}
            if self.cosegmentation is not None:
                segmentation["cosegmentation"] = (("cosegmented", "step", "step_other"),
                                                  self.cosegmentation)
                segmentation["cosegmented_trajectory"] = (("cosegmented",),
                                                          self.cosegmentation_rows)
            idata.add_groups({"segmentation": xr.Dataset(segmentation)})
        return idata

    # ------------------------------------------------------------------ save / load

    def save(self, directory) -> Path:
        """Write ``state.json``, ``state.npz`` and ``posterior.nc`` into ``directory``."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        arrays = {
            "features": self.features, "modes": self.modes,
            "reward_weights": self.reward_weights, "lengths": self.lengths,
            "frozen": self.frozen, "proposed": self.proposed, "accepted": self.accepted,
        }  # fmt: skip
        arrays.update({f"draw_{k}": v for k, v in self.draws.items()})
        for name in OPTIONAL_ARRAYS:
            if getattr(self, name) is not None:
                arrays[name] = getattr(self, name)
        atomic_save_npz(directory / "state.npz", **arrays)
        meta = {
            "schema_version": SCHEMA_VERSION,
            "npbrs_version": package_version(),
            "config": _config_to_dict(self.config),
            "run": self.run,
            "scalars": {"mass": self.mass, "alpha": self.alpha, "kappa": self.kappa,
                        "log_joint": self.log_joint},
            "domain": self.domain,
        }
        atomic_write_json(directory / "state.json", meta)
        _write_netcdf(self.to_inference_data(), directory / "posterior.nc")
        return directory

    @classmethod
    def load(cls, directory) -> SegmentationResult:
        """Read a result written by `save`; rejects missing, foreign or altered files with
        one `InputError` naming the file."""
        directory = Path(directory)
        meta_path, npz_path = directory / "state.json", directory / "state.npz"
        for path in (meta_path, npz_path):
            if not path.is_file():
                raise InputError(f"{directory}: not an npbrs segmentation ({path.name} missing)")
        meta = _read_meta(meta_path)
        try:
            config = config_from_dict(meta["config"])
        except InputError as err:
            raise InputError(f"{meta_path}: {err}") from None
        arrays = _read_state_arrays(npz_path, config)
        scalars = meta["scalars"]
        return cls(
            config=config,
            run=meta["run"],
            features=arrays["features"],
            modes=arrays["modes"],
            reward_weights=arrays["reward_weights"],
            lengths=arrays["lengths"],
            frozen=arrays["frozen"],
            mass=float(scalars["mass"]),
            alpha=float(scalars["alpha"]),
            kappa=float(scalars["kappa"]),
            log_joint=float(scalars["log_joint"]),
            draws={k[5:]: v for k, v in arrays.items() if k.startswith("draw_")},
            proposed=arrays["proposed"],
            accepted=arrays["accepted"],
            domain=meta.get("domain", {}),
            **{name: arrays.get(name) for name in OPTIONAL_ARRAYS},
        )


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_netcdf(idata, path: Path) -> None:
    """Write ``idata`` to ``path`` through a unique temporary name beside it, so writers
    into one folder never share a file; the result has the permissions of a plain write.
    A failed write leaves no temporary and raises `OSError` naming ``path`` (h5netcdf and
    netCDF4 raise `RuntimeError` on a full disk)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    failed = "writing the posterior failed: "
    try:
        try:
            idata.to_netcdf(tmp)
        except OSError as err:
            detail = err.strerror or str(err).replace(tmp, str(path))
            raise OSError(err.errno or errno.ENOSPC, failed + detail, str(path)) from None
        except RuntimeError as err:  # what the netCDF libraries raise on a full disk
            raise OSError(errno.ENOSPC, f"{failed}{err} (is the disk full?)", str(path)) from None
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


#: The JSON objects in state.json (``domain`` may be absent: an older result).
_META_OBJECTS = ("config", "run", "scalars", "domain")
_SCALARS = ("mass", "alpha", "kappa", "log_joint")


def _read_meta(path: Path) -> dict:
    meta = read_json(path)
    if not isinstance(meta, dict):
        raise InputError(f"{path}: not an npbrs segmentation state (a JSON object), got a "
                         f"{type(meta).__name__}")
    version = meta.get("schema_version")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise InputError(f"{path}: schema_version {version!r} is not {SCHEMA_VERSION}, the "
                         "version this npbrs reads")
    for name in _META_OBJECTS:
        if not isinstance(meta.get(name, {} if name == "domain" else None), dict):
            raise InputError(f"{path}: field {name!r} is missing or not a JSON object")
    for name in _SCALARS:
        value = meta["scalars"].get(name)
        if type(value) not in (int, float) or not np.isfinite(value):
            raise InputError(f"{path}: scalars.{name} = {value!r} is not a finite number")
    return meta


#: state.npz's arrays: the dtype kinds and number of dimensions each may have.
_REQUIRED_ARRAYS = {"features": ("b", 2), "modes": ("iu", 2), "reward_weights": ("f", 2),
                    "lengths": ("iu", 1), "frozen": ("b", 1), "proposed": ("iu", 3),
                    "accepted": ("iu", 3), "draw_log_joint": ("f", 2)}
_OPTIONAL_KINDS = {"reference_modes": ("iu", 2), "states": ("iu", 2), "actions": ("iu", 2),
                   "switch_probabilities": ("f", 2), "cosegmentation": ("f", 3)}
_KIND_NAMES = {"b": "booleans", "iu": "integers", "f": "floats", "biuf": "numbers"}


def _read_state_arrays(path: Path, config: NPBRSConfig) -> dict:
    """state.npz's arrays, checked for their dtypes, their shapes against each other and
    the config, and their ranges."""
    arrays = read_npz(path)
    missing = [k for k in _REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise InputError(f"{path}: missing arrays {', '.join(missing)}")
    unknown = [k for k in arrays if k not in _REQUIRED_ARRAYS and k not in _OPTIONAL_KINDS
               and not k.startswith("draw_")]
    if unknown:
        raise InputError(f"{path}: unknown arrays {', '.join(unknown)}")
    for name, value in arrays.items():
        kinds, ndim = _REQUIRED_ARRAYS.get(name) or _OPTIONAL_KINDS.get(name) or ("biuf", None)
        if value.dtype.kind not in kinds or (ndim is not None and value.ndim != ndim):
            raise InputError(f"{path}: {name} must be an array of {_KIND_NAMES[kinds]}"
                             + ("" if ndim is None else f" ({ndim}-d)")
                             + f", got dtype {value.dtype} and shape {value.shape}")
    n, k = arrays["features"].shape
    steps = arrays["modes"].shape[1]
    if n == 0 or steps == 0:
        raise InputError(f"{path}: holds no trajectories or no steps (modes has shape "
                         f"{arrays['modes'].shape})")
    draws = arrays["draw_log_joint"].shape
    rows = arrays["cosegmentation"].shape[0] if "cosegmentation" in arrays else 0
    # the leading axes each array must have; the other draw_* arrays lead with draws
    shapes = {"features": (n, config.max_skills), "modes": (n, steps), "lengths": (n,),
              "frozen": (n,), "reward_weights": (k,), "proposed": (*draws, len(MOVES)),
              "accepted": (*draws, len(MOVES)), "reference_modes": (n, steps),
              "states": (n, steps + 1), "actions": (n, steps),
              "switch_probabilities": (n, steps - 1), "cosegmentation": (rows, steps, steps)}
    for name, value in arrays.items():
        expected = shapes.get(name, draws)
        if value.shape[: len(expected)] != expected:
            raise InputError(f"{path}: {name} has shape {value.shape}, which disagrees with "
                             f"the other arrays or the config (K_max = {config.max_skills})")
    lengths = arrays["lengths"]
    if lengths.min() < 1 or lengths.max() > steps:
        raise InputError(f"{path}: lengths must lie in [1, {steps}]")
    modes = arrays["modes"]
    if modes.min() < -1 or modes.max() >= k:
        raise InputError(f"{path}: modes must be skill slots in [0, {k}) or -1 (padding)")
    if not np.all(np.isfinite(arrays["reward_weights"])):
        raise InputError(f"{path}: reward_weights must be finite")
    return arrays


def _config_to_dict(config: NPBRSConfig) -> dict:
    return asdict(config)


def config_from_dict(values: dict) -> NPBRSConfig:
    """Rebuild an `NPBRSConfig` from `dataclasses.asdict` output (as saved in JSON)."""
    values = dict(values)
    try:
        for name in ("mass_prior", "alpha_prior", "kappa_prior"):
            if isinstance(values.get(name), dict):
                values[name] = GammaPrior(**values[name])
        if isinstance(values.get("soft_vi"), dict):
            values["soft_vi"] = SoftVIConfig(**values["soft_vi"])
        return NPBRSConfig(**values)
    except InputError:
        raise
    except (TypeError, ValueError) as err:  # a missing field, a string for a number, ...
        raise InputError(f"invalid NPBRS config: {err}") from None


# ---------------------------------------------------------------------- segment()


def _pad_modes(modes: np.ndarray, length: int) -> np.ndarray:
    return np.pad(modes, ((0, 0), (0, length - modes.shape[1])), constant_values=-1)


def segment(
    trajectories: Trajectories,
    mdp: TabularMDP,
    features,
    config: NPBRSConfig | None = None,
    previous: SegmentationResult | None = None,
    *,
    previous_trajectories: Trajectories | None = None,
    num_chains: int = 4,
    num_samples: int = 200,
    num_warmup: int = 100,
    seed: int = 0,
    reference_modes=None,
    progress_bar: bool = False,
    chain_method: str = "vectorized",
    block_size: int = 25,
    max_skills_limit: int | None = None,
    domain: dict | None = None,
    iterative_start: str = "new-skill",
    start: str = "global",
    until_rhat: float | None = None,
    max_sweeps: int | None = None,
    min_ess: float = ESS_MIN,
    padded_shape: tuple[int, int] | None = None,
) -> SegmentationResult:
    """Segment demonstrations into skills with NPBRS.

    Args:
        trajectories: the (new) demonstrations.
        mdp: the skills' dynamics (its rewards and terminal set are not used by the
            emissions; pass an MDP without terminal states for segments that end anywhere).
        features: float[S, d] reward features phi.
        config: `NPBRSConfig` (defaults; in iterative mode, the previous result's config).
        previous: an earlier `SegmentationResult` to continue from (iterative mode); then
            ``previous_trajectories`` must be the demonstrations it segmented.
        num_chains, num_samples, num_warmup, seed: the MCMC run.
        reference_modes: int[N, T] reference segmentation of ``trajectories`` (e.g. the
            truth of synthetic data) for Hamming distances.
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
        domain: a description of the MDP stored with the result (name, parameters).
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

    ``result.run`` records the kept draws (``num_warmup`` discarded, ``num_samples`` kept per
    chain), R-hat and bulk ESS of the log joint and K+ (``rhat_log_joint``, ...), whether
    they pass (``converged``: R-hat <= ``until_rhat``, or 1.05 for a fixed-length run, and
    ESS >= ``min_ess``), the chosen state's chain and sweep, and the compile seconds.

    Ctrl-C during sampling returns the draws of the blocks finished so far (marked
    ``run["interrupted"]``); during the warmup, or before any draw, it re-raises
    ``KeyboardInterrupt``.
    """
    started = time.perf_counter()
    for name, value in (("num_chains", num_chains), ("num_samples", num_samples)):
        if int(value) < 1:
            raise InputError(f"{name} must be a positive integer, got {value}")
    if int(num_warmup) < 0:
        raise InputError(f"num_warmup must be non-negative, got {num_warmup}")
    if int(block_size) < 1:
        raise InputError(f"block_size must be a positive integer, got {block_size}")
    check_choice("iterative_start", iterative_start, ITERATIVE_STARTS)
    check_choice("start", start, STARTS)
    check_convergence_settings(until_rhat, max_sweeps, min_ess, num_warmup, num_samples,
                               num_chains)
    check_choice("chain_method", chain_method, CHAIN_METHODS)
    if previous is not None:
        if previous_trajectories is None:
            raise InputError("iterative mode needs previous_trajectories, the demonstrations "
                             "the previous result segmented")
        if previous_trajectories.num_trajectories != previous.modes.shape[0]:
            raise InputError(
                f"previous_trajectories has {previous_trajectories.num_trajectories} "
                f"trajectories, the previous result {previous.modes.shape[0]}"
            )
        if domain is not None and previous.domain and previous.domain != domain:
            raise InputError(
                f"the previous result was made on {previous.domain}, not on {domain}"
            )
        config = previous.config if config is None else config
        if config.max_skills < previous.features.shape[1]:
            raise InputError(
                f"iterative mode cannot shrink K_max: the previous result has "
                f"{previous.features.shape[1]} skill slots, the config {config.max_skills}"
            )
    config = NPBRSConfig() if config is None else config
    if start != "global" and previous is not None:
        raise InputError(f"start={start!r} is for a first run; iterative mode starts from the "
                         "previous result (see iterative_start)")
    if start == "per-trajectory" and config.max_skills < trajectories.num_trajectories:
        raise InputError(
            f"start='per-trajectory' needs max_skills (K_max) >= the number of trajectories "
            f"({trajectories.num_trajectories}), got {config.max_skills}")
    key = jax.random.key(int(seed))
    key_data, key_init, key_run = jax.random.split(key, 3)
    num_new = trajectories.num_trajectories
    reference = None
    if reference_modes is not None:
        reference = np.asarray(reference_modes, np.int32)
        if reference.shape != tuple(trajectories.actions.shape):
            raise InputError(
                f"reference_modes must have shape {tuple(trajectories.actions.shape)}, "
                f"got {reference.shape}"
            )

    if previous is None:
        all_trajectories = trajectories
        frozen = np.zeros(num_new, bool)
    else:
        all_trajectories = concatenate_trajectories([previous_trajectories, trajectories])
        frozen = np.concatenate([np.ones(previous.modes.shape[0], bool), np.zeros(num_new, bool)])
    if padded_shape is not None and (
            int(padded_shape[0]) < all_trajectories.num_trajectories
            or int(padded_shape[1]) < all_trajectories.max_length):
        raise InputError(
            f"padded_shape {tuple(padded_shape)} is smaller than the data "
            f"({all_trajectories.num_trajectories} trajectories of up to "
            f"{all_trajectories.max_length} steps)")
    data = prepare_data(key_data, all_trajectories, mdp, features, config, frozen=frozen,
                        padded_shape=padded_shape)
    length = data.max_length
    num_padding = data.num_trajectories - all_trajectories.num_trajectories
    if reference is not None:
        reference = np.concatenate(
            [np.full((int(frozen.sum()), length), -1, np.int32), _pad_modes(reference, length),
             np.full((num_padding, length), -1, np.int32)]
        )

    if previous is None:
        # One starting state for every chain (NPBRS's: a global skill fitted to all the
        # demonstrations); the chains part through their own random streams.
        if start == "global":
            init = initial_state(key_init, data, config)
        else:
            key_init, key_own = jax.random.split(key_init)
            init = initial_state(key_init, data, config, **own_skills(key_own, data, config))
    else:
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
        init_features = np.concatenate([previous.features, new_rows,
                                        np.zeros((num_padding, previous_slots), bool)])
        new_modes = np.full((num_new, length), start_slot, np.int32)
        init_modes = np.concatenate([_pad_modes(previous.modes, length), new_modes,
                                     np.full((num_padding, length), -1, np.int32)])
        previous_config = replace(config, max_skills=previous_slots)
        key_init, key_pad = jax.random.split(key_init)
        init = initial_state(key_init, data, previous_config, features=init_features,
                             modes=init_modes, reward_weights=weights)
        init = init._replace(mass=jnp.float32(previous.mass), alpha=jnp.float32(previous.alpha),
                             kappa=jnp.float32(previous.kappa))
        init = grow_slots(key_pad, init, data, config)  # a larger K_max than before

    limit = 4 * config.max_skills if max_skills_limit is None else int(max_skills_limit)
    if limit < config.max_skills:
        raise InputError(f"max_skills_limit ({limit}) must be at least max_skills "
                         f"(K_max = {config.max_skills})")
    data = with_frozen_statistics(data, init)
    kernel = NPBRSKernel(data, config, init_state=init, record_latents=False,
                         reference_modes=reference, record_modes=True)
    key_chains, key_grow = jax.random.split(key_run)
    states = init_chains(kernel, key_chains, int(num_chains), int(num_warmup))
    total = int(num_warmup) + int(num_samples) if until_rhat is None else int(max_sweeps)
    bar = _progress_bar(total) if progress_bar else None
    history = [config.max_skills]
    compile_seconds = 0.0
    try:
        while True:
            warm = run_chains(kernel, states, int(num_warmup), block_size=block_size,
                              chain_method=chain_method, progress=bar, keep_draws=False)
            compile_seconds += warm.compile_seconds
            if warm.interrupted:
                raise KeyboardInterrupt
            if not _needs_more_slots(warm, int(num_warmup)) or config.max_skills >= limit:
                break
            # Births still found every slot in use late in the warmup: the truncation binds.
            grown = min(next_max_skills(config.max_skills), limit)
            logger.warning(
                "NPBRS: births found all K_max = %d skill slots in use in the second half of "
                "the warmup; re-padding to K_max = %d and warming up again",
                config.max_skills, grown,
            )  # fmt: skip
            config = replace(config, max_skills=grown)
            key_grow, key_pad, key_chains = jax.random.split(key_grow, 3)
            chains = warm.states.chain
            padded = [grow_slots(k, jax.tree.map(lambda x, c=c: x[c], chains), data, config)
                      for c, k in enumerate(jax.random.split(key_pad, int(num_chains)))]
            padded = jax.tree.map(lambda *xs: jnp.stack(xs), *padded)
            data = with_frozen_statistics(data._replace(frozen_modes=None, frozen_steps=None),
                                          jax.tree.map(lambda x: x[0], padded))
            kernel = NPBRSKernel(data, config, record_latents=False, reference_modes=reference,
                                 record_modes=True)
            states = init_chains(kernel, key_chains, int(num_chains), int(num_warmup),
                                 init_states=padded)
            history.append(grown)
            if bar is not None:
                bar.grow(int(num_warmup))
        sampled, warmup_kept, diagnostics = _sample(
            kernel, warm.states, int(num_warmup), int(num_samples), until_rhat, max_sweeps,
            min_ess, block_size, chain_method, bar)
        compile_seconds += sampled.compile_seconds
    finally:
        if bar is not None:
            bar.close()
    if sampled.num_sweeps == 0:
        raise KeyboardInterrupt
    draws, info = sampled.draws, sampled.info
    best, best_score, best_chain, best_sweep = _best_state(sampled.states)
    num_real = all_trajectories.num_trajectories
    if num_real < data.num_trajectories or all_trajectories.max_length < data.max_length:
        # strip the padding: the result describes the demonstrations only
        best = best._replace(features=best.features[:num_real],
                             modes=best.modes[:num_real, : all_trajectories.max_length])
        draws = {k: (v[:, :, :num_real] if k in PER_TRAJECTORY_DRAWS else v)
                 for k, v in draws.items()}
        draws["modes"] = draws["modes"][:, :, :num_real, : all_trajectories.max_length]
        if reference is not None:
            reference = reference[:num_real, : all_trajectories.max_length]
    # the segmentation posterior, then the per-draw modes go (N*T per draw)
    mode_draws = np.asarray(draws.pop("modes"))
    mode_draws = mode_draws.reshape(-1, *mode_draws.shape[2:])
    lengths = np.asarray(all_trajectories.lengths)
    run = {"num_chains": int(num_chains), "num_samples": int(draws["log_joint"].shape[1]),
           "num_warmup": int(warmup_kept), "seed": int(seed),
           "chain_method": chain_method,
           "num_previous_trajectories": int(frozen.sum()),
           "iterative_start": iterative_start if previous is not None else None,
           "max_skills_history": history,
           "births_blocked": int(np.asarray(info.births_blocked).sum()),
           "interrupted": bool(sampled.interrupted),
           "until_rhat": None if until_rhat is None else float(until_rhat),
           "max_sweeps": None if until_rhat is None else int(max_sweeps),
           "min_ess": None if until_rhat is None else float(min_ess),
           "converged": diagnostics.passes(RHAT_MAX if until_rhat is None else until_rhat,
                                           min_ess) if diagnostics else False,
           **({k: _finite_or_none(v) for k, v in diagnostics.items()} if diagnostics else {}),
           "chosen": {"chain": best_chain, "sweep": best_sweep},
           "padded_shape": None if padded_shape is None else [int(v) for v in padded_shape],
           "compile_seconds": round(compile_seconds, 3)}
    run["wall_seconds"] = round(time.perf_counter() - started, 3)
    return SegmentationResult(
        config=config,
        run=run,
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
        domain=dict(domain or {}),
        states=np.asarray(all_trajectories.states),
        actions=np.asarray(all_trajectories.actions),
        switch_probabilities=switch_probabilities(mode_draws, lengths).astype(np.float32),
        cosegmentation=cosegmentation(mode_draws, lengths,
                                      cosegmentation_rows(frozen)).astype(np.float32),
    )


#: Draws with a trajectory axis (stripped of padding rows).
PER_TRAJECTORY_DRAWS = ("skills_per_trajectory", "segments_per_trajectory", "log_likelihood")
#: Arrays a saved result may lack (older results, or no reference).
OPTIONAL_ARRAYS = ("reference_modes", "states", "actions", "switch_probabilities",
                   "cosegmentation")

def _finite_or_none(value: float):
    return float(value) if np.isfinite(value) else None


def _sample(kernel, states, num_warmup: int, num_samples: int, until_rhat, max_sweeps,
            min_ess, block_size: int, chain_method: str, bar):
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
        run = run_chains(kernel, states, num_samples, block_size=block_size,
                         chain_method=chain_method, progress=bar)
        checked = run.draws if run.num_sweeps >= 4 else None
        return run, num_warmup, None if checked is None else convergence(checked)
    runs, done, diagnostics = [], num_warmup, None
    while done < max_sweeps:
        run = run_chains(kernel, states, min(block_size, max_sweeps - done),
                         block_size=block_size, chain_method=chain_method, progress=bar)
        states, done = run.states, done + run.num_sweeps
        runs.append(run)
        if run.interrupted:
            break
        keep = _kept(done, num_warmup)
        if keep >= max(num_samples, 4):  # only the checked draws, not every trajectory's
            diagnostics = convergence({name: _last(keep, *[r.draws[name] for r in runs])
                                       for name in CHECKED})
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
    return joined[:, joined.shape[1] - keep:]


def _window(runs, done: int, num_warmup: int):
    """The runs' kept sweeps (`_kept`) as one `ChainRun`."""
    keep = _kept(done, num_warmup)
    return runs[-1]._replace(
        draws=jax.tree.map(partial(_last, keep), *[r.draws for r in runs]),
        info=jax.tree.map(partial(_last, keep), *[r.info for r in runs]), num_sweeps=keep,
        interrupted=any(r.interrupted for r in runs),
        compile_seconds=sum(r.compile_seconds for r in runs))


def _needs_more_slots(warm, num_warmup: int) -> bool:
    """Were births blocked (every slot in use) in the second half of the warmup?

    Early births fill free slots while the single starting skill is split up, so blocked
    births in the first half are expected; in the second half they mean K+ keeps pressing
    against K_max.
    """
    if num_warmup == 0 or not warm.info:
        return False
    blocked = np.asarray(warm.info.births_blocked)  # [chain, sweep]
    return bool(blocked[:, num_warmup // 2:].sum() > 0)


class _Progress:
    """The sweeps bar on stderr: says when the sweep is being compiled, shows sweeps/s
    measured on compiled blocks only and, in run-until-converged mode, the last R-hats."""

    def __init__(self, total: int):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="NPBRS sweeps", unit="sweep", file=sys.stderr,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                                   "{postfix}")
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
                f"NPBRS sweeps (compiled in {now - self.compiling_since:.0f} s)")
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
        self.bar.set_postfix_str(", ".join(parts + ([self.text] if self.text else [])),
                                 refresh=False)

    def grow(self, count: int):
        self.bar.total += count
        self.bar.refresh()

    def close(self):
        self.bar.close()


def _progress_bar(total: int) -> _Progress:
    return _Progress(total)


def _best_state(states) -> tuple[NPBRSState, float, int, int]:
    """The chosen state: of the chains' best post-warmup states, the highest log joint;
    with its chain and the sweep (1-based, warmup included) that reached it."""
    scores = np.asarray(states.best_score)
    chain = int(np.argmax(scores))
    return (jax.tree.map(lambda x: x[chain], states.best), float(scores[chain]), chain,
            int(np.asarray(states.best_iteration)[chain]))
