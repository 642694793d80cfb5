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
# # 4. From skills to options
#
# What this notebook shows: the dissertation's experiment 4.4 in four-rooms, step by step
# (the whole experiment is `npbrs discover`, module `npbrs.experiments.discover`).
# Demonstrations of two navigation tasks are segmented with NPBRS; every skill with enough
# segments becomes an option (`npbrs.skills`): a one-class SVM on the segments' start
# states gives the initiation set, one on their end states the termination probability,
# and the skill's soft-Q greedy policy the option's policy. The options are saved and
# loaded as an `OptionLibrary`, and SMDP Q-learning with them is compared with Q-learning
# over primitive actions (`npbrs.rl`).
#
# The defaults are `npbrs discover`'s (20 demonstrations per task, NPBRS 2 chains x
# (40 + 40) sweeps, 10 learner seeds); the small settings (`NPBRS_NOTEBOOK_SMALL=1`) use
# fewer demonstrations, sweeps and seeds. Most of the time goes into compiling NPBRS.

# %%
import os

SMALL = os.environ.get("NPBRS_NOTEBOOK_SMALL") == "1"
SEED = 0  # demonstrations (jax.random.key), NPBRS (RunSettings(seed=...)), learner seeds
if SMALL:
    DEMOS, CHAINS, WARMUP, SAMPLES = 10, 1, 10, 10
    SEEDS, EPISODES = 3, 30
else:
    DEMOS, CHAINS, WARMUP, SAMPLES = 20, 2, 40, 40
    SEEDS, EPISODES = 10, 50
FIRST_EPISODES = 10  # the comparison reports mean steps over the first episodes
MAX_OPTION_STEPS = 100  # an option runs at most this many primitive steps (as in 4.3)

# %%
import json
import tempfile
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

from npbrs.bphmm import NPBRSConfig
from npbrs.bphmm.segment import RunSettings, SegmentProblem, segment
from npbrs.envs import CORNERS, StateSet, Task, free_running_mdp, make_four_rooms, make_mdp
from npbrs.errors import InputError
from npbrs.experiments.discover import TASKS, describe_options
from npbrs.plotting import plot_curves
from npbrs.rl import LearnerConfig, concatenate_trajectories, rollout, train_seeds, value_iteration
from npbrs.skills import (
    OptionLibrary,
    OptionsConfig,
    build_options,
    describe_inputs,
    svm_inputs,
)
from npbrs.skills.figures import draw_segmented_trajectory, plot_library


# %% [markdown]
# ## Two tasks and their demonstrations
#
# Both tasks start in the bottom-right corner; task 1 goes to the bottom-left corner,
# task 2 to the top-right one (-1 per step, +1 on entering the goal). The demonstrator
# here is the optimal policy (value iteration; `npbrs discover` uses a Q-learning teacher
# that ends up optimal). Q-values equal to 4 decimals count as ties, which `rollout`
# breaks at random, so the demonstrations show the different shortest paths.

# %%
domain = make_four_rooms()
skills_mdp = free_running_mdp(domain)  # the skills' MDP: no terminal states
description = {"env": domain.name, "params": dict(domain.params)}
mdps, demos = {}, {}
for index, (name, (start, goal)) in enumerate(TASKS.items()):
    mdps[name] = make_mdp(domain, Task(name, StateSet(start), StateSet(goal), f"{start} -> {goal}"))
    q_values = np.round(np.asarray(value_iteration(mdps[name], 0.9).q_values), 4)
    demos[name] = rollout(
        jax.random.fold_in(jax.random.key(SEED), index), mdps[name], q_values, DEMOS
    )
    paths = {
        tuple(np.asarray(demos[name].states[i, : n + 1]))
        for i, n in enumerate(np.asarray(demos[name].lengths))
    }
    print(
        f"{name}: {start} -> {goal}, {DEMOS} demonstrations of "
        f"{np.asarray(demos[name].lengths).mean():g} steps, {len(paths)} distinct paths"
    )
trajectories = concatenate_trajectories([demos[name] for name in TASKS])
trajectory_tasks = [name for name in TASKS for _ in range(DEMOS)]

