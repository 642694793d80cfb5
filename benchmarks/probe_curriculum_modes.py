"""Where a curriculum task's NPBRS chains disagree: each chain's last state, side by side.

    npbrs curriculum --preset quick --out runs/c          # once: the checkpoints
    python benchmarks/probe_curriculum_modes.py runs/c --task 8 [--pair 6 3]

Reruns task T's NPBRS exactly as the curriculum ran it (the checkpointed earlier result and
demonstrations, the same seed, padding and run settings), so its R-hats are the ones in
``results.json``, and prints for every chain: K+, the log joint, how many of the task's
steps each skill takes, segments per demonstration, and the mean log joint per K+ value
over the kept draws (a used skill's reward prior carries the normaliser
-(d/2) log(2 pi sigma^2), -808.6 nats at d = 880, sigma = 1, so the log joint jumps by about
that much whenever K+ changes). ``--pair J K``: the log-likelihood of skill J's steps under
w_J and under w_K, in every chain, which tells whether J duplicates K.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

import npbrs.bphmm.segment as segment_module
from npbrs.bphmm.segment import SegmentationResult, SegmentProblem, segment
from npbrs.curriculum.checkpoint import derive_seed, load_arrays
from npbrs.curriculum.config import CurriculumConfig
from npbrs.envs import free_running_mdp
from npbrs.envs.features import reward_features
from npbrs.rl.trajectories import Trajectories, concatenate_trajectories


def _demonstrations(checkpoints: Path, task: int) -> Trajectories:
    arrays = load_arrays(checkpoints / f"task-{task:02d}" / "demos" / "demonstrations.npz")
    return Trajectories(*(arrays[name] for name in Trajectories._fields))


def _rerun(out: Path, task: int):
    """Task ``task``'s segment() call as the curriculum made it, with every chain's last
    state (taken from the chosen-state step, which sees them all)."""
    checkpoints = out / "checkpoints"
    config = CurriculumConfig.from_json(
        json.loads((checkpoints / "run.json").read_text())["config"]
    )
    domain = config.make_domain()
    demos = [_demonstrations(checkpoints, i + 1) for i in range(len(config.tasks))]
    previous = previous_trajectories = None
    if task > 1:
        previous = SegmentationResult.load(
            checkpoints / f"task-{task - 1:02d}" / "npbrs" / "segmentation"
        )
        previous_trajectories = concatenate_trajectories(demos[: task - 1])
    captured = {}
    choose = segment_module.best_state  # what segment() calls (from npbrs.bphmm.run)

    def spy(states):
        captured["chains"] = getattr(states, "chain", states)
        return choose(states)

    segment_module.best_state = spy
    npbrs = config.npbrs
    try:
        result = segment(
            SegmentProblem(
                demos[task - 1],
                free_running_mdp(domain),
                reward_features(domain, npbrs.reward_features),
                previous_trajectories=previous_trajectories,
            ),
            None if task > 1 else npbrs.model(),
            npbrs.settings(
                derive_seed(config.seed, task - 1, "npbrs"),
                (
                    sum(int(d.states.shape[0]) for d in demos),
                    max(int(d.actions.shape[1]) for d in demos),
                ),
            ),
            previous,
        )
    finally:
        segment_module.best_state = choose
    return result, captured["chains"], demos[task - 1]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="a curriculum --out folder with checkpoints")
    parser.add_argument("--task", type=int, required=True, help="1-based task number")
    parser.add_argument("--pair", type=int, nargs=2, metavar=("J", "K"))
    args = parser.parse_args(argv)
    result, chains, demos = _rerun(args.out, args.task)
    run = result.run
    print(
        f"task {args.task}: R-hat log joint {run['rhat_log_joint']:.3f}, "
        f"K+ {run['rhat_num_skills']:.3f}; {run['num_samples']} kept sweeps x "
        f"{run['num_chains']} chains; converged {run['converged']}"
    )
    first = int(run["num_previous_trajectories"])
    lengths = np.asarray(demos.lengths)
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    k_draws = np.asarray(result.draws["num_skills"])
    lj_draws = np.asarray(result.draws["log_joint"])
    for c in range(k_draws.shape[0]):
        state = jax.tree.map(lambda x, c=c: np.asarray(x[c]), chains)
        features = state.features[: first + lengths.size]
        modes = state.modes[first : first + lengths.size]
        steps = [modes[i, : lengths[i]] for i in range(lengths.size)]
        taken = np.bincount(np.concatenate(steps), minlength=features.shape[1])
        usage = {int(k): int(taken[k]) for k in np.flatnonzero(features.any(0))}
        segments = [1 + int(np.count_nonzero(np.diff(z))) for z in steps]
        by_k = {
            int(k): round(float(lj_draws[c][k_draws[c] == k].mean()), 1)
            for k in np.unique(k_draws[c])
        }
        print(
            f"chain {c}: K+ {int(features.any(0).sum())}, log joint "
            f"{float(state.log_joint):.1f}; this task's steps per skill {usage}; "
            f"segments {segments}; mean log joint by K+ {by_k}"
        )
        if args.pair:
            j, k = args.pair
            table = state.log_policies
            mine = [
                (states[i, t], actions[i, t])
                for i, z in enumerate(steps)
                for t in np.flatnonzero(z == j)
            ]
            if mine:
                s, a = np.array(mine).T
                print(
                    f"    skill {j}'s {s.size} steps: log-likelihood {table[s, a, j].sum():.1f}"
                    f" under w_{j}, {table[s, a, k].sum():.1f} under w_{k}"
                )


if __name__ == "__main__":
    main()
