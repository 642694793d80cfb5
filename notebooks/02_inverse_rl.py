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
# # 2. Inverse reinforcement learning
#
# What this notebook shows: recovering a reward from an expert with the two IRL methods of
# `npbrs.irl`, as in the dissertation's experiment 4.2 (`npbrs reward-recovery`, module
# `npbrs.experiments.reward_recovery`, whose settings are used here):
#
# - **Linear IRL** (Ng & Russell 2000) from the optimal *policy*: one linear program;
# - **MaxEnt IRL** (causal, Ziebart et al.) from *demonstrations* of that policy: gradient
#   ascent on the likelihood of a Boltzmann (soft value iteration) policy. This is the
#   emission model of every NPBRS skill (notebook 3).
#
# Each recovered reward is solved again by value iteration and scored by how often its
# greedy action is optimal for the true reward. Small settings (`NPBRS_NOTEBOOK_SMALL=1`)
# use fewer demonstrations.

# %%
import os

SMALL = os.environ.get("NPBRS_NOTEBOOK_SMALL") == "1"
SEED = 0  # the demonstrations' key
ENV = "four-rooms"  # or "grid-world"
GOAL = (11, 11)
DEMONSTRATIONS = 100 if SMALL else 500  # the dissertation's 500

# %%
import jax
import matplotlib.pyplot as plt
import numpy as np

from npbrs.envs import HALLWAYS, StateSet, Task, make_domain, make_mdp
from npbrs.experiments.reward_recovery import Config, policy_agreement, state_reward_mdp
from npbrs.irl import l1_penalty_threshold, linear_irl, maxent_irl
from npbrs.plotting import draw_cell_values, draw_policy, mark_cells
from npbrs.rl import log_policies, rollout, value_iteration


# %% [markdown]
# ## The expert
#
# The true reward is 1 for entering the goal (terminal) and 0 elsewhere, earned on arrival
# (`state_reward_mdp` sets r(s, a, s') = R(s')); episodes start in a uniformly random cell.
# `Config` holds experiment 4.2's settings; the optimal policy comes from value iteration
# with discount 0.9.

# %%
config = Config(env=ENV, seed=SEED, demonstrations=DEMONSTRATIONS, goal=GOAL)
domain = make_domain(ENV)
task = Task(
    "reward recovery", StateSet(None), StateSet(GOAL), "reach the goal", max_steps=config.max_steps
)
mdp = make_mdp(domain, task)
goal_state = domain.encode(GOAL)
live = ~np.asarray(mdp.terminal)
true_rewards = np.zeros(domain.num_states)
true_rewards[goal_state] = 1.0


def plan(rewards, discount):
    """Value iteration on a state reward (a tight tolerance: at discount 0.5 the values
    20 steps from the goal are about 1e-6)."""
    return value_iteration(
        state_reward_mdp(mdp, rewards), discount, tolerance=1e-12, max_iterations=20_000
    )


true_plan = plan(true_rewards, config.planning_discount)
true_q = np.asarray(true_plan.q_values, np.float64)
# Actions within the tolerance of the best are equally optimal (ties are common on a grid).
optimal_actions = true_q >= true_q.max(axis=1, keepdims=True) - (
    config.agreement_tolerance * np.abs(true_q).max()
)
print(
    f"{ENV}: {domain.num_states} states; {int(optimal_actions[live].sum(1).mean() * 100) / 100}"
    " optimal actions per state on average"
)

# %% [markdown]
# ## Linear IRL from the optimal policy
#
# The program maximises the margins by which the policy's actions beat the others, minus
# lambda ||R||_1. It is positively homogeneous in R, so at or above a threshold lambda* the
# only optimum is R = 0; `l1_penalty_threshold` finds lambda* and experiment 4.2 uses
# 0.9 lambda*, the sparsest non-zero reward. Equally optimal actions are passed as
# `equivalent_actions`, so the program does not invent preferences between them.

# %%
policy = np.asarray(true_plan.policy)
threshold = l1_penalty_threshold(mdp, policy, config.linear_discount, optimal_actions)
penalty = config.linear_l1_fraction * threshold
linear = linear_irl(mdp, policy, config.linear(penalty), optimal_actions)
print(f"lambda* = {threshold:.3f}, lambda = {penalty:.3f}; {linear.status}")
print(
    f"non-zero rewards: {int(np.sum(np.abs(linear.rewards) > 1e-9))} of {domain.num_states}, "
    f"goal reward {linear.rewards[goal_state]:.3f}"
)

# %% [markdown]
# ## MaxEnt IRL from demonstrations
#
# `rollout` plays the greedy policy of the true Q-values (ties broken at random) from
# uniformly random starts. `maxent_irl` fits one weight per state (one-hot features
# `domain.features`) with experiment 4.2's settings: learning rate 0.2 / (1 + k) and
# irl-maxent's stopping rule (stop when no weight moves by more than 0.01). With one-hot
# features the maximum-likelihood reward lies at infinity, so this early-stopped estimate
# stays close to the first gradient: demonstrated minus expected visits.

