"""A segmentation's segments grouped by skill: where each one started and where it ended.

A segment is a maximal run of one mode z in a trajectory, steps [first, stop). Its *start
state* is s_first, the state where the skill took its first action; its *end state* is
s_stop, the state its last action led to: where the next skill took over, or the
trajectory's final state. Those are the states an option of the skill should be started in
and should stop in (call-and-return: an option stops on *entering* a state).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from npbrs.errors import InputError
from npbrs.rl.trajectories import Trajectories

if TYPE_CHECKING:
    from npbrs.bphmm.segment import SegmentationResult

__all__ = ["SkillSegments", "skill_segments", "check_segmentation_inputs"]


class SkillSegments(NamedTuple):
    """The M segments of one skill slot, in trajectory order.

    Attributes:
        skill: the slot.
        trajectory: int[M], the trajectory of each segment.
        first: int[M], its first step; stop: int[M], one past its last step.
        start_states: int[M], s_first; end_states: int[M], s_stop.
    """

    skill: int
    trajectory: np.ndarray
    first: np.ndarray
    stop: np.ndarray
    start_states: np.ndarray
    end_states: np.ndarray

    @property
    def num_segments(self) -> int:
        return int(self.trajectory.shape[0])

    @property
    def lengths(self) -> np.ndarray:
        return self.stop - self.first

    def keep(self, mask: ArrayLike) -> SkillSegments:
        """The segments where ``mask`` (bool[M]) is true."""
        mask = np.asarray(mask, bool)
        return SkillSegments(self.skill, *(np.asarray(x)[mask] for x in self[1:]))


def check_segmentation_inputs(
    segmentation: SegmentationResult, trajectories: Trajectories
) -> np.ndarray:
    """The trajectories' states int[N, T + 1], checked against the segmentation's modes."""
    if not isinstance(trajectories, Trajectories):
        raise InputError(
            f"trajectories must be a Trajectories (the demonstrations the segmentation "
            f"covers), got {type(trajectories).__name__}"
        )
    modes = np.asarray(segmentation.modes)
    lengths = np.asarray(segmentation.lengths)
    states = np.asarray(trajectories.states)
    n = modes.shape[0]
    if trajectories.num_trajectories != n:
        raise InputError(
            f"the segmentation covers {n} trajectories, got {trajectories.num_trajectories}; "
            "in iterative mode pass the previous and the new demonstrations, in that order"
        )
    if not np.array_equal(np.asarray(trajectories.lengths), lengths):
        raise InputError(
            "the trajectories' lengths differ from the segmentation's: they are "
            "not the demonstrations it segmented"
        )
    if n and (states.shape[1] < lengths.max() + 1 or modes.shape[1] < lengths.max()):
        raise InputError("trajectories or modes are shorter than the segmentation's lengths")
    real = np.arange(modes.shape[1])[None, :] < lengths[:, None]
    num_slots = np.asarray(segmentation.features).shape[1]
    if np.any(real & ((modes < 0) | (modes >= num_slots))):
        raise InputError(f"modes must lie in [0, {num_slots}) on every real step")
    return states


def skill_segments(
    segmentation: SegmentationResult, trajectories: Trajectories
) -> dict[int, SkillSegments]:
    """Every slot's segments, for the slots some real step uses (keys in slot order).

    Args:
        segmentation: a `npbrs.bphmm.segment.SegmentationResult` (``modes``, ``lengths``,
            ``segments(i)``).
        trajectories: the N demonstrations it segmented (previous ones first in iterative
            mode), with ``states`` int[N, T + 1].
    """
    states = check_segmentation_inputs(segmentation, trajectories)
    rows: dict[int, list[tuple[int, int, int]]] = {}
    for i in range(states.shape[0]):
        for skill, first, stop in segmentation.segments(i):
            rows.setdefault(int(skill), []).append((i, int(first), int(stop)))
    out = {}
    for skill in sorted(rows):
        table = np.asarray(rows[skill], np.int64)
        trajectory, first, stop = table.T
        out[skill] = SkillSegments(
            skill, trajectory, first, stop, states[trajectory, first], states[trajectory, stop]
        )
    return out
