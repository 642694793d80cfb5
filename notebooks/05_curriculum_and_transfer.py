# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: -all
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 5. The curriculum and transfer metrics
#
# What this notebook shows: the result of the whole method (Algorithm 4) on the
# code-game-world curriculum, as shipped in `models/curriculum-quick/` (the output of
# `npbrs curriculum --preset quick`, seed 0): the option library after task 8, the number
# of options after every task, and Taylor & Stone's transfer metrics with bootstrap
# intervals. Then the metrics are computed anew on learning curves of task 8 with the
# shipped library, and the last section shows how to run a curriculum.
#
# A curriculum run samples NPBRS on every task with 4 chains until they converge (R-hat
# <= 1.05, bulk ESS >= 100; minutes on two cores), so this notebook loads the shipped run
# instead of repeating it. The small
# settings (`NPBRS_NOTEBOOK_SMALL=1`) learn for fewer episodes and seeds.

# %%
import os

SMALL = os.environ.get("NPBRS_NOTEBOOK_SMALL") == "1"
SEED = 0  # learner seeds SEED, SEED + 1, ... and the bootstrap's generator
if SMALL:
    EPISODES, SEEDS, RESAMPLES = 150, 2, 2_000
else:
    EPISODES, SEEDS, RESAMPLES = 1500, 3, 10_000  # the quick preset's protocol
TASK = 8  # the target task of the curriculum
Q_INIT = -9.9  # the preset's default, -0.99 / (1 - gamma); the dissertation's is 0

# %%
import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import display

import npbrs
from npbrs.curriculum import (
    PRESETS,
    CurriculumConfig,
    preset,
    smoothed_steps,
    threshold_reduction,
    threshold_steps,
    time_to_threshold,
    transfer_metrics,
)
from npbrs.envs import curriculum_task, make_code_game_world, make_mdp
from npbrs.rl import optimal_steps, train_seeds
from npbrs.skills import OptionLibrary
from npbrs.skills.figures import plot_library


# %% [markdown]
# ## The shipped run
#
# `models/` lives at the root of the repository. The notebook may be started from
# `notebooks/` (Jupyter's default), from the root, or from anywhere inside the checkout,
# so it looks for `models/curriculum-quick/results.json` in the working directory and
# each of its parents, and last next to the installed package (an editable install keeps
# the package in `src/npbrs`, two levels below the root).


# %%
def find_models(start: Path) -> Path:
    """The repository's models/ folder, searched upwards from ``start``."""
    package_root = Path(npbrs.__file__).resolve().parents[2]
    for folder in (start, *start.parents, package_root):
        if (folder / "models" / "curriculum-quick" / "results.json").is_file():
            return folder / "models"
    raise FileNotFoundError(
        "no models/curriculum-quick/results.json above "
        f"{start} or at {package_root}: run from inside the checkout"
    )


RUN = find_models(Path.cwd().resolve()) / "curriculum-quick"
results = json.loads((RUN / "results.json").read_text())
config = CurriculumConfig.from_json(results["config"])  # the run's settings, blocks and all
print(
    f"{RUN}: npbrs {results['npbrs_version']}, seed {results['seed']}, "
    f"{results['wall_seconds']:.0f} s"
)
print(
    f"{len(config.tasks)} tasks, {config.seeds} seeds x {config.learner.episodes} episodes, "
    f"{config.demonstrations.demos} demonstrations per task, NPBRS {config.npbrs.chains} "
    f"chains until R-hat <= {config.npbrs.until_rhat}, q_init {config.learner.q_init}, "
    f"learner {config.learner.learner}"
)
print("options after each task:", results["num_options_per_task"])
for task in results["tasks"]:  # every task's posterior: chains, kept draws, R-hats
    seg = task["segmentation"]
    print(
        f"  {task['task']}: K+ {seg['num_skills']}, {seg.get('chains')} chains x "
        f"{seg.get('samples')} kept, R-hat log joint {seg.get('rhat_log_joint')}, "
        f"K+ {seg.get('rhat_num_skills')}, converged {seg.get('converged')}"
    )

# %% [markdown]
# The library after task 8 (`OptionLibrary.load` checks its checksums and, given
# `num_states`, that it fits code-game-world's 880 states). Each option's provenance
# records the NPBRS skill it came from and the tasks whose segments it was fitted on.

# %%
domain = make_code_game_world(password=config.password)
library = OptionLibrary.load(
    RUN / "library",
    num_states=domain.num_states,
    num_actions=domain.num_actions,
    domain=results["env"],
)
for record in library.provenance:
    print(
        f"{record['name']}: {record['num_segments']} segments "
        f"(mean length {record['mean_segment_length']:.1f}) from "
        f"{record['segments_per_task']}"
    )

plot_library(library, domain, max_steps=config.learner.max_option_steps)
plt.show()