# %% [markdown]
# ## Segmentation
#
# `npbrs discover` segments task 1, then task 2 in iterative mode
# (`segment(SegmentProblem(..., previous_trajectories=...), previous=first)`: task 1's
# segments stay fixed and its skills seed the new run), as the curriculum does. Here both
# tasks are segmented in one run, which needs one NPBRS compilation instead of two.

# %%
segmentation = segment(
    SegmentProblem(trajectories, skills_mdp, domain.features, domain=description),
    NPBRSConfig(),
    RunSettings(num_chains=CHAINS, num_samples=SAMPLES, num_warmup=WARMUP, seed=SEED),
)
print(
    f"{segmentation.num_skills} skills in slots {segmentation.active_skills.tolist()} "
    f"({segmentation.run['wall_seconds']:.1f} s)"
)
for name in TASKS:
    rows = [i for i, t in enumerate(trajectory_tasks) if t == name]
    counts = [len(segmentation.segments(i)) for i in rows]
    used = sorted({k for i in rows for k, _, _ in segmentation.segments(i)})
    print(f"{name}: slots used {used}, {np.mean(counts):.2f} segments per demonstration")

palette = plt.get_cmap("tab10")
colors = {int(k): palette(j) for j, k in enumerate(segmentation.active_skills)}
fig, axes = plt.subplots(1, 4, figsize=(13, 3.6))
for ax, i in zip(axes, [0, 1, DEMOS, DEMOS + 1], strict=True):
    n = int(segmentation.lengths[i])
    draw_segmented_trajectory(
        ax,
        domain,
        np.asarray(trajectories.states[i, : n + 1]),
        segmentation.modes[i, :n],
        colors,
        f"{trajectory_tasks[i]}, demonstration {i % DEMOS}",
    )
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Options from the skills
#
# `build_options` groups the segments by skill slot (`build.segments`), keeps the skills
# with at least 5 segments of at least 2 actions (`OptionsConfig`), and fits two one-class
# RBF SVMs per skill (nu = 0.1, gamma = 0.5, Cockcroft et al.'s) on `svm_inputs(domain)`,
# the cells in grid units (plus scaled flags in code-game-world):
#
# - **initiation set**: the states inside the SVM fitted on the segments' start states;
# - **termination** beta(s) = exp(10 min(0, d(s) / rho)): 1 inside the SVM fitted on the
#   segments' end states, decaying with the SVM score outside;
# - **policy**: greedy in the skill's soft Q on the skills' MDP.
#
# Options with the same policy on the same initiation set are merged (`build.merged`);
# skills without enough segments are listed in `build.skipped` with the reason.

# %%
options_config = OptionsConfig()  # nu 0.1, gamma 0.5, min 5 segments of >= 2 actions
build = build_options(
    segmentation,
    trajectories,
    skills_mdp,
    domain.features,
    svm_inputs(domain),
    options_config,
    trajectory_tasks=trajectory_tasks,
    inputs_description=describe_inputs(domain),
)
library = build.library
print(f"{library.num_options} options; skipped: {build.skipped}; merged: {build.merged}")
for record in describe_options(library, domain, MAX_OPTION_STEPS):
    print(
        f"option {record['index']} ({record['name']}): segments per task "
        f"{record['provenance'].get('segments_per_task')}, initiation set "
        f"{record['initiation_size']} states, mean duration {record['mean_duration']:.1f} "
        f"steps, beta >= 0.5 at {record['termination_cells']}"
    )
    print(f"    called from its initiation set it stops in {record['stops_in']}")

# %% [markdown]
# What NPBRS finds on these demonstrations (with the small and with the default settings):
# one skill explains both tasks, so there is one option. Its initiation set is the start
# corner (11, 11), the single start state of its segments; its termination is high at both
# goal corners, where the segments end; and its greedy policy leads to (1, 11), task 2's
# goal. With one-hot reward features a reward on the goal explains a whole shortest path,
# so splitting a demonstration at a hallway buys almost no likelihood and the sub-goal
# skills of the dissertation's Fig. 4.9 do not appear (docs/decisions.md, experiment 4.4).

