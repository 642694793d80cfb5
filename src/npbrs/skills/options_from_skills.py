"""Options from NPBRS skills (dissertation §3.4.3; Cockcroft et al. 2020; docs/design.md §8).

For every skill slot with enough segments (maximal runs of one mode z, see
`npbrs.skills.segments`):

- **initiation set** I: a one-class RBF SVM on the SVM inputs x(s) of the segments'
  start states; I = the states inside its boundary (`npbrs.skills.oneclass`);
- **termination** beta: a one-class SVM on the segments' end states (the states their last
  action led to); beta(s) = exp(sharpness * min(0, d(s) / rho)), 1 inside the boundary and
  decaying with the SVM score outside it, so beta is in [0, 1] and monotone in the score;
- **policy** pi(s) = argmax_a Q_k(s, a), greedy in the skill's soft Q. The soft Q of the
  skill's reward R_k = phi w_k comes from soft value iteration (`npbrs.rl.soft`) on the
  skills' MDP with the segmentation's own settings (discount, inverse temperature);
  argmax_a Q_k = argmax_a log pi_k, so the segmentation's emission table gives it (ties go
  to the lowest action index).

Options that duplicate one another (the same initiation set, and the same policy on every
state they can act in from it) are merged (`npbrs.skills.duplicates`). Every option ends
after at most the learner's ``max_option_steps`` primitive steps
(`npbrs.rl.learning.LearnerConfig`). With ``initiation_reach`` set, each initiation set also
takes every state from which the option reliably reaches its termination region
(`npbrs.skills.competence`).

Settings and their defaults (`OptionsConfig`): nu = 0.1 and gamma = 0.5, Cockcroft et
al.'s; a skill needs ``min_segments`` = 5 segments of at least ``min_segment_length`` = 2
actions (a one-step segment is a primitive action, which is always available anyway; a
skill seen fewer than 5 times is too thin a basis for two SVMs).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError, check_choice
from npbrs.rl.options import Options
from npbrs.rl.trajectories import Trajectories
from npbrs.skills.competence import extend_initiation
from npbrs.skills.duplicates import merge_duplicates
from npbrs.skills.library import OptionLibrary
from npbrs.skills.oneclass import fit_region
from npbrs.skills.segments import SkillSegments, skill_segments

if TYPE_CHECKING:
    from npbrs.bphmm.segment import SegmentationResult

__all__ = ["OptionsConfig", "OptionBuild", "greedy_policies", "build_options"]


#: What an option's initiation set is fitted on (`OptionsConfig.initiation`).
INITIATION_SOURCES = ("starts", "segments")
#: Which segment ends the termination SVM is fitted on (`OptionsConfig.termination`).
TERMINATION_SOURCES = ("ends", "uncensored")


@dataclass(frozen=True)
class OptionsConfig:
    """How skills become options.

    Attributes:
        nu: the one-class SVMs' nu in (0, 1]: at most this fraction of training points lies
            outside a region (0.1, Cockcroft et al. 2020).
        rbf_gamma: the RBF kernel's gamma > 0 on the SVM inputs (0.5, ibid.; with inputs in
            cell units, a length scale of one cell).
        min_segments: a skill becomes an option only with at least this many segments
            (counted after the length filter).
        min_segment_length: segments shorter than this many actions are ignored.
        termination_sharpness: a in beta = exp(a * min(0, d / rho)) (10).
        boundary_tolerance: a state is inside a region when d >= -tolerance * rho (1e-3,
            libsvm's solver tolerance; keeps boundary training points inside).
        merge_duplicates: merge options with the same initiation set that act alike on
            every state they can reach from it before terminating.
        initiation: what the initiation SVM is fitted on: ``"starts"``, the segments'
            first states (Cockcroft et al. 2020, the dissertation), or ``"segments"``,
            every state a segment acts in, so the option can also be called part-way
            along the paths it was demonstrated on.
        termination: which segment ends the termination SVM is fitted on:
            ``"uncensored"`` (default) leaves out the censored ones, a segment that ends its
            demonstration in a state where the same skill acts in another segment: the
            demonstrator stopped there because its task ended, and the skill is seen
            carrying on from there, so that end is no evidence that the skill terminates (a
            skill whose every end is censored keeps them all); ``"ends"``, every segment's
            last state, is the dissertation's.
        initiation_reach: ``None`` (default, the dissertation's) or a probability p in
            (0, 1]: also admit to the initiation set every state from which the option,
            run on the skills' MDP for at most ``max_option_steps`` steps, stops inside its
            termination region with probability at least p (`npbrs.skills.competence`),
            so an option fitted on one start cell can be called wherever it works.
    """

    nu: float = 0.1
    rbf_gamma: float = 0.5
    min_segments: int = 5
    min_segment_length: int = 2
    termination_sharpness: float = 10.0
    boundary_tolerance: float = 1e-3
    merge_duplicates: bool = True
    initiation: str = "starts"
    termination: str = "uncensored"
    initiation_reach: float | None = None

    def __post_init__(self):
        if not 0.0 < float(self.nu) <= 1.0:
            raise InputError(f"nu must lie in (0, 1], got {self.nu}")
        for name in ("rbf_gamma", "termination_sharpness"):
            value = float(getattr(self, name))
            if not (value > 0 and np.isfinite(value)):
                raise InputError(f"{name} must be positive and finite, got {value}")
        if not 0.0 <= float(self.boundary_tolerance) < 1.0:
            raise InputError(
                f"boundary_tolerance must lie in [0, 1), got {self.boundary_tolerance}"
            )
        check_choice("initiation", self.initiation, INITIATION_SOURCES)
        check_choice("termination", self.termination, TERMINATION_SOURCES)
        reach = self.initiation_reach
        if reach is not None and (
            isinstance(reach, bool)
            or not isinstance(reach, int | float)
            or not 0.0 < float(reach) <= 1.0
        ):
            raise InputError(
                f"initiation_reach must be null or a probability in (0, 1], got {reach!r}"
            )
        for name in ("min_segments", "min_segment_length"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or int(value) < 1:
                raise InputError(f"{name} must be a positive integer, got {value}")


class OptionBuild(NamedTuple):
    """What `build_options` returns.

    Attributes:
        library: the `OptionLibrary`, in skill-slot order (duplicates merged).
        segments: the segments each option's SVMs were fitted on, by skill slot.
        skipped: one record per skill that did not become an option, with the reason.
        merged: one record per merge of duplicate options.
    """

    library: OptionLibrary
    segments: dict[int, SkillSegments]
    skipped: list[dict]
    merged: list[dict]


def greedy_policies(
    segmentation: SegmentationResult, mdp: TabularMDP, features: ArrayLike, skills: ArrayLike
) -> np.ndarray:
    """int32[len(skills), S]: argmax_a Q_k(s, a) of each skill's soft Q (``features``
    float[S, d], ``skills`` int[K'] slot indices)."""
    log_policies = np.asarray(segmentation.skill_log_policies(mdp, features))  # [S, A, K]
    skills = np.asarray(skills, np.int64)
    return np.argmax(log_policies[:, :, skills], axis=1).T.astype(np.int32)


def _check_inputs(inputs, num_states: int) -> np.ndarray:
    inputs = np.asarray(inputs, np.float64)
    if inputs.ndim != 2 or inputs.shape[0] != num_states:
        raise InputError(
            f"SVM inputs must have shape (num_states={num_states}, D), got "
            f"{inputs.shape} (see npbrs.skills.svm_inputs)"
        )
    if not np.all(np.isfinite(inputs)):
        raise InputError("SVM inputs must be finite")
    return inputs


def _check_features_and_modes(segmentation, n: int) -> None:
    features = np.asarray(segmentation.features, bool)
    modes = np.asarray(segmentation.modes)
    lengths = np.asarray(segmentation.lengths)
    real = np.arange(modes.shape[1])[None, :] < lengths[:, None]
    rows = np.broadcast_to(np.arange(n)[:, None], modes.shape)
    used = features[rows[real], modes[real]]
    if not used.all():
        i = int(rows[real][~used][0])
        raise InputError(
            f"trajectory {i} uses a skill that is not in its feature row: the "
            "segmentation is inconsistent"
        )


def build_options(
    segmentation: SegmentationResult,
    trajectories: Trajectories,
    mdp: TabularMDP,
    features: ArrayLike,
    inputs: ArrayLike,
    config: OptionsConfig | None = None,
    *,
    skills: ArrayLike | None = None,
    trajectory_tasks: Iterable[str] | None = None,
    domain: dict | None = None,
    inputs_description: dict | None = None,
    max_option_steps: int = 100,
) -> OptionBuild:
    """Turn a segmentation's skills into an option library.

    Args:
        segmentation: a `npbrs.bphmm.segment.SegmentationResult` (or anything with its
            ``modes``, ``lengths``, ``features``, ``active_skills``, ``segments(i)``,
            ``skill_log_policies(mdp, features)`` and ``config.soft_vi``).
        trajectories: the N demonstrations it segmented (previous ones first).
        mdp: the skills' MDP, the one the segmentation ran on (usually without terminal
            states); its dynamics give the soft Q of each skill.
        features: float[S, d] reward features phi of the segmentation.
        inputs: float[S, D] SVM inputs x(s) (`npbrs.skills.svm_inputs`).
        config: `OptionsConfig`.
        skills: slots to turn into options (default: every active slot). A requested slot
            with no segments is an error; active slots without enough segments are skipped.
        trajectory_tasks: a task name per trajectory, for the provenance's per-task counts.
        domain: the domain description stored with the library (default: the
            segmentation's ``domain``).
        inputs_description: how ``inputs`` were made, stored with the library's settings.
        max_option_steps: the learner's cap on an option's steps; the horizon of
            ``config.initiation_reach``.
    """
    config = OptionsConfig() if config is None else config
    if not isinstance(config, OptionsConfig):
        raise InputError(f"config must be an OptionsConfig, got {type(config).__name__}")
    segments = skill_segments(segmentation, trajectories)
    trajectories.validate(mdp.num_states, mdp.num_actions)
    n = int(np.asarray(segmentation.modes).shape[0])
    _check_features_and_modes(segmentation, n)
    inputs = _check_inputs(inputs, mdp.num_states)
    num_slots = int(np.asarray(segmentation.features).shape[1])
    if trajectory_tasks is not None:
        trajectory_tasks = [str(t) for t in trajectory_tasks]
        if len(trajectory_tasks) != n:
            raise InputError(
                f"trajectory_tasks names {len(trajectory_tasks)} trajectories, "
                f"the segmentation has {n}"
            )
    if skills is None:
        candidates = [int(k) for k in segmentation.active_skills]
    else:
        candidates = [int(k) for k in np.asarray(skills).reshape(-1)]
        for k in candidates:
            if not 0 <= k < num_slots:
                raise InputError(f"skill slot {k} out of range [0, {num_slots})")
            if k not in segments:
                raise InputError(
                    f"skill slot {k} has no segments in this segmentation, so there is "
                    f"nothing to fit its initiation and termination on; slots with "
                    f"segments: {', '.join(map(str, segments)) or 'none'}"
                )

    skipped, kept = [], []
    for k in candidates:
        if k not in segments:
            skipped.append({"skill": k, "reason": "no segments"})
            continue
        long_enough = segments[k].keep(segments[k].lengths >= config.min_segment_length)
        if long_enough.num_segments < config.min_segments:
            skipped.append(
                {
                    "skill": k,
                    "reason": f"{long_enough.num_segments} of its {segments[k].num_segments} "
                    f"segments have at least {config.min_segment_length} actions; "
                    f"min_segments is {config.min_segments}",
                }
            )
            continue
        kept.append(long_enough)

    num_states = mdp.num_states
    policies = (
        greedy_policies(segmentation, mdp, features, [s.skill for s in kept])
        if kept
        else np.zeros((0, num_states), np.int32)
    )
    initiation, policy, termination, provenance, used = [], [], [], [], {}
    states = np.asarray(trajectories.states)
    for segs, greedy in zip(kept, policies, strict=True):
        if config.initiation == "starts":
            start = fit_region(inputs[segs.start_states], inputs, config.nu, config.rbf_gamma)
        else:  # every acting state, each distinct one once, weighted by its count
            acting = np.concatenate(
                [
                    states[i, f:e]
                    for i, f, e in zip(segs.trajectory, segs.first, segs.stop, strict=True)
                ]
            )
            distinct, counts = np.unique(acting, return_counts=True)
            start = fit_region(inputs[distinct], inputs, config.nu, config.rbf_gamma, counts)
        ends = segs.end_states
        if config.termination == "uncensored":
            ends = _uncensored_ends(segs, states, np.asarray(trajectories.lengths), num_states)
        stop = fit_region(inputs[ends], inputs, config.nu, config.rbf_gamma)
        region = start.region(config.boundary_tolerance)
        if not region.any():
            skipped.append({"skill": segs.skill, "reason": "empty initiation set"})
            continue
        initiation.append(region)
        policy.append(greedy)
        termination.append(stop.membership(config.termination_sharpness))
        provenance.append(_provenance(segs, trajectory_tasks))
        used[segs.skill] = segs
    options = Options(
        np.asarray(initiation, bool).reshape(-1, num_states),
        np.asarray(policy, np.int32).reshape(-1, num_states),
        np.asarray(termination, np.float32).reshape(-1, num_states),
    )
    if config.initiation_reach is not None:
        options = extend_initiation(options, mdp, max_option_steps, config.initiation_reach)
    settings = {
        "options": asdict(config),
        "inputs": dict(inputs_description or {}),
        "soft_vi": asdict(segmentation.config.soft_vi),
    }
    if config.initiation_reach is not None:
        settings["max_option_steps"] = int(max_option_steps)
    library = OptionLibrary(
        options,
        tuple(provenance),
        mdp.num_actions,
        dict(domain if domain is not None else getattr(segmentation, "domain", {}) or {}),
        settings,
    )
    merged: list[dict] = []
    if config.merge_duplicates:
        library, merged = merge_duplicates(library, mdp)
    return OptionBuild(library, used, skipped, merged)


def _uncensored_ends(
    segs: SkillSegments, states: np.ndarray, lengths: np.ndarray, num_states: int
) -> np.ndarray:
    """The segments' end states less the censored ones (see `OptionsConfig.termination`)."""
    acting = np.zeros(num_states, bool)
    for i, f, e in zip(segs.trajectory, segs.first, segs.stop, strict=True):
        acting[states[i, f:e]] = True
    censored = (segs.stop == lengths[segs.trajectory]) & acting[segs.end_states]
    return segs.end_states if censored.all() else segs.end_states[~censored]


def _provenance(segs: SkillSegments, trajectory_tasks) -> dict:
    record = {
        "name": f"skill {segs.skill}",
        "skills": [segs.skill],
        "num_segments": segs.num_segments,
        "mean_segment_length": round(float(segs.lengths.mean()), 4),
        "num_start_states": int(np.unique(segs.start_states).size),
        "num_end_states": int(np.unique(segs.end_states).size),
    }
    if trajectory_tasks is not None:
        per_task: dict[str, int] = {}
        for i in segs.trajectory:
            per_task[trajectory_tasks[i]] = per_task.get(trajectory_tasks[i], 0) + 1
        record["segments_per_task"] = per_task
        record["tasks"] = list(per_task)
    return record
