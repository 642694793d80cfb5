"""Experiment 4.3: learning with hand-crafted hallway options in four-rooms (Fig. 4.8, B.2, B.3).

Goal G1 is a hallway cell, reachable by options alone; goal G2 lies inside a room, so the
last steps from the hallway need primitive actions. For each goal, SMDP Q-learning over
primitives plus the 8 hallway options is compared with Q-learning over primitives only
(gamma=0.9, alpha=0.125, epsilon=0.1, random start state per episode, 10 seeds). The
dissertation's finding: options give a jumpstart, i.e. fewer steps in the first episodes.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from npbrs.curriculum.metrics import MetricsConfig
from npbrs.envs import HALLWAYS, StateSet, Task, make_four_rooms, make_mdp
from npbrs.folders import output_folder
from npbrs.io import atomic_savefig, atomic_write_json, run_metadata
from npbrs.limits import MAX_SEEDS, MAX_STEPS, SEED_MAX, check_seeds
from npbrs.rl import LearnerConfig, hallway_options, optimal_steps
from npbrs.runner import Arm, jumpstart_summary, learn_arms
from npbrs.settings import Validated, setting

__all__ = ["Config", "GOALS", "run"]

#: G1 is the hallway between the top-right and bottom-right rooms (as in Sutton et al. 1999);
#: G2 is a cell of the bottom-right room two steps below it.
GOALS = {"G1": HALLWAYS["right"], "G2": (9, 9)}
ARMS = ("primitives", "options")


@dataclass(frozen=True)
class Config(Validated):
    """Settings of experiment 4.3 (Appendix B): the dissertation's values are the defaults
    (the learners': `LearnerConfig`'s, gamma 0.9, alpha 0.125, epsilon 0.1, 200 episodes).

    ``metrics.first_episodes`` (10) are the episodes of the jumpstart, the mean steps the
    results report (`npbrs.curriculum.metrics.MetricsConfig`, whose other settings are
    those of the curriculum's and taxi's transfer metrics, not used here)."""

    seeds: int = setting(10, low=1, high=MAX_SEEDS)
    seed: int = setting(0, low=0, high=SEED_MAX)
    max_steps: int = setting(1000, low=1, high=MAX_STEPS)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    metrics: MetricsConfig = field(default_factory=lambda: MetricsConfig(first_episodes=10))

    def check(self) -> None:
        check_seeds(self.seeds, self.seed)
        self.metrics.check_episodes(self.learner.episodes, ("first_episodes",))


def goal_task(name: str, max_steps: int) -> Task:
    """Reach ``GOALS[name]`` from a uniformly random other cell."""
    return Task(name, StateSet(None), StateSet(GOALS[name]), f"reach {name}", max_steps=max_steps)


def run(config: Config, out_dir: str | os.PathLike, progress: bool = False) -> dict:
    """Run both arms on both goals, write figures and ``results.json``; return the results."""
    with output_folder(out_dir, command="hallway-options") as out:
        return _run(config, out, progress)


def _run(config: Config, out: Path, progress: bool = False) -> dict:
    started = time.perf_counter()
    domain = make_four_rooms()
    options = hallway_options(domain)
    seeds = [config.seed + i for i in range(config.seeds)]
    learner = config.learner
    bar = _progress(len(GOALS), progress)
    results: dict = {}
    for goal in GOALS:
        mdp = make_mdp(domain, goal_task(goal, config.max_steps))
        curves = learn_arms(
            {"primitives": Arm(None, learner), "options": Arm(options, learner)}, mdp, seeds
        )
        results[goal] = {
            "cell": list(GOALS[goal]),
            "optimal_steps": optimal_steps(mdp),
            **{arm: jumpstart_summary(curves[arm], config.metrics.first_episodes) for arm in ARMS},
        }
        results[goal]["options_fewer_steps_first_episodes"] = (
            results[goal]["options"]["mean_steps_first_episodes"]
            < results[goal]["primitives"]["mean_steps_first_episodes"]
        )
        bar.update(1)
    bar.close()
    _figures(results, out)
    results = {**run_metadata(config, config.seed, time.perf_counter() - started), **results}
    results["seeds"] = seeds
    atomic_write_json(out / "results.json", results)
    return results


def _progress(total: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="hallway-options goals", unit="goal", disable=not enabled)


def _figures(results: dict, out: Path) -> None:
    from npbrs.plotting import plot_curves, plt

    def curves(goal, key):
        return {arm: np.asarray(results[goal][arm][key], float) for arm in ARMS}

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, goal in zip(axes, GOALS, strict=True):
        plot_curves(ax, curves(goal, "steps_per_episode"), "steps per episode", log=True)
        ax.set_title(f"goal {goal} {tuple(results[goal]['cell'])}")
    fig.tight_layout()
    atomic_savefig(fig, out / "fig4_8_steps_per_episode.png", dpi=110)
    plt.close(fig)

    for goal, name in (("G1", "figB2_G1.png"), ("G2", "figB3_G2.png")):
        fig, axes = plt.subplots(1, 3, figsize=(15, 4))
        steps = curves(goal, "steps_per_episode")
        plot_curves(axes[0], steps, "steps per episode", log=True)
        plot_curves(axes[1], curves(goal, "returns_per_episode"), "total reward per episode")
        plot_curves(
            axes[2], {k: np.cumsum(v, axis=1) for k, v in steps.items()}, "cumulative time steps"
        )
        fig.suptitle(f"four-rooms, goal {goal} {tuple(results[goal]['cell'])}")
        fig.tight_layout()
        atomic_savefig(fig, out / name, dpi=110)
        plt.close(fig)
