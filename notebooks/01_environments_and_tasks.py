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
# # 1. Environments and tasks
#
# What this notebook shows: the three tabular domains of npbrs (grid-world, four-rooms and
# code-game-world), the eight code-game-world curriculum tasks of the dissertation's
# Appendix C.1, how to draw maps and tasks, optimal step counts by value iteration, and the
# Gymnasium wrappers, which step through the same arrays as the JAX learners.
#
# Everything here is fast; the small settings (`NPBRS_NOTEBOOK_SMALL=1`, used by the test
# suite) only shorten the random-policy rollout at the end.

# %%
import os

SMALL = os.environ.get("NPBRS_NOTEBOOK_SMALL") == "1"
SEED = 0  # every random call below takes this seed (or a key made from it)
RANDOM_EPISODES = 3 if SMALL else 20  # random-policy episodes on slippery four-rooms
DISCOUNT = 0.9  # discount of the value-iteration plots

# %%
import subprocess
import sys
import textwrap

import gymnasium
import matplotlib.pyplot as plt
import numpy as np

import npbrs.envs.gym  # noqa: F401  (registers the npbrs/... Gymnasium ids)
from npbrs.envs import (
    CORNERS,
    CURRICULUM,
    GAME_CELLS,
    HALLWAYS,
    make_code_game_world,
    make_four_rooms,
    make_grid_world,
    make_mdp,
)
from npbrs.plotting import draw_cell_values, draw_map, draw_policy, mark_cells
from npbrs.rl import optimal_steps, steps_to_goal, value_iteration


# %% [markdown]
# ## The domains
#
# A `Domain` holds the dynamics without any reward: `next_states[s, a, b]` and
# `next_probs[s, a, b]` over `b` branches (one branch when deterministic, four with
# `slip > 0`), the observation tuple of every state (`state_table`), and reward features
# `phi(s)` for inverse RL (one-hot over states by default). Cells are `(row, col)` on the
# 13 x 13 map including its border wall, so the bottom-right corner is `(11, 11)` in every
# domain.

# %%
domains = {
    "grid-world": make_grid_world(),
    "four-rooms": make_four_rooms(),
    "code-game-world": make_code_game_world(password="ABC"),
}
for name, domain in domains.items():
    print(
        f"{name:16s} {domain.num_states:4d} states, {domain.num_actions} actions "
        f"({', '.join(domain.action_names)})"
    )
    print(f"{'':16s} state fields {domain.state_fields}")

# %% [markdown]
# Code-game-world is four-rooms plus three password games in three corners. A state is
# `(row, col, in_code_game, pwd1, pwd2, pwd3, done1, done2, done3)`: 104 cells x 8 `done`
# patterns outside the games plus the in-game states give 880 states. `encode` and
# `decode` convert between observation tuples and state indices.

# %%
cgw = domains["code-game-world"]
start = cgw.encode((11, 11, 0, 0, 0, 0, 0, 0, 0))
print("state", start, "is", cgw.decode(start))
# Entering game 1 at its cell (top-left), typing A, B, C and exiting solves it:
s = cgw.encode((1, 1, 0, 0, 0, 0, 0, 0, 0))
for action in ("enter/exit", "input-A", "input-B", "input-C", "enter/exit"):
    s = int(cgw.next_states[s, cgw.action_names.index(action), 0])
    print(f"{action:10s} -> {cgw.decode(s)}")

# %%
fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
for ax, (name, domain) in zip(axes, domains.items(), strict=True):
    draw_map(ax, domain, name)
