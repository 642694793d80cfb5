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

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
from scipy.optimize import linear_sum_assignment

from npbrs.bphmm.data import initial_state, prepare_data
from npbrs.bphmm.kernel import NPBRSKernel
from npbrs.bphmm.state import MOVES, GammaPrior, NPBRSConfig, NPBRSState
from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.io import atomic_save_npz, atomic_write_json, package_version
from npbrs.irl.maxent import SoftVIConfig
from npbrs.rl.trajectories import Trajectories

__all__ = ["SegmentationResult", "segment", "hamming_distance", "config_from_dict"]

SCHEMA_VERSION = 1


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
            hyperparameters, confusion counts against a reference when one was given).
        proposed, accepted: int[chain, draw, len(MOVES)] per-move counts.
        reference_modes: int[N, T] or None.
        domain: optional description of the MDP (name and parameters) for checks on reuse.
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
        from npbrs.irl.maxent import log_policies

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

    def to_inference_data(self):
        """`arviz.InferenceData`: label-invariant posterior quantities and move statistics."""
        import arviz as az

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
        return az.from_dict(
            posterior=posterior,
            sample_stats=sample_stats,
            dims={name: ["trajectory"] for name in ("skills_per_trajectory",
                                                    "segments_per_trajectory")},
            attrs={"inference_library": "npbrs", "npbrs_version": package_version()},
        )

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
        if self.reference_modes is not None:
            arrays["reference_modes"] = self.reference_modes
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
        idata = self.to_inference_data()
        tmp = directory / ".posterior.nc.tmp"
        idata.to_netcdf(str(tmp))
        tmp.replace(directory / "posterior.nc")
        return directory

    @classmethod
    def load(cls, directory) -> SegmentationResult:
        """Read a result written by `save`; rejects missing, foreign or altered files."""
        directory = Path(directory)
        meta_path, npz_path = directory / "state.json", directory / "state.npz"
        for path in (meta_path, npz_path):
            if not path.is_file():
                raise InputError(f"{directory}: not an npbrs segmentation ({path.name} missing)")
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise InputError(f"{meta_path}: not valid JSON ({err})") from None
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise InputError(
                f"{meta_path}: schema_version {meta.get('schema_version')!r} is not "
                f"{SCHEMA_VERSION}, the version this npbrs reads"
            )
        try:
            with np.load(npz_path, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except (ValueError, OSError) as err:
            raise InputError(f"{npz_path}: unreadable ({err})") from None
        needed = ("features", "modes", "reward_weights", "lengths", "frozen", "proposed",
                  "accepted", "draw_log_joint")
        missing = [k for k in needed if k not in arrays]
        if missing:
            raise InputError(f"{npz_path}: missing arrays {', '.join(missing)}")
        config = config_from_dict(meta["config"])
        n, k = arrays["features"].shape
        if k != config.max_skills or arrays["modes"].shape[0] != n or (
            arrays["reward_weights"].shape[0] != k
        ):
            raise InputError(f"{npz_path}: array shapes disagree with each other or the config")
        weights_finite = np.all(np.isfinite(arrays["reward_weights"]))
        if arrays["modes"].max(initial=-1) >= k or not weights_finite:
            raise InputError(f"{npz_path}: modes or reward weights out of range")
        scalars = meta["scalars"]
        return cls(
            config=config,
            run=meta["run"],
            features=arrays["features"].astype(bool),
            modes=arrays["modes"],
            reward_weights=arrays["reward_weights"],
            lengths=arrays["lengths"],
            frozen=arrays["frozen"].astype(bool),
            mass=float(scalars["mass"]),
            alpha=float(scalars["alpha"]),
            kappa=float(scalars["kappa"]),
            log_joint=float(scalars["log_joint"]),
            draws={k[5:]: v for k, v in arrays.items() if k.startswith("draw_")},
            proposed=arrays["proposed"],
            accepted=arrays["accepted"],
            reference_modes=arrays.get("reference_modes"),
            domain=meta.get("domain", {}),
        )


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
    except TypeError as err:
        raise InputError(f"invalid NPBRS config: {err}") from None


# ---------------------------------------------------------------------- segment()


def _stack_trajectories(first: Trajectories, second: Trajectories) -> Trajectories:
    length = max(first.max_length, second.max_length)

    def pad(t: Trajectories):
        extra = length - t.max_length
        states = np.asarray(t.states)
        return Trajectories(
            np.concatenate([states, np.repeat(states[:, -1:], extra, axis=1)], axis=1),
            np.pad(np.asarray(t.actions), ((0, 0), (0, extra))),
            np.pad(np.asarray(t.rewards), ((0, 0), (0, extra))),
            np.asarray(t.lengths),
            np.pad(np.asarray(t.decisions), ((0, 0), (0, extra)), constant_values=-1),
        )

    a, b = pad(first), pad(second)
    return Trajectories(*(jnp.asarray(np.concatenate([x, y])) for x, y in zip(a, b, strict=True)))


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
    chain_method="sequential",
    domain: dict | None = None,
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
        progress_bar: numpyro's progress bar over sweeps.
        chain_method: ``"sequential"`` or ``jax.vmap``.
        domain: a description of the MDP stored with the result (name, parameters).
    """
    started = time.perf_counter()
    for name, value in (("num_chains", num_chains), ("num_samples", num_samples)):
        if int(value) < 1:
            raise InputError(f"{name} must be a positive integer, got {value}")
    if int(num_warmup) < 0:
        raise InputError(f"num_warmup must be non-negative, got {num_warmup}")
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
        if config.max_skills != previous.config.max_skills:
            raise InputError("iterative mode keeps the previous max_skills (K_max)")
    config = NPBRSConfig() if config is None else config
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
        all_trajectories = _stack_trajectories(previous_trajectories, trajectories)
        frozen = np.concatenate([np.ones(previous.modes.shape[0], bool), np.zeros(num_new, bool)])
    data = prepare_data(key_data, all_trajectories, mdp, features, config, frozen=frozen)
    length = data.max_length
    if reference is not None:
        reference = np.concatenate(
            [np.full((int(frozen.sum()), length), -1, np.int32), _pad_modes(reference, length)]
        )

    if previous is None:
        # One starting state for every chain (NPBRS's: a global skill fitted to all the
        # demonstrations); the chains part through their own random streams.
        init = initial_state(key_init, data, config)
    else:
        known = previous.features.any(axis=0)
        new_rows = np.broadcast_to(known, (num_new, config.max_skills))
        init_features = np.concatenate([previous.features, new_rows])
        first_known = int(np.flatnonzero(known)[0])
        new_modes = np.full((num_new, length), first_known, np.int32)
        init_modes = np.concatenate([_pad_modes(previous.modes, length), new_modes])
        init = initial_state(key_init, data, config, features=init_features, modes=init_modes,
                             reward_weights=previous.reward_weights)
        init = init._replace(mass=jnp.float32(previous.mass), alpha=jnp.float32(previous.alpha),
                             kappa=jnp.float32(previous.kappa))

    kernel = NPBRSKernel(data, config, init_state=init, record_latents=False,
                         reference_modes=reference)
    mcmc = numpyro.infer.MCMC(
        kernel, num_warmup=int(num_warmup), num_samples=int(num_samples),
        num_chains=int(num_chains), chain_method=chain_method, progress_bar=progress_bar,
    )  # fmt: skip
    mcmc.run(key_run)
    draws = {k: np.asarray(v) for k, v in mcmc.get_samples(group_by_chain=True).items()}
    info = mcmc.get_extra_fields(group_by_chain=True)["info"]
    best, best_score = _best_state(mcmc)
    run = {"num_chains": int(num_chains), "num_samples": int(num_samples),
           "num_warmup": int(num_warmup), "seed": int(seed),
           "num_previous_trajectories": int(frozen.sum()),
           "births_blocked": int(np.asarray(info.births_blocked).sum())}
    run["wall_seconds"] = round(time.perf_counter() - started, 3)
    return SegmentationResult(
        config=config,
        run=run,
        features=np.asarray(best.features),
        modes=np.asarray(best.modes),
        reward_weights=np.asarray(best.reward_weights),
        lengths=np.asarray(data.lengths),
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
    )


def _best_state(mcmc) -> tuple[NPBRSState, float]:
    """The chosen state: of the chains' best post-warmup states, the highest log joint."""
    last = mcmc.last_state  # KernelState with a leading chain axis when num_chains > 1
    scores = np.atleast_1d(np.asarray(last.best_score))
    chain = int(np.argmax(scores))
    if np.ndim(last.best_score) == 0:
        return last.best, float(scores[0])
    return jax.tree.map(lambda x: x[chain], last.best), float(scores[chain])