# %% [markdown]
# The options drawn as in the dissertation's Fig. 4.10: the initiation set shaded purple,
# beta as green rings (one per 0.25), the policy as arrows on the states the option acts
# in when called from a random state of its initiation set (`plot_library`;
# `option_outcomes` propagates the state distribution exactly). Dots mark the segments'
# start states (blue) and end states (red), the SVMs' training points.

# %%
fig = plot_library(library, domain, max_steps=MAX_OPTION_STEPS)
for k, ax in enumerate(fig.axes[: library.num_options]):
    skill = library.provenance[k]["skills"][0]
    for states, color in (
        (build.segments[skill].start_states, "tab:blue"),
        (build.segments[skill].end_states, "tab:red"),
    ):
        cells = domain.positions[np.unique(states)]
        ax.scatter(cells[:, 1], cells[:, 0], s=18, c=color, zorder=4)
plt.show()

# %% [markdown]
# ## The option library on disk
#
# `OptionLibrary.save` writes `library.npz` (the three arrays, never a pickle) and
# `library.json` (sizes, domain, build settings, one provenance record per option, the
# arrays' SHA-256 and a checksum of the JSON itself). `OptionLibrary.load` checks all of it
# and, given `num_states` / `num_actions` / `domain`, that the library fits the MDP; an
# altered file is rejected rather than silently used.

# %%
with tempfile.TemporaryDirectory() as scratch:
    folder = library.save(Path(scratch) / "library")
    print(sorted(p.name for p in folder.iterdir()))
    loaded = OptionLibrary.load(
        folder, num_states=domain.num_states, num_actions=domain.num_actions, domain=description
    )
    print("loaded library equals the saved one:", loaded.equals(library))
    meta = json.loads((folder / "library.json").read_text())
    meta["options"][0]["name"] = "edited by hand"
    (folder / "library.json").write_text(json.dumps(meta))
    try:
        OptionLibrary.load(folder)
    except InputError as err:
        print("after editing library.json:", err)

# %% [markdown]
# ## SMDP Q-learning with the options
#
# `train_seeds(seeds, mdp, options, config)` runs one learner per seed in a single
# vectorized call. With `options=None` it is Q-learning over the primitive actions; with
# `library.options` it is SMDP Q-learning, which may also call an option wherever its
# initiation set allows (call-and-return; steps count primitive steps, also inside
# options). The settings are experiment 4.3's (gamma 0.9, alpha 0.125, epsilon 0.1,
# q_init 0). The number compared is the mean episode length over the first episodes.

# %%
learner = LearnerConfig(
    discount=0.9,
    learning_rate=0.125,
    epsilon=0.1,
    episodes=EPISODES,
    q_init=0.0,
    max_option_steps=MAX_OPTION_STEPS,
)
seeds = [SEED + i for i in range(SEEDS)]
arms = {"primitives": None, "options": library.options if library.num_options else None}
fig, axes = plt.subplots(1, len(TASKS), figsize=(11, 4))
for ax, name in zip(axes, TASKS, strict=True):
    steps = {
        arm: np.asarray(train_seeds(seeds, mdps[name], options, learner).steps)
        for arm, options in arms.items()
    }
    plot_curves(ax, steps, "steps per episode", log=True)
    start, goal = TASKS[name]
    ax.set_title(f"{name}: {start} -> {goal}")
    print(
        f"{name}: mean steps over the first {FIRST_EPISODES} episodes, "
        + ", ".join(
            f"{arm} {values[:, :FIRST_EPISODES].mean():.1f}" for arm, values in steps.items()
        )
    )
fig.tight_layout()
plt.show()
print("goal corners:", {name: CORNERS[goal] for name, (_, goal) in TASKS.items()})

# %% [markdown]
# On task 2 the option is the task's solution from the start state, and SMDP Q-learning
# takes fewer steps in the first episodes (with the default settings 297.6 against 392.6
# steps per episode over the first 10 episodes, 10 seeds). On task 1 it leads to the wrong
# corner and costs a little (407.9 against 386.8). The small settings' 3 seeds show the same
# ordering with more noise. Beyond the first episodes both learners' curves are alike:
# the option is available in one state only.
