"""`SegmentationResult`, what `npbrs.bphmm.segment.segment` returns, with its files.

    result.num_skills, result.modes[i], result.segments(i), result.acceptance_rates()
    idata = result.to_inference_data()          # arviz.InferenceData, label-invariant
    result.save("out/")                         # JSON + npz + netCDF, no pickles
    again = SegmentationResult.load("out/")     # checked: one InputError naming the file

Also `hamming_distance` (modes against a reference, labels aligned) and `config_from_dict`
(an `NPBRSConfig` from its saved JSON).
"""

from __future__ import annotations

import errno
import itertools
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import linear_sum_assignment

from npbrs.bphmm.segmentation_posterior import cosegmentation_rows
from npbrs.bphmm.state import MOVES, GammaPrior, NPBRSConfig
from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.io import atomic_save_npz, atomic_write_json, package_version
from npbrs.loading import read_json, read_npz
from npbrs.rl.soft import SoftVIConfig

__all__ = ["SegmentationResult", "hamming_distance", "config_from_dict", "PER_TRAJECTORY_DRAWS"]

SCHEMA_VERSION = 1
#: Draws with a trajectory axis (stripped of padding rows).
PER_TRAJECTORY_DRAWS = ("skills_per_trajectory", "segments_per_trajectory", "log_likelihood")
#: Arrays a saved result may lack (older results, or no reference).
OPTIONAL_ARRAYS = ("reference_modes", "states", "actions", "switch_probabilities", "cosegmentation")


