"""Taxi's sub-tasks found by NPBRS from plain demonstrations, and options made of them.

Taxi-v4 (Dietterich's MAXQ example): the taxi fetches a passenger waiting at one of four
landmarks (R, G, Y, B), picks them up, drives to their destination (another landmark) and
drops them off; -1 per step, -10 for an illegal pickup or dropoff, +20 for the delivery.
MAXQ writes the task as Get and Put, both made of Navigate(t) to a landmark t. The run:

1. **demonstrate**: ``demos`` episodes of the optimal policy (ties broken at random) from
   Taxi's random starts, in the real env (`npbrs.envs.expert.roll_out`);
2. **segment** them with NPBRS (`npbrs.bphmm.segment.segment`, the ``npbrs`` settings) on
   the reward features ``npbrs.reward_features`` (`npbrs.envs.features`), run until R-hat
   <= ``npbrs.until_rhat``;
3. **score** the chosen segmentation against Taxi's sub-tasks, known from the states: the
   *phase* of each action (fetch while the passenger waits, deliver while they ride) and
   its *target* landmark (the passenger's in fetch, the destination in deliver):
   - the switch at the pickup: per demonstration, the skill switch nearest to the boundary
     between the pickup action and the next one; "within 1 step" when it is at most one
     action from that boundary;
   - purity against a labelling c (the target; the phase and target): each skill's most
     frequent label, the fraction of all actions that carry their skill's label,
     sum_k max_c n_kc / sum_kc n_kc. Its converse, sum_c max_k n_kc / n, is 1 when every
     label is served by one skill (a segmentation with a skill per label has both 1);
4. **options** from the skills (`npbrs.skills.build_options`: one-class SVMs on the
   decoded state (row, col, passenger, destination)), then SMDP Q-learning with them
   against Q-learning over primitives on Taxi's own task, ``seeds`` seeds: time to the
   threshold of 2 x the optimal policy's mean episode length, and the jumpstart, with
   bootstrap 95% intervals (`npbrs.curriculum.metrics`, the ``metrics`` settings).

Why the default features are ``"cells"`` (rewards over the taxi's position only): with
``"states"`` one reward, on the delivered states, explains a whole optimal episode, and
with ``"variables"`` one reward per destination does (a reward on "passenger at d" makes
the soft-optimal policy fetch the passenger first), so neither posterior needs a switch at
the pickup. A reward over cells cannot see the passenger, so fetch and deliver must be
different skills whenever their landmarks differ -- and the same skill when they are the
same landmark, which is MAXQ's Navigate(t), shared by Get and Put.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.segment import SegmentationResult, SegmentProblem, segment
from npbrs.curriculum.metrics import (
    MetricsConfig,
    threshold_reduction,
    threshold_steps,
    time_to_threshold,
    transfer_metrics,
)
from npbrs.demos import Demonstrations, save_demonstrations
from npbrs.envs import free_running_mdp
from npbrs.envs.expert import roll_out
from npbrs.envs.features import reward_features
from npbrs.envs.toy_text import gymnasium_model
from npbrs.folders import output_folder
from npbrs.io import atomic_savefig, atomic_write_json, run_metadata, say
from npbrs.limits import MAX_DEMOS, MAX_SEEDS, SEED_MAX, check_seeds
from npbrs.rl import LearnerConfig, optimal_steps
from npbrs.rl.trajectories import trajectories_from_lists
from npbrs.runner import Arm, NPBRSRun, Stages, learn_arms
from npbrs.settings import Validated, setting
from npbrs.skills import OptionsConfig, build_options, describe_inputs, svm_inputs

if TYPE_CHECKING:
    import jax
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from npbrs.envs.tabular import Domain

__all__ = [
    "RENAMED_KEYS",
    "ENV",
    "LANDMARKS",
    "IN_TAXI",
    "Config",
    "run",
    "subtask_labels",
    "pickup_steps",
    "switches_at_pickup",
    "purity",
    "score_segmentation",
    "draw_skill_policy",
    "plot_skill_policies",
]

ENV = "gymnasium:Taxi-v4"
#: Taxi's landmarks in the order of its passenger and destination indices.
LANDMARKS = ("R", "G", "Y", "B")
IN_TAXI = 4  # the passenger index while they ride
PHASES = ("fetch", "deliver")


#: The keys of the older, flat `Config` that are named otherwise now (those moved into a
#: block under their own name are found without it): old key -> key now, for the hint of
#: ``--set`` (`npbrs.commands.arguments.apply_set`).
RENAMED_KEYS = {"features": "npbrs.reward_features"}


@dataclass(frozen=True)
class Config(Validated):
    """Settings of the Taxi experiment (the defaults are the run the README reports).

    Attributes:
        demos: optimal demonstrations from Taxi's random starts. Not a
            `npbrs.runner.DemonstrationSettings` block: that one sets a Q-learning teacher
            (its episodes, its ties), and Taxi's demonstrator is value iteration, exact
            (``discount_expert``), its ties broken at random.
        seed: root seed: demonstrations, NPBRS, and the first learner seed.
        npbrs: the NPBRS run (`npbrs.runner.NPBRSRun`): here 4 chains of 200 warmup
            sweeps, then blocks until R-hat of the log joint and of K+ is at most
            ``until_rhat`` 1.05 (and their bulk ESS at least 100), at least ``samples`` 400
            of them, at most ``max_sweeps`` 8000 per chain; K_max 10; the skills' reward
            features ``reward_features`` ``"cells"`` (see the module docstring);
            ``iterative_start`` is unused (one run, not iterative).
        seeds: the learners' seeds.
        learner: the tabular learners (gamma 0.99, alpha 0.1, 1000 episodes, options of at
            most 50 steps).
        options: how skills become options.
        metrics: the transfer metrics of the options against Q-learning
            (`npbrs.curriculum.metrics.MetricsConfig`, the curriculum's defaults).
        discount_expert: the discount of the demonstrator's value iteration.
    """

    demos: int = setting(300, low=1, high=MAX_DEMOS)
    seed: int = setting(0, low=0, high=SEED_MAX)
    npbrs: NPBRSRun = field(
        default_factory=lambda: NPBRSRun(
            chains=4,
            warmup=200,
            samples=400,
            max_skills=10,
            until_rhat=1.05,
            max_sweeps=8000,
            reward_features="cells",
        )
    )
    seeds: int = setting(10, low=1, high=MAX_SEEDS)
    learner: LearnerConfig = field(
        default_factory=lambda: LearnerConfig(
            discount=0.99, learning_rate=0.1, episodes=1000, max_option_steps=50
        )
    )
    options: OptionsConfig = field(default_factory=OptionsConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    discount_expert: float = setting(0.99, low=0.0, high=1.0, low_open=True, high_open=True)

    def check(self) -> None:
        check_seeds(self.seeds, self.seed)
        self.metrics.check_episodes(self.learner.episodes)


# ---------------------------------------------------------------- Taxi's sub-tasks


def subtask_labels(state_table: np.ndarray, states: np.ndarray, lengths: np.ndarray):
    """(phase, target): int[N, T] each, per action: phase 0 fetch / 1 deliver, target the
    landmark index 0-3 (the passenger's in fetch, the destination in deliver); -1 in the
    padding. ``states`` int[N, T + 1] of Taxi (fields row, col, passenger, destination)."""
    states = np.asarray(states)
    lengths = np.asarray(lengths)
    acting = states[:, :-1]
    passenger, destination = state_table[acting, 2], state_table[acting, 3]
    riding = passenger == IN_TAXI
    phase = riding.astype(np.int32)
    target = np.where(riding, destination, passenger).astype(np.int32)
    real = np.arange(acting.shape[1])[None, :] < lengths[:, None]
    return np.where(real, phase, -1), np.where(real, target, -1)


def pickup_steps(state_table: np.ndarray, states: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """int[N]: per demonstration the step of its (first) successful pickup action, -1 if none."""
    states = np.asarray(states)
    riding = state_table[states, 2] == IN_TAXI  # [N, T + 1]
    picks = ~riding[:, :-1] & riding[:, 1:]
    real = np.arange(picks.shape[1])[None, :] < np.asarray(lengths)[:, None]
    picks &= real
    return np.where(picks.any(axis=1), np.argmax(picks, axis=1), -1)


def switches_at_pickup(
    modes: np.ndarray, pickups: np.ndarray, lengths: np.ndarray, tolerance: int = 1
) -> dict:
    """How close the skill switches come to the pickups.

    A switch at u (1 <= u < length) means the skill of action u differs from that of action
    u - 1; a pickup at step p has its boundary at p + 1. Per demonstration with a pickup:
    the offset u - (p + 1) of the switch nearest the boundary (None without any switch);
    ``within`` counts the offsets of at most ``tolerance`` in size.
    """
    offsets = []
    for i in np.flatnonzero(np.asarray(pickups) >= 0):
        z = np.asarray(modes[i, : lengths[i]])
        switches = np.flatnonzero(z[1:] != z[:-1]) + 1
        if switches.size == 0:
            offsets.append(None)
            continue
        shifted = switches - (int(pickups[i]) + 1)
        offsets.append(int(shifted[np.argmin(np.abs(shifted))]))
    near = [o for o in offsets if o is not None and abs(o) <= tolerance]
    values, counts = np.unique([o for o in offsets if o is not None], return_counts=True)
    return {
        "demonstrations_with_pickup": len(offsets),
        "within": len(near),
        "fraction_within": len(near) / len(offsets) if offsets else float("nan"),
        "tolerance": int(tolerance),
        "without_any_switch": sum(o is None for o in offsets),
        "offset_counts": {str(int(v)): int(c) for v, c in zip(values, counts, strict=True)},
    }


def purity(modes: np.ndarray, labels: np.ndarray, lengths: np.ndarray) -> dict:
    """Purity of the skills against ``labels`` (both int[N, T], -1 padding) and its converse.

    ``purity``: sum_k max_c n_kc / n; ``converse``: sum_c max_k n_kc / n; ``table``: n_kc as
    {skill: {label: count}}, with n_kc the actions of skill k that carry label c.
    """
    real = np.arange(modes.shape[1])[None, :] < np.asarray(lengths)[:, None]
    skills, classes = np.asarray(modes)[real], np.asarray(labels)[real]
    skill_ids, skill_index = np.unique(skills, return_inverse=True)
    class_ids, class_index = np.unique(classes, return_inverse=True)
    counts = np.zeros((skill_ids.size, class_ids.size), np.int64)
    np.add.at(counts, (skill_index, class_index), 1)
    total = max(int(counts.sum()), 1)
    return {
        "purity": float(counts.max(axis=1).sum() / total),
        "converse": float(counts.max(axis=0).sum() / total),
        "table": {
            str(int(k)): {
                str(int(c)): int(counts[a, b]) for b, c in enumerate(class_ids) if counts[a, b]
            }
            for a, k in enumerate(skill_ids)
        },
    }


def _label_names(phase: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """(phase, target) as one label 0..7 (phase * 4 + target) and the names of the 8."""
    joint = np.where(phase >= 0, phase * len(LANDMARKS) + target, -1)
    names = [f"{p} {t}" for p in PHASES for t in LANDMARKS]
    return joint, names


def score_segmentation(
    result: SegmentationResult, state_table: np.ndarray, states: np.ndarray, lengths: np.ndarray
) -> dict:
    """The chosen segmentation against Taxi's sub-tasks (see the module docstring):
    ``states`` int[N, T + 1] and ``lengths`` int[N] are the segmented trajectories'."""
    phase, target = subtask_labels(state_table, states, lengths)
    joint, names = _label_names(phase, target)
    modes = np.asarray(result.modes)
    by_target = purity(modes, target, lengths)
    by_phase_target = purity(modes, joint, lengths)
    skills = []
    for k, row in by_target["table"].items():
        share = max(row.values()) / sum(row.values())
        main = LANDMARKS[int(max(row, key=row.get))]
        joint_row = by_phase_target["table"][k]
        skills.append(
            {
                "skill": int(k),
                "actions": sum(row.values()),
                "target": main,
                "target_share": round(share, 4),
                "by_phase_and_target": {names[int(c)]: n for c, n in joint_row.items()},
            }
        )
    return {
        "switch_at_pickup": switches_at_pickup(
            modes, pickup_steps(state_table, states, lengths), lengths
        ),
        "purity_target": round(by_target["purity"], 4),
        "converse_purity_target": round(by_target["converse"], 4),
        "purity_phase_and_target": round(by_phase_target["purity"], 4),
        "converse_purity_phase_and_target": round(by_phase_target["converse"], 4),
        "skills": skills,
    }


# ---------------------------------------------------------------- the run


def run(config: Config, out_dir: str | os.PathLike, progress: bool = False) -> dict:
    """Run the experiment; write ``results.json``, the figures, the demonstrations, the
    segmentation and the option library into ``out_dir`` (as one unit); return the results."""
    with output_folder(out_dir, command="taxi") as out:
        return _run(config, out, progress)


def _run(config: Config, out: Path, progress: bool) -> dict:
    started = time.perf_counter()
    model = gymnasium_model(ENV)
    domain, mdp = model.domain, model.mdp
    description = {"env": domain.name, "params": dict(domain.params)}
    stages = Stages()

    say(progress, f"{config.demos} optimal Taxi demonstrations")
    rollouts = roll_out(model, 0.0, config.demos, config.seed, config.discount_expert)
    trajectories = trajectories_from_lists(rollouts.states, rollouts.actions)
    save_demonstrations(
        out / "demonstrations.json",
        Demonstrations(domain.name, dict(domain.params), trajectories),
        observations=True,
    )
    stages.lap("demonstrate")

    npbrs = config.npbrs
    say(progress, f"NPBRS: {npbrs.chains} chains, features {npbrs.reward_features!r}")
    features = reward_features(domain, npbrs.reward_features)
    skills_mdp = free_running_mdp(domain)
    result = segment(
        SegmentProblem(trajectories, skills_mdp, jnp.asarray(features), domain=description),
        npbrs.model(),
        npbrs.settings(config.seed, progress_bar=progress),
    )
    result.save(out / "segmentation")
    stages.lap("segment")

    states, lengths = np.asarray(trajectories.states), np.asarray(trajectories.lengths)
    scores = score_segmentation(result, domain.state_table, states, lengths)

    say(progress, f"options, then SMDP Q-learning vs Q-learning ({config.seeds} seeds)")
    build = build_options(
        result,
        trajectories,
        skills_mdp,
        jnp.asarray(features),
        svm_inputs(domain),
        config.options,
        domain=description,
        inputs_description=describe_inputs(domain),
        max_option_steps=config.learner.max_option_steps,
    )
    build.library.save(out / "library")
    seeds = [config.seed + j for j in range(config.seeds)]
    learner = config.learner
    curves = learn_arms(
        {"options": Arm(build.library.options, learner), "primitives": Arm(None, learner)},
        mdp,
        seeds,
    )
    with_options, primitives = curves["options"], curves["primitives"]
    optimum = optimal_steps(mdp)
    settings = config.metrics
    threshold = threshold_steps(optimum, settings.threshold_factor)
    floor = -10.0 * mdp.max_steps  # every step an illegal action: the lowest return
    common = {
        "threshold_steps": threshold,
        "seed": config.seed,
        "window": settings.window,
        "num_resamples": settings.num_resamples,
    }
    metrics = transfer_metrics(
        with_options,
        primitives,
        floor=floor,
        first_episodes=settings.first_episodes,
        last_episodes=settings.last_episodes,
        **common,
    )
    baseline = time_to_threshold(primitives.steps, **common)
    reduction = threshold_reduction(with_options.steps, primitives.steps, **common)
    stages.lap("options_and_learning")

    _figures(out, domain, result, features, scores, with_options, primitives, threshold)
    stages.lap("figures")
    results = {
        **run_metadata(config, config.seed, time.perf_counter() - started),
        "env": description,
        "stage_seconds": stages.seconds,
        "demonstrations": {
            "episodes": config.demos,
            "mean_length": round(float(rollouts.lengths.mean()), 4),
            "all_terminated": bool(rollouts.terminated.all()),
            "mean_return": round(float(rollouts.returns.mean()), 4),
        },
        "segmentation": {
            "num_skills": result.num_skills,
            "features": npbrs.reward_features,
            "sweeps_per_chain": result.run["num_warmup"] + result.run["num_samples"],
            **{
                key: result.run.get(key)
                for key in (
                    "num_chains",
                    "converged",
                    "rhat_log_joint",
                    "rhat_num_skills",
                    "ess_log_joint",
                    "ess_num_skills",
                    "wall_seconds",
                )
            },
        },
        "subtasks": scores,
        "options": {
            "num_options": build.library.num_options,
            "skipped_skills": build.skipped,
            "merged_options": build.merged,
            "names": list(build.library.names),
        },
        "learning": {
            "seeds": seeds,
            "optimal_mean_steps": round(optimum, 4),
            "threshold_steps": round(threshold, 4),
            "options_vs_q_learning": metrics,
            "q_learning_time_to_threshold": baseline,
            "threshold_reduction": reduction,
        },
    }
    atomic_write_json(out / "results.json", results)
    return results


# ---------------------------------------------------------------- figures


def _taxi_walls(ax, desc) -> None:
    """Taxi's thin walls: a ``|`` in its map between two cells of a row."""
    for r, line in enumerate(desc[1:-1]):
        for j, ch in enumerate(line):
            if ch == b"|" and 0 < j < len(line) - 1:
                x = j / 2 - 0.5  # between cells j / 2 - 1 and j / 2
                ax.plot([x, x], [r - 0.5, r + 0.5], color="k", lw=3)


def draw_skill_policy(
    ax: Axes,
    domain: Domain,
    log_policy: np.ndarray | jax.Array,
    passenger: int,
    destination: int,
    title: str,
    desc: np.ndarray,
    locs: Sequence[tuple[int, int]],
    highlight: int | None = None,
) -> None:
    """A skill's greedy action in every cell of Taxi's map, with the passenger at
    ``passenger`` (4: riding) and the destination ``destination``; ``log_policy`` is
    float[S, A], ``desc`` and ``locs`` the env's map and landmarks; landmark ``highlight``
    (an index into `LANDMARKS`) lettered in red."""
    from npbrs.plotting import action_moves, draw_map

    moves = action_moves(domain)
    draw_map(ax, domain, title)
    _taxi_walls(ax, desc)
    for j, (r, c) in enumerate(locs):
        ax.text(
            c,
            r,
            LANDMARKS[j],
            ha="center",
            va="center",
            fontsize=14,
            zorder=0,
            color="tab:red" if j == highlight else "0.75",
        )
    for r in range(len(domain.grid)):
        for c in range(len(domain.grid[0])):
            a = int(np.argmax(log_policy[domain.encode((r, c, passenger, destination))]))
            dr, dc = moves[a]
            if dr or dc:
                ax.arrow(
                    c - 0.3 * dc,
                    r - 0.3 * dr,
                    0.45 * dc,
                    0.45 * dr,
                    head_width=0.15,
                    length_includes_head=True,
                    color="tab:blue",
                )
            else:
                ax.text(
                    c,
                    r,
                    "P" if a == 4 else "D",
                    ha="center",
                    va="center",
                    color="tab:red",
                    fontsize=9,
                )


def plot_skill_policies(
    domain: Domain, log_policies: np.ndarray | jax.Array, skills: list[dict]
) -> Figure:
    """A figure of each skill (a column; ``skills`` as `score_segmentation` lists them) on
    Taxi's map: its greedy actions with the passenger waiting at the skill's landmark
    (fetch, top) and riding towards it (deliver, bottom). ``log_policies``: float[S, A, K]."""
    import gymnasium

    from npbrs.plotting import plt

    unwrapped = gymnasium.make("Taxi-v4").unwrapped
    columns = max(len(skills), 1)
    figure, axes = plt.subplots(2, columns, figsize=(3 * columns, 6.4), squeeze=False)
    for col, skill in enumerate(skills):
        k = skill["skill"]
        target = LANDMARKS.index(skill["target"])
        # fetch: the passenger waits at the skill's landmark; deliver: riding, bound there
        settings = {"fetch": (target, (target + 1) % len(LANDMARKS)), "deliver": (IN_TAXI, target)}
        for row, (phase, (passenger, destination)) in enumerate(settings.items()):
            title = (
                f"skill {k}: {skill['target']} ({skill['target_share']:.0%})\n{phase}"
                if row == 0
                else phase
            )
            draw_skill_policy(
                axes[row, col],
                domain,
                log_policies[:, :, k],
                passenger,
                destination,
                title,
                unwrapped.desc,
                unwrapped.locs,
                highlight=target if row == 0 else None,
            )
    return figure


def _figures(
    out: Path, domain, result, features, scores, with_options, primitives, threshold
) -> None:
    from npbrs.plotting import plot_curves, plt

    log_policies = result.skill_log_policies(free_running_mdp(domain), jnp.asarray(features))
    figure = plot_skill_policies(domain, log_policies, scores["skills"])
    figure.suptitle(
        f"Taxi: the skills' greedy actions (purity against the target "
        f"{scores['purity_target']:.2f})"
    )
    figure.tight_layout()
    atomic_savefig(figure, out / "skills.png")
    plt.close(figure)

    offsets = scores["switch_at_pickup"]["offset_counts"]
    figure, ax = plt.subplots(figsize=(5, 3.2))
    keys = sorted(offsets, key=int)
    ax.bar([int(k) for k in keys], [offsets[k] for k in keys], color="tab:blue")
    ax.set_xlabel("nearest skill switch - (pickup step + 1)")
    ax.set_ylabel("demonstrations")
    ax.set_title("Switches against the pickup")
    figure.tight_layout()
    atomic_savefig(figure, out / "switches.png")
    plt.close(figure)

    figure, ax = plt.subplots(figsize=(6, 3.6))
    plot_curves(
        ax,
        {
            "SMDP Q-learning with the skills' options": np.asarray(with_options.steps),
            "Q-learning": np.asarray(primitives.steps),
        },
        "steps per episode",
        log=True,
    )
    ax.axhline(threshold, color="k", ls=":", lw=1, label="threshold")
    ax.legend()
    figure.tight_layout()
    atomic_savefig(figure, out / "learning.png")
    plt.close(figure)