# %% [markdown]
# ## The transfer metrics
#
# Every learning arm runs several seeds; "samples" are primitive environment steps, also
# those inside options. Per task, each arm is compared with the Q-learning arm (learning
# without transfer) by the metrics of `npbrs.curriculum.metrics`:
#
# - **jumpstart**: mean return of the first 10 episodes minus Q-learning's;
# - **asymptotic performance**: mean return of the last 10 episodes;
# - **total reward**: the area under the return curve over episodes (trapezoid rule) above
#   the return of a truncated episode (-`max_steps`), so it is never negative;
# - **transfer ratio**: total reward over Q-learning's total reward (> 1: transfer helped);
# - **time to threshold**: samples until the mean length of the last 5 episodes first
#   falls to 2 x the optimal steps. A seed that never gets there is censored at its total
#   samples, and the mean is then only a lower bound (`lower_bound`);
# - **threshold reduction** on the last task: 1 - mean TTT(options) / mean TTT(Q-learning),
#   the dissertation's 71.32%; `bound` says what censoring makes of it (`exact`, `lower`
#   when only Q-learning is censored, `upper`, `unknown`).
#
# Each comes as `{"per_seed", "mean", "ci95"}`: `ci95` is a percentile bootstrap over
# seeds (both arms resampled independently for comparisons), so with 3 seeds it is wide.
# The arms: `options_before` uses the library built on the earlier tasks, `options_after`
# the one including the task itself.

# %%
rows = []
for task in results["tasks"]:
    for arm in ("q_learning", "options_before", "options_after", "optimal"):
        metrics = task["arms"].get(arm)
        if metrics is None:
            continue  # no library yet (task 1 has no options_before)
        ttt, ratio = metrics["time_to_threshold"], metrics["transfer_ratio"]
        options = {
            "q_learning": 0,
            "options_before": task["num_options_before"],
            "options_after": task["num_options"],
            "optimal": None,
        }[arm]
        rows.append(
            {
                "task": task["task"],
                "arm": arm,
                "options": options,
                "TTT mean": round(ttt["mean"]),
                "TTT ci95": [round(v) for v in ttt["ci95"]],
                "censored": ttt["lower_bound"],
                "transfer ratio": round(ratio["mean"], 4),
                "jumpstart": round(metrics["jumpstart"]["mean"], 1),
                "asymptotic": round(metrics["asymptotic"]["mean"], 1),
            }
        )
table = pd.DataFrame(rows).set_index(["task", "arm"])
display(table)

# %%
reduction = results["task8_reduction"]
print(
    f"{reduction['task']}: threshold reduction {100 * reduction['mean']:.2f}% "
    f"(95% CI {100 * reduction['ci95'][0]:.1f}% to {100 * reduction['ci95'][1]:.1f}%), "
    f"bound {reduction['bound']}"
)
cells = pd.DataFrame(
    [
        {
            "q_init": c["q_init"],
            "learner": c["learner"],
            "default": c["default"],
            "reduction %": round(100 * c["reduction"]["mean"], 2),
            "ci95 %": [round(100 * v, 1) for v in c["reduction"]["ci95"]],
            "bound": c["reduction"]["bound"],
            "TTT Q-learning": round(c["ttt_q_learning_mean"]),
            "TTT options": round(c["ttt_options_mean"]),
        }
        for c in results["sensitivity"]["cells"]
    ]
)
display(cells)

# %% [markdown]
# Reading the tables. Per task, the library that includes the task's own skills
# (`options_after`) gives a jumpstart close to the optimal policy's and reaches the
# threshold with a fraction of Q-learning's samples. The transfer ratio stays near 1 on
# tasks 1-7 (1.01-1.05, against the optimal policy's 1.04-1.06) because the area over 1500
# episodes is dominated by the many near-optimal late episodes, and is 1.28 on task 8
# (optimal: 1.34). On task 8, under the default protocol (SMDP Q-learning, q_init -9.9),
# the options save about 98.6% of Q-learning's samples to threshold, and Q-learning
# reaches the threshold in every seed. The sensitivity table shows how much the protocol
# matters: under the dissertation's q_init 0 the same library saves 14% (SMDP; `upper`,
# as an options seed never reaches the threshold) or 37% (intra-option), because every
# untried primitive action then looks better than any option that has been tried once.
# With q_init = -10 Q-learning never reaches the threshold, so those reductions are lower
# bounds (`bound: lower`).

# %% [markdown]
# ## Metrics on learning curves
#
# The learning comparison of the default protocol (q_init -9.9), on task 8, with the
# shipped library: Q-learning (`options=None`) against SMDP Q-learning with the options.
# `CurriculumConfig.arm_learner` gives the curriculum's learner settings (gamma 0.9,
# alpha 0.5, epsilon 0.1), with some changed.

# %%
curriculum = preset("quick")
learner = curriculum.arm_learner(q_init=Q_INIT, episodes=EPISODES)
mdp = make_mdp(domain, curriculum_task(TASK), max_steps=curriculum.max_steps)
optimal = optimal_steps(mdp)
threshold = threshold_steps(optimal, curriculum.metrics.threshold_factor)
seeds = [SEED + i for i in range(SEEDS)]
curves = {
    "Q-learning": train_seeds(seeds, mdp, None, learner),
    "options": train_seeds(seeds, mdp, library.options, learner),
}
print(
    f"task {TASK}: optimal {optimal:g} steps, threshold {threshold:g} steps; "
    f"{SEEDS} seeds x {EPISODES} episodes, q_init {Q_INIT}"
)

