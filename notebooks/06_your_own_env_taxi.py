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
# # 6. Your own tabular environment: Taxi's sub-tasks
#
# What this notebook shows: any Gymnasium environment that publishes its model
# (`env.unwrapped.P[s][a] = [(prob, next_state, reward, terminated), ...]`, as the toy-text
# environments do) becomes an npbrs domain with `npbrs.envs.toy_text.from_gymnasium`, and
# everything else -- demonstrations, NPBRS, options, SMDP Q-learning -- runs on it
# unchanged. Taxi is the textbook task made of sub-tasks (MAXQ: Get and Put, both made of
# Navigate(t) to one of four landmarks). We demonstrate its optimal policy, segment the
# demonstrations with NPBRS, score the skills against the sub-tasks, and turn them into
# options.
#
# The whole experiment is `npbrs taxi --out DIR` (module `npbrs.experiments.taxi`); its
# converged run (300 demonstrations, 4 chains until R-hat <= 1.05) is in `models/taxi/`
# and read at the end. Here the settings are smaller; `NPBRS_NOTEBOOK_SMALL=1` makes them
# smaller still. Most of the time goes into compiling NPBRS for Taxi's 500 states.

# %%
import os

SMALL = os.environ.get("NPBRS_NOTEBOOK_SMALL") == "1"
SEED = 0  # demonstrations, NPBRS and learner seeds
if SMALL:
    DEMOS, CHAINS, WARMUP, SAMPLES = 30, 2, 10, 10
    SEEDS, EPISODES = 3, 100
else:
    DEMOS, CHAINS, WARMUP, SAMPLES = 100, 2, 150, 150
    SEEDS, EPISODES = 5, 1000

# %%
import json
from pathlib import Path

import gymnasium
import jax.numpy as jnp
import numpy as np

from npbrs.bphmm.segment import RunSettings, SegmentProblem, segment
from npbrs.bphmm.state import NPBRSConfig
from npbrs.envs import free_running_mdp
from npbrs.envs.expert import roll_out
from npbrs.envs.features import reward_features
from npbrs.envs.toy_text import from_gymnasium, gymnasium_model
from npbrs.experiments.taxi import score_segmentation

# %% [markdown]
# ## A Gymnasium env as a domain
#
# `from_gymnasium` reads `P` branch by branch (stochastic branches kept), the terminal
# states (those entered with `terminated=True`), the start distribution and the time limit.
# It returns the dynamics as a `Domain` (with Taxi's decoder: row, col, passenger,
# destination) and the env's own task as a `TabularMDP`. By name, the same model is
# `gymnasium:Taxi-v4`, with `gymnasium.make`'s keyword arguments as its parameters.

# %%
taxi = from_gymnasium(gymnasium.make("Taxi-v4"))
domain, mdp = taxi.domain, taxi.mdp
print(
    domain.name,
    domain.num_states,
    "states,",
    domain.num_actions,
    "actions:",
    ", ".join(domain.action_names),
)
print("state fields:", domain.state_fields, "| state 328 is", domain.decode(328))
print("terminal states:", [domain.decode(s) for s in np.flatnonzero(np.asarray(mdp.terminal))])
print("episode cap:", mdp.max_steps)

lake = gymnasium_model("gymnasium:FrozenLake-v1", is_slippery=True)
print(
    "slippery FrozenLake, state 0, action 'down':",
    [
        (float(p), int(s))
        for p, s in zip(lake.domain.next_probs[0, 1], lake.domain.next_states[0, 1], strict=True)
    ],
)

# %% [markdown]
# ## Demonstrations of the optimal policy
#
# `roll_out` runs the env itself (each step is checked against its `P`), greedy in Q* of
# the env's reward, with ties among optimal actions broken at random. The same call is
# `npbrs demonstrate --env gymnasium:Taxi-v4 --policy optimal --episodes N --out F`.

# %%
rollouts = roll_out(taxi, 0.0, DEMOS, SEED)
print(
    f"{DEMOS} demonstrations, mean length {rollouts.lengths.mean():.2f}, "
    f"mean return {rollouts.returns.mean():.2f}"
)
first = rollouts.states[0]
print("demonstration 0:", [domain.action_names[a] for a in rollouts.actions[0]])
print("its states (row, col, passenger, destination):", [domain.decode(s) for s in first])

# %% [markdown]
# ## Which reward features make the sub-tasks visible
#
# NPBRS explains each segment by a Boltzmann policy of a reward phi(s) w. The feature map
# decides what a reward can say:
#
# - `states` (one-hot): one reward on the delivered states explains a whole optimal
#   episode, so one skill suffices and nothing switches at the pickup;
# - `variables` (one-hot per decoded variable, 19 for Taxi): a reward on "passenger at
#   landmark d" also makes the policy fetch the passenger first, so one skill per
#   destination explains a whole episode again;
# - `cells` (one-hot over the taxi's 25 positions): a reward cannot see the passenger, so
#   the fetch and the delivery must be separate skills whenever their landmarks differ --
#   and the same skill when the landmark is the same: MAXQ's Navigate(t).

# %%
for kind in ("states", "variables", "cells"):
    print(f"{kind:9s}", reward_features(domain, kind).shape)

# %%
from npbrs.rl.trajectories import trajectories_from_lists