# %%
demonstrations = rollout(
    jax.random.key(SEED), state_reward_mdp(mdp, true_rewards), true_plan.q_values, DEMONSTRATIONS
)
print(
    f"{demonstrations.num_trajectories} demonstrations, mean length "
    f"{float(np.mean(np.asarray(demonstrations.lengths))):.2f} steps"
)
maxent = maxent_irl(mdp, domain.features, demonstrations, config.maxent())
maxent_rewards = np.asarray(maxent.rewards, np.float64)
print(
    f"MaxEnt: {int(maxent.iterations)} steps, stop rule fired: {bool(maxent.converged)}, "
    f"log-likelihood per demonstration "
    f"{float(maxent.log_likelihood) / DEMONSTRATIONS:.3f}"
)

# %% [markdown]
# ## Scores
#
# Each reward is planned with its own method's discount (Linear IRL's 0.5, under which the
# program certifies the policy; MaxEnt's 0.9). `policy_agreement` is the fraction of
# non-terminal states whose greedy action is optimal for the true reward.

# %%
rewards = {"true": true_rewards, "Linear IRL": linear.rewards, "MaxEnt IRL": maxent_rewards}
discounts = {
    "true": config.planning_discount,
    "Linear IRL": config.linear_discount,
    "MaxEnt IRL": config.maxent_discount,
}
plans = {name: plan(rewards[name], discounts[name]) for name in rewards}
for name, plan_ in plans.items():
    agreement = policy_agreement(plan_.policy, true_q, mdp.terminal, config.agreement_tolerance)
    best_cell = domain.decode(int(np.argmax(rewards[name])))
    print(f"{name:11s} policy agreement {agreement:.3f}, highest reward at {best_cell}")
if ENV == "four-rooms":
    median = np.median(maxent_rewards)
    for name, cell in HALLWAYS.items():
        print(
            f"MaxEnt reward of the {name} hallway {cell}: "
            f"{maxent_rewards[domain.encode(cell)]:+.3f} (median {median:+.3f})"
        )

# %% [markdown]
# The rewards (Fig. 4.4 / 4.5 of the dissertation) and, below, the value and greedy policy
# each one induces (Fig. A.1-A.6). Linear IRL finds a sparse reward: the goal and a few
# cells. The MaxEnt estimate is high where the demonstrations go more often than a soft
# policy from their starts would: at the goal, next to it, and on the paths into the goal
# room through the hallways (with 500 demonstrations all four hallways are above the
# median reward, with the small settings' 100 three of four).

# %%
fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
for ax, (name, values) in zip(axes, rewards.items(), strict=True):
    draw_cell_values(ax, domain, values, cmap="viridis", title=f"reward: {name}")
fig.tight_layout()
plt.show()

fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
for ax, (name, plan_) in zip(axes, plans.items(), strict=True):
    draw_cell_values(
        ax,
        domain,
        np.asarray(plan_.values),
        cmap="magma",
        title=f"value and greedy policy: {name} (discount {discounts[name]})",
    )
    draw_policy(ax, domain.cells[live], np.asarray(plan_.policy)[live], color="tab:cyan")
    mark_cells(ax, GOAL, "goal")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## The Boltzmann policy of a reward, and the early stop
#
# MaxEnt IRL's model of behaviour is the soft policy log pi(a | s) = tau (Q(s, a) - V(s)) of
# soft value iteration (`log_policies`, discount 0.9, tau 1), the quantity NPBRS evaluates
# for every skill at every step. The early-stopped estimate above has small rewards, so its
# soft policy is close to uniform. `config.maxent_converged()` runs the same fit with a
# constant learning rate until the gradient is below 0.01 (experiment 4.2's check): compare
# the probability each fit gives the demonstrated actions, and the hallway rewards.

# %%
converged = maxent_irl(mdp, domain.features, demonstrations, config.maxent_converged())
mask = np.asarray(demonstrations.mask)
states = np.asarray(demonstrations.states)[:, :-1][mask]
actions = np.asarray(demonstrations.actions)[mask]
fits = {"early-stopped (4.2)": maxent, "converged": converged}
soft_vi = config.maxent().soft_vi
for name, fit in fits.items():
    log_pi = np.asarray(log_policies(mdp, domain.features, fit.weights, soft_vi))
    fitted = np.asarray(fit.rewards)
    agreement = policy_agreement(
        plan(fitted, config.maxent_discount).policy,
        true_q,
        mdp.terminal,
        config.agreement_tolerance,
    )
    hallways = [fitted[domain.encode(c)] > np.median(fitted) for c in HALLWAYS.values()]
    print(
        f"{name:20s} {int(fit.iterations):5d} steps; demonstrated action probability "
        f"{np.exp(log_pi[states, actions]).mean():.3f} (uniform {1 / domain.num_actions});"
        f" policy agreement {agreement:.3f}; hallways above the median reward: "
        f"{sum(hallways)} of 4"
    )

fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
for ax, (name, fit) in zip(axes, fits.items(), strict=True):
    draw_cell_values(
        ax, domain, np.asarray(fit.rewards), cmap="viridis", title=f"MaxEnt reward, {name}"
    )
fig.tight_layout()
plt.show()

# %% [markdown]
# The converged fit explains the demonstrations far better and its greedy policy is optimal
# in every state, but it gives the hallways the *lowest* rewards: standing still in a
# hallway (walking into its walls) must be made unattractive, and visits that the map
# forces need no reward. So the bottleneck reward of Fig. 4.5 is a property of the
# early-stopped estimate, not of the maximum-likelihood reward.