def hamming_distance(modes: ArrayLike, reference: ArrayLike, lengths: ArrayLike) -> float:
    """Fraction of real steps whose mode differs from ``reference`` after the best one-to-one
    relabelling (Hungarian alignment; unmatched labels count as errors); ``modes``,
    ``reference`` int[N, T], ``lengths`` int[N]."""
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
    """What `npbrs.bphmm.segment.segment` returns. Arrays are NumPy; ``draws`` are
    [chain, draw, ...].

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

    def skill_log_policies(self, mdp: TabularMDP, features: ArrayLike) -> np.ndarray:
        """float[S, A, K]: every slot's soft-VI log-policy (index with `active_skills`), of
        the reward features float[S, d]."""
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
            rates = np.where(
                self.proposed > 0, self.accepted / np.maximum(self.proposed, 1), np.nan
            )
        sample_stats = {f"accept_rate_{move}": rates[..., k] for k, move in enumerate(MOVES)}
        sample_stats["lp"] = self.draws["log_joint"]
        dims = {name: ["trajectory"] for name in PER_TRAJECTORY_DRAWS}
        groups = {}
        if "log_likelihood" in self.draws:  # float64: ArviZ's PSIS can fail in float32
            groups["log_likelihood"] = {
                "actions": np.asarray(self.draws["log_likelihood"], np.float64)
            }
        if self.states is not None:
            groups["observed_data"] = {
                "states": self.states,
                "actions": self.actions,
                "lengths": self.lengths,
            }
            dims.update(
                states=["trajectory", "state_step"],
                actions=["trajectory", "step"],
                lengths=["trajectory"],
            )
        idata = az.from_dict(
            posterior=posterior,
            sample_stats=sample_stats,
            dims=dims,
            attrs={"inference_library": "npbrs", "npbrs_version": package_version()},
            **groups,
        )
        if self.switch_probabilities is not None:
            segmentation = {
                "switch_probability": (("trajectory", "switch"), self.switch_probabilities)
            }
            if self.cosegmentation is not None:
                segmentation["cosegmentation"] = (
                    ("cosegmented", "step", "step_other"),
                    self.cosegmentation,
                )
                segmentation["cosegmented_trajectory"] = (
                    ("cosegmented",),
                    self.cosegmentation_rows,
                )
            idata.add_groups({"segmentation": xr.Dataset(segmentation)})
        return idata

    # ------------------------------------------------------------------ save / load

    def save(self, directory: str | os.PathLike) -> Path:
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
            "scalars": {
                "mass": self.mass,
                "alpha": self.alpha,
                "kappa": self.kappa,
                "log_joint": self.log_joint,
            },
            "domain": self.domain,
        }
        atomic_write_json(directory / "state.json", meta)
        _write_netcdf(self.to_inference_data(), directory / "posterior.nc")
        return directory

    @classmethod
    def load(cls, directory: str | os.PathLike) -> SegmentationResult:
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
        raise InputError(
            f"{path}: not an npbrs segmentation state (a JSON object), got a {type(meta).__name__}"
        )
    version = meta.get("schema_version")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise InputError(
            f"{path}: schema_version {version!r} is not {SCHEMA_VERSION}, the "
            "version this npbrs reads"
        )
    for name in _META_OBJECTS:
        if not isinstance(meta.get(name, {} if name == "domain" else None), dict):
            raise InputError(f"{path}: field {name!r} is missing or not a JSON object")
    for name in _SCALARS:
        value = meta["scalars"].get(name)
        if type(value) not in (int, float) or not np.isfinite(value):
            raise InputError(f"{path}: scalars.{name} = {value!r} is not a finite number")
    return meta


#: state.npz's arrays: the dtype kinds and number of dimensions each may have.
_REQUIRED_ARRAYS = {
    "features": ("b", 2),
    "modes": ("iu", 2),
    "reward_weights": ("f", 2),
    "lengths": ("iu", 1),
    "frozen": ("b", 1),
    "proposed": ("iu", 3),
    "accepted": ("iu", 3),
    "draw_log_joint": ("f", 2),
}
_OPTIONAL_KINDS = {
    "reference_modes": ("iu", 2),
    "states": ("iu", 2),
    "actions": ("iu", 2),
    "switch_probabilities": ("f", 2),
    "cosegmentation": ("f", 3),
}
_KIND_NAMES = {"b": "booleans", "iu": "integers", "f": "floats", "biuf": "numbers"}


def _read_state_arrays(path: Path, config: NPBRSConfig) -> dict:
    """state.npz's arrays, checked for their dtypes, their shapes against each other and
    the config, and their ranges."""
    arrays = read_npz(path)
    missing = [k for k in _REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise InputError(f"{path}: missing arrays {', '.join(missing)}")
    unknown = [
        k
        for k in arrays
        if k not in _REQUIRED_ARRAYS and k not in _OPTIONAL_KINDS and not k.startswith("draw_")
    ]
    if unknown:
        raise InputError(f"{path}: unknown arrays {', '.join(unknown)}")
    for name, value in arrays.items():
        kinds, ndim = _REQUIRED_ARRAYS.get(name) or _OPTIONAL_KINDS.get(name) or ("biuf", None)
        if value.dtype.kind not in kinds or (ndim is not None and value.ndim != ndim):
            raise InputError(
                f"{path}: {name} must be an array of {_KIND_NAMES[kinds]}"
                + ("" if ndim is None else f" ({ndim}-d)")
                + f", got dtype {value.dtype} and shape {value.shape}"
            )
    n, k = arrays["features"].shape
    steps = arrays["modes"].shape[1]
    if n == 0 or steps == 0:
        raise InputError(
            f"{path}: holds no trajectories or no steps (modes has shape {arrays['modes'].shape})"
        )
    draws = arrays["draw_log_joint"].shape
    rows = arrays["cosegmentation"].shape[0] if "cosegmentation" in arrays else 0
    # the leading axes each array must have; the other draw_* arrays lead with draws
    shapes = {
        "features": (n, config.max_skills),
        "modes": (n, steps),
        "lengths": (n,),
        "frozen": (n,),
        "reward_weights": (k,),
        "proposed": (*draws, len(MOVES)),
        "accepted": (*draws, len(MOVES)),
        "reference_modes": (n, steps),
        "states": (n, steps + 1),
        "actions": (n, steps),
        "switch_probabilities": (n, steps - 1),
        "cosegmentation": (rows, steps, steps),
    }
    for name, value in arrays.items():
        expected = shapes.get(name, draws)
        if value.shape[: len(expected)] != expected:
            raise InputError(
                f"{path}: {name} has shape {value.shape}, which disagrees with "
                f"the other arrays or the config (K_max = {config.max_skills})"
            )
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