trajectories = trajectories_from_lists(rollouts.states, rollouts.actions)
features = jnp.asarray(reward_features(domain, "cells"))
result = segment(
    SegmentProblem(
        trajectories, free_running_mdp(domain), features, domain={"env": domain.name, "params": {}}
    ),
    NPBRSConfig(),
    RunSettings(num_chains=CHAINS, num_warmup=WARMUP, num_samples=SAMPLES, seed=SEED),
)
print(
    f"K+ = {result.num_skills}; R-hat log joint {result.run.get('rhat_log_joint')}, "
    f"K+ {result.run.get('rhat_num_skills')}"
)

# %% [markdown]
# ## The skills against Taxi's sub-tasks
#
# Each action has a phase (fetch while the passenger waits, deliver while they ride) and a
# target landmark (the passenger's, then the destination). Purity against a labelling is
# the fraction of actions whose label is their skill's most frequent one; the switch at the
# pickup is measured from the boundary between the pickup action and the next.

# %%
scores = score_segmentation(
    result, domain.state_table, np.asarray(trajectories.states), np.asarray(trajectories.lengths)
)
switch = scores["switch_at_pickup"]
print(
    f"switch within 1 step of the pickup: {switch['within']} of "
    f"{switch['demonstrations_with_pickup']}; offsets {switch['offset_counts']}"
)
print(
    f"purity against the target {scores['purity_target']:.3f}, against (phase, target) "
    f"{scores['purity_phase_and_target']:.3f}"
)
for skill in scores["skills"]:
    print(
        f"skill {skill['skill']}: {skill['actions']} actions, target {skill['target']} "
        f"({skill['target_share']:.0%}):",
        skill["by_phase_and_target"],
    )

# %% [markdown]
# ## The skills' policies on the map
#
# Each skill's greedy action per cell (soft value iteration of its reward), with the
# passenger waiting at the skill's landmark (fetch) and riding towards it (deliver).

# %%
from npbrs.experiments.taxi import plot_skill_policies

log_policies = result.skill_log_policies(free_running_mdp(domain), features)  # [S, A, K]
figure = plot_skill_policies(domain, log_policies, scores["skills"])
figure.tight_layout()

# %% [markdown]
# ## Options from the skills, and learning with them
#
# `build_options` works on any `TabularMDP`: the initiation sets and terminations are
# one-class SVMs on the decoded state. SMDP Q-learning with the options is compared with
# Q-learning on Taxi's own task; the threshold is twice the optimal mean episode length.

# %%
from npbrs.curriculum.metrics import threshold_steps, transfer_metrics
from npbrs.rl import LearnerConfig, optimal_steps, train_seeds
from npbrs.skills import OptionsConfig, build_options, describe_inputs, svm_inputs

build = build_options(
    result,
    trajectories,
    free_running_mdp(domain),
    features,
    svm_inputs(domain),
    OptionsConfig(),
    inputs_description=describe_inputs(domain),
    max_option_steps=50,
)
learner = LearnerConfig(
    discount=0.99, learning_rate=0.1, epsilon=0.1, episodes=EPISODES, max_option_steps=50
)
seeds = [SEED + j for j in range(SEEDS)]
with_options = train_seeds(seeds, mdp, build.library.options, learner)
primitives = train_seeds(seeds, mdp, None, learner)
threshold = threshold_steps(optimal_steps(mdp))
metrics = transfer_metrics(
    with_options, primitives, threshold_steps=threshold, floor=-10.0 * mdp.max_steps, seed=SEED
)
print(
    f"{build.library.num_options} options; jumpstart {metrics['jumpstart']['mean']:+.1f} "
    f"{metrics['jumpstart']['ci95']}"
)
print(
    "time to threshold with the options:",
    metrics["time_to_threshold"]["mean"],
    "(a lower bound)" if metrics["time_to_threshold"]["lower_bound"] else "",
)

# %% [markdown]
# ## The converged run
#
# `npbrs taxi --out models/taxi` (its defaults: 300 demonstrations, 4 chains run until
# R-hat <= 1.05, 10 learner seeds x 1000 episodes):

# %%
shipped = Path("..") / "models" / "taxi" / "results.json"
if shipped.is_file():
    run = json.loads(shipped.read_text())
    seg, sub, learning = run["segmentation"], run["subtasks"], run["learning"]
    print(
        f"K+ {seg['num_skills']}, R-hat log joint {seg['rhat_log_joint']:.3f}, "
        f"K+ {seg['rhat_num_skills']:.3f} after {seg['sweeps_per_chain']} sweeps per chain"
    )
    print(
        f"switch within 1 step of the pickup: {sub['switch_at_pickup']['fraction_within']:.1%}"
        f"; purity against the target {sub['purity_target']:.3f}, against (phase, target) "
        f"{sub['purity_phase_and_target']:.3f}"
    )
    print(
        "threshold reduction:",
        learning["threshold_reduction"]["mean"],
        learning["threshold_reduction"]["ci95"],
    )

# %% [markdown]
# ## Why no fetch and deliver skills
#
# The skills are MAXQ's Navigate(t): purity is high against the target and about half
# against (phase, target), because each skill drives to its landmark in both phases. A
# reward over the taxi's position cannot tell the phases apart. A reward that also sees
# whether the passenger rides can: with MAP fits it explains the actions 2.8 nats per
# demonstration better. In the model's log joint, though, that split sits more than
# 1000 nats below where NPBRS's chains settle, and chains started at it leave it.
# `python scripts/taxi_segmentations.py --starts 300` measures both; the numbers are in
# docs/results-log.md ("Taxi: fetch and deliver apart, measured").