# %%
floor = -float(mdp.max_steps)  # the return of a truncated episode under -1 step rewards
metrics = transfer_metrics(
    curves["options"],
    curves["Q-learning"],
    threshold_steps=threshold,
    floor=floor,
    seed=SEED,
    num_resamples=RESAMPLES,
)
for name, value in metrics.items():
    extra = {k: value[k] for k in ("reached", "lower_bound") if k in value}
    print(
        f"{name:18s} mean {value['mean']:12.4g}  ci95 "
        f"[{value['ci95'][0]:.4g}, {value['ci95'][1]:.4g}]  {extra or ''}"
    )
baseline_ttt = time_to_threshold(
    np.asarray(curves["Q-learning"].steps),
    threshold_steps=threshold,
    seed=SEED,
    num_resamples=RESAMPLES,
)
print(f"Q-learning TTT: mean {baseline_ttt['mean']:.0f}, reached {baseline_ttt['reached']}")
saved = threshold_reduction(
    np.asarray(curves["options"].steps),
    np.asarray(curves["Q-learning"].steps),
    threshold_steps=threshold,
    seed=SEED,
    num_resamples=RESAMPLES,
)
print(
    f"threshold reduction {100 * saved['mean']:.1f}% (95% CI {100 * saved['ci95'][0]:.1f}% "
    f"to {100 * saved['ci95'][1]:.1f}%), bound {saved['bound']}"
)

# %% [markdown]
# With the default settings (1500 episodes, 3 seeds) Q-learning reaches the threshold
# after 368 000 to 382 000 samples (episodes 504-550) and the option learner after 2 400 to
# 7 000 (episodes 12-36): a reduction of about 98.7%, with a jumpstart of 774 in return
# per episode and a transfer ratio of 1.27. The small settings' 150 episodes are too few
# for Q-learning to get there, so its time to threshold is censored at all its samples
# and the reduction printed above is a lower bound (`bound: lower`).

# %% [markdown]
# Left, the smoothed episode length that time to threshold reads (mean of the last 5
# episodes, `smoothed_steps`) against the threshold; right, the return per episode, whose
# area above the floor is the total reward.

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 4))
for name, c in curves.items():
    smooth = smoothed_steps(np.asarray(c.steps), curriculum.metrics.window)
    x = np.arange(curriculum.metrics.window, EPISODES + 1)
    axes[0].plot(x, smooth.mean(0), label=name)
    axes[1].plot(np.arange(1, EPISODES + 1), np.asarray(c.returns).mean(0), label=name)
axes[0].axhline(threshold, color="k", linestyle="--", label=f"threshold ({threshold:g})")
axes[0].set_yscale("log")
axes[0].set_ylabel(f"mean steps of the last {curriculum.metrics.window} episodes")
axes[1].axhline(floor, color="grey", linestyle=":", label="floor (truncated episode)")
axes[1].set_ylabel("return per episode (mean over seeds)")
for ax in axes:
    ax.set_xlabel("episode")
    ax.legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Running a curriculum
#
# `CurriculumConfig` holds every setting of a run, in blocks: `learner` (`LearnerConfig`),
# `demonstrations`, `npbrs`, `options` and `metrics`; `preset("quick")` and
# `preset("paper")` are the two named scales (fields can be overridden, a block's by its
# dotted key: `preset("quick", seeds=5, **{"npbrs.chains": 2})`, as `--set npbrs.chains=2`
# on the command line).
# `npbrs.curriculum.run(config, out_dir)` runs Algorithm 4 and writes `results.json`,
# `curves.npz`, the library and the figures into `out_dir`; every phase is checkpointed,
# and `run(config, out_dir, resume=True)` continues an interrupted run to the same results.
# From the command line: `npbrs curriculum --preset quick --out runs/curriculum`.
#
# ```python
# from npbrs.curriculum import preset, run
# results = run(preset("quick", seeds=5), "runs/curriculum", progress=True)
# results["task8_reduction"]["mean"], results["sensitivity"]["cells"]
# ```

# %%
print("presets:", {name: overrides or "(the defaults)" for name, overrides in PRESETS.items()})
for name in PRESETS:
    c = preset(name)
    demos, run = c.demonstrations, c.npbrs
    print(
        f"{name:6s} {len(c.tasks)} tasks, {c.seeds} seeds x {c.learner.episodes} episodes, "
        f"{demos.demos} demonstrations per task, teacher {demos.teacher_episodes} episodes, "
        f"NPBRS {run.chains} chains until R-hat <= {run.until_rhat} (at most "
        f"{run.max_sweeps} sweeps), K_max {run.max_skills}, "
        f"features {run.reward_features!r}, initiation {c.options.initiation!r}"
    )
print(
    "a two-task navigation curriculum:",
    preset("quick", tasks=("task 1", "bottom-left->top-left"), sensitivity=False).tasks,
)