mark_cells(axes[1], list(HALLWAYS.values()), "hallways", color="tab:blue", marker="s", size=60)
mark_cells(axes[1], list(CORNERS.values()), "corners", color="tab:red", marker="*")
mark_cells(axes[2], list(GAME_CELLS), "code games 1-3", color="tab:orange", marker="s", size=90)
for ax in axes[1:]:
    ax.legend(loc="lower left", fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## The curriculum tasks
#
# A `Task` is data: a start set, a goal set (written as in Appendix C.1, a position followed
# by the flags, `*` for "any"), -1 per step and +1 for the step that enters the goal.
# `make_mdp(domain, task)` binds it to a domain as a `TabularMDP` (a JAX pytree of arrays)
# with the goal terminal and a uniform start over the start set. `optimal_steps` solves the
# stochastic-shortest-path problem by value iteration and averages over the start
# distribution.

# %%
print("fields: (position, in_code_game, pwd1, pwd2, pwd3, done1, done2, done3)")
mdps = {}
for number, task in CURRICULUM.items():
    mdps[number] = make_mdp(cgw, task)
    num_starts = int((np.asarray(mdps[number].start_probs) > 0).sum())
    print(
        f"task {number}: {task.description}\n"
        f"    start {task.start.describe()}  goal {task.goal.describe()}\n"
        f"    start states {num_starts}, optimal steps {optimal_steps(mdps[number]):g}"
    )

# %% [markdown]
# The same table from the command line (`npbrs tasks`; `--json` prints it as JSON):

# %%
cli = subprocess.run(
    [sys.executable, "-m", "npbrs.cli", "tasks", "--task", "5", "--task", "8"],
    capture_output=True,
    text=True,
    check=True,
)
print(cli.stdout)

# %% [markdown]
# Drawing a task: its start and goal cells on the map. Tasks 5-8 also require solving games,
# which a map cannot show; their goal sets differ from tasks 1-4 in the `done` flags.

# %%
fig, axes = plt.subplots(2, 4, figsize=(14, 8))
for ax, (number, task) in zip(axes.ravel(), CURRICULUM.items(), strict=True):
    mdp = mdps[number]
    draw_map(ax, cgw)
    ax.set_title(f"task {number}: " + textwrap.fill(task.description, 36), fontsize=9)
    starts = np.unique(cgw.positions[np.asarray(mdp.start_probs) > 0], axis=0)
    goals = np.unique(cgw.positions[np.asarray(mdp.terminal)], axis=0)
    mark_cells(ax, list(GAME_CELLS), "code game", color="tab:orange", marker="s", size=60)
    mark_cells(ax, starts, "start", color="tab:blue", marker="o", size=90)
    mark_cells(ax, goals, "goal", color="tab:red", marker="*", size=200)
fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="lower center", ncol=3)
fig.tight_layout(rect=(0, 0.05, 1, 1))
plt.show()

# %% [markdown]
# ## Value iteration
#
# `value_iteration(mdp, discount)` returns optimal values, Q-values and a greedy policy;
# `steps_to_goal(mdp)` the least expected number of steps from every state. On four-rooms
# with the goal in the bottom-right corner (the `npbrs/FourRooms-v0` default):

# %%
four_rooms_env = gymnasium.make("npbrs/FourRooms-v0", goal=(11, 11))
four_rooms_mdp = four_rooms_env.unwrapped.mdp  # the TabularMDP the environment steps through
rooms = domains["four-rooms"]
plan = value_iteration(four_rooms_mdp, DISCOUNT)
live = ~np.asarray(four_rooms_mdp.terminal)
fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
draw_cell_values(
    axes[0],
    rooms,
    np.asarray(plan.values),
    cmap="magma",
    title=f"optimal values (discount {DISCOUNT}) and greedy policy",
)
draw_policy(axes[0], rooms.cells[live], np.asarray(plan.policy)[live], color="tab:cyan")
draw_cell_values(
    axes[1], rooms, steps_to_goal(four_rooms_mdp), cmap="viridis", title="steps to the goal"
)
for ax in axes:
    mark_cells(ax, (11, 11), "goal")
fig.tight_layout()
plt.show()

# %% [markdown]
# In code-game-world a cell holds several states (one per flag setting), so a per-cell map
# needs a choice of flags. Task 8's steps to the goal with no game solved, and with all
# three solved (then only the walk back to the bottom-right corner is left):

# %%
task8 = mdps[8]
steps8 = steps_to_goal(task8)
fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
for ax, done in zip(axes, ((0, 0, 0), (1, 1, 1)), strict=True):
    per_cell = [steps8[cgw.encode((r, c, 0, 0, 0, 0, *done))] for r, c in cgw.cells]
    draw_cell_values(
        ax, cgw, per_cell, cmap="viridis", title=f"task 8: steps to the goal, done = {done}"
    )
fig.tight_layout()
plt.show()
print("optimal steps per task:", [optimal_steps(mdps[n]) for n in CURRICULUM])

# %% [markdown]
# ## Gymnasium
#
# `import npbrs.envs.gym` registers `npbrs/GridWorld-v0`, `npbrs/FourRooms-v0` and
# `npbrs/CodeGameWorld-v0`. Observations are state indices (`Discrete(num_states)`) with the
# tuple in `info["observation"]`; `env.unwrapped.mdp` is the very `TabularMDP` the JAX
# learners take, and `env.unwrapped.P` the toy-text style model. Here the greedy policy of
# value iteration on task 8's MDP plays the environment:

# %%
env = gymnasium.make("npbrs/CodeGameWorld-v0", task=8, password="ABC", render_mode="ansi")
greedy = np.asarray(value_iteration(env.unwrapped.mdp, 0.99).policy)
state, info = env.reset(seed=SEED)
print(env.render())
total, steps, done = 0.0, 0, False
while not done:
    state, reward, terminated, truncated, info = env.step(int(greedy[state]))
    total, steps, done = total + reward, steps + 1, terminated or truncated
print(env.render())
print(f"{steps} steps, return {total:g}, final observation {info['observation']}")
in_game_1 = env.unwrapped.encode(1, 1, 1, 0, 0, 0, 0, 0, 0)
((prob, next_state, reward, terminated),) = env.unwrapped.P[in_game_1][5]
print(
    f"P[{env.unwrapped.decode(in_game_1)}][input-A]: probability {prob}, next state "
    f"{env.unwrapped.decode(next_state)}, reward {reward}, terminated {terminated}"
)

# %% [markdown]
# `render_mode="rgb_array"` draws the same state as an image (games orange, solved games
# blue, the agent red, purple inside a game). With `slip > 0` a move goes in a uniformly
# random direction with that probability; the environment draws the branch with its own
# seeded generator:

# %%
slippery = gymnasium.make(
    "npbrs/FourRooms-v0", goal=(11, 11), slip=0.2, max_steps=1000, render_mode="rgb_array"
)
slippery.action_space.seed(SEED)
lengths = []
for episode in range(RANDOM_EPISODES):
    slippery.reset(seed=SEED + episode)
    done, n = False, 0
    while not done:
        _, _, terminated, truncated, _ = slippery.step(slippery.action_space.sample())
        done, n = terminated or truncated, n + 1
    lengths.append(n)
print(f"uniformly random policy, slip 0.2: episode lengths {lengths} (cap 1000)")
print(
    "optimal expected steps with slip 0.2:",
    round(optimal_steps(slippery.unwrapped.mdp), 2),
    "against",
    optimal_steps(four_rooms_mdp),
    "without slip",
)

fig, axes = plt.subplots(1, 2, figsize=(8, 4))
axes[0].imshow(slippery.render())
axes[0].set_title("four-rooms, slip 0.2 (rgb_array)")
env_rgb = gymnasium.make("npbrs/CodeGameWorld-v0", task=8, render_mode="rgb_array")
env_rgb.reset(seed=SEED, options={"state": (1, 1, 1, 1, 0, 0, 0, 0, 0)})
axes[1].imshow(env_rgb.render())
axes[1].set_title("code-game-world, in game 1")
for ax in axes:
    ax.axis("off")
fig.tight_layout()
plt.show()
