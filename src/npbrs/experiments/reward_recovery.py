"""Experiment 4.2: recovering the reward with Linear IRL and MaxEnt IRL (Fig. 4.4, 4.5, A.1-A.6).

Setting (dissertation section 4.2 and Appendix A). Grid-world or four-rooms with the goal in
the bottom-right corner (11, 11). The true reward is 1 for entering the goal (terminal) and
0 elsewhere; every episode starts in a uniformly random non-goal cell. The optimal policy
comes from value iteration (gamma 0.9, ties between optimal actions broken at random in
the demonstrations).

- **Linear IRL** (Ng & Russell 2000) gets the optimal policy, gamma = 0.5, R_max = 1. The
  seed's lambda = 10 cannot be used as such: the program is positively homogeneous in R,
  so every lambda at or above a threshold lambda* (about 2-3.5 here) has R = 0 as its only
  optimum; the dissertation's code min-max normalised its LP output, which hides that. By
  default lambda = 0.9 lambda*, the sparsest non-zero reward (``linear_l1_penalty`` sets
  lambda directly). Actions that value iteration finds equally optimal are passed as
  ``equivalent_actions``: with a single tie-broken action per state the program invents a
  preference (e.g. "right before down") that no greedy agent on the true reward has, and
  its reward then ties bad actions with good ones in about 1 state in 12.
- **MaxEnt IRL** (causal, `npbrs.irl.maxent`) gets 500 demonstrations of the optimal
  policy, one-hot state features, lr0 = 0.2 with irl-maxent's "linear decay" lr0 / (1 + k),
  delta = 0.01 and irl-maxent's stopping rule (stop when no weight moves by more than delta
  in a step), with soft-VI discount 0.9 and inverse temperature 1. Why the step rule: with
  one-hot features the maximum-likelihood reward is at infinity (cells the demonstrations
  never enter go to -inf), and under lr0 / (1 + k) the weights can move at most about
  0.2 ln k, so "gradient max-abs < delta" is never met; the step rule is what the seed's
  settings (taken from irl-maxent) mean, and it stops after about 20 steps. That estimate
  is close to the gradient at w = 0, demonstrated minus expected visitation, which is why
  bottleneck hallways get above-median reward (Fig. 4.5).
- ``maxent_converged`` (in results.json, no figure) runs the same MaxEnt to the gradient
  rule with a constant learning rate, as a check: its greedy policy is as good, but it puts
  the *lowest* rewards on the hallways (staying in a hallway by walking into its walls must
  be made unattractive, and visitation forced by the map needs no reward). The
  bottleneck observation is a property of the early-stopped estimate.

Each recovered reward is then solved by value iteration with its method's discount (the
Linear reward with 0.5, under which the LP certifies the policy; MaxEnt's with 0.9) and
scored by ``policy_agreement``: the fraction of non-terminal states whose greedy action
(first maximum) is optimal for the true reward (attains the true optimal Q within
``agreement_tolerance`` x max |Q|). Each method's ``wall_seconds`` includes JAX's
compilation on first use (most of MaxEnt's time here).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np
from numpy.typing import ArrayLike

from npbrs.envs import HALLWAYS, StateSet, TabularMDP, Task, make_domain, make_mdp
from npbrs.errors import InputError
from npbrs.folders import output_folder
from npbrs.io import (
    atomic_save_npz,
    atomic_savefig,
    atomic_write_json,
    run_metadata,
)
from npbrs.irl.linear import LinearIRLConfig, l1_penalty_threshold, linear_irl
from npbrs.irl.maxent import MaxEntConfig, maxent_irl
from npbrs.limits import MAX_DEMOS, MAX_STEPS, SEED_MAX
from npbrs.rl import rollout, value_iteration
from npbrs.rl.soft import SoftVIConfig
from npbrs.settings import Validated, setting

__all__ = ["Config", "ENVS", "FIGURES", "run", "state_reward_mdp", "policy_agreement"]

ENVS = ("grid-world", "four-rooms")
METHODS = ("true", "linear", "maxent")
#: Figure files per environment: the reward heatmaps, then value/policy for each reward.
FIGURES = {
    "grid-world": {
        "rewards": "fig4_4_rewards.png",
        "true": "figA1_true_values.png",
        "linear": "figA2_linear_values.png",
        "maxent": "figA3_maxent_values.png",
    },
    "four-rooms": {
        "rewards": "fig4_5_rewards.png",
        "true": "figA4_true_values.png",
        "linear": "figA5_linear_values.png",
        "maxent": "figA6_maxent_values.png",
    },
}
TITLES = {"true": "true reward", "linear": "Linear IRL", "maxent": "MaxEnt IRL"}


@dataclass(frozen=True)
class Config(Validated):
    """Settings of experiment 4.2; defaults are the dissertation's where it gives them.

    Attributes:
        env: ``"grid-world"`` or ``"four-rooms"``.
        seed: root seed of the demonstrations.
        demonstrations: number of MaxEnt demonstrations (500).
        goal: the goal cell (row, col).
        planning_discount: gamma of value iteration on the true reward (optimal policy,
            demonstrations, true Q for the agreement).
        max_steps: episode cap of the demonstrations.
        linear_discount, linear_max_reward: Linear IRL's gamma (0.5) and R_max (1).
        linear_l1_penalty: lambda, or ``None`` for ``linear_l1_fraction`` x lambda*.
        linear_l1_fraction: see above (0.9: the sparsest non-zero reward).
        maxent_discount, maxent_inverse_temperature: soft VI's gamma and tau.
        maxent_learning_rate, maxent_decay_rate: lr_k = lr0 / (1 + decay k) (0.2, 1).
        maxent_tolerance: delta (0.01).
        maxent_stop_rule: ``"step"`` (irl-maxent's rule, see the module docstring) or
            ``"gradient"``.
        maxent_max_iterations: cap on MaxEnt gradient steps.
        converged_check: also fit MaxEnt to the gradient rule (``maxent_converged``).
        agreement_tolerance: relative tolerance on the true optimal Q.
    """

    env: str = "grid-world"
    seed: int = setting(0, low=0, high=SEED_MAX)
    demonstrations: int = setting(500, low=1, high=MAX_DEMOS)
    goal: tuple[int, int] = (11, 11)
    planning_discount: float = setting(0.9, low=0.0, high=1.0, high_open=True)
    max_steps: int = setting(1000, low=1, high=MAX_STEPS)
    linear_discount: float = 0.5
    linear_max_reward: float = 1.0
    linear_l1_penalty: float | None = None
    linear_l1_fraction: float = setting(0.9, low=0.0, high=1.0, low_open=True, high_open=True)
    maxent_discount: float = 0.9
    maxent_inverse_temperature: float = 1.0
    maxent_learning_rate: float = 0.2
    maxent_decay_rate: float = 1.0
    maxent_tolerance: float = 0.01
    maxent_stop_rule: str = "step"
    maxent_max_iterations: int = setting(5000, low=1, high=10**6)
    converged_check: bool = True
    agreement_tolerance: float = setting(1e-4, low=0.0)

    def check(self) -> None:
        if self.env not in ENVS:
            raise InputError(f"unknown env {self.env!r}; valid: {', '.join(ENVS)}")
        self.linear()  # validate the method settings eagerly
        self.maxent()

    def linear(self, l1_penalty: float | None = None) -> LinearIRLConfig:
        penalty = self.linear_l1_penalty if l1_penalty is None else l1_penalty
        return LinearIRLConfig(
            discount=self.linear_discount,
            l1_penalty=10.0 if penalty is None else penalty,
            max_reward=self.linear_max_reward,
        )

    def maxent(self) -> MaxEntConfig:
        return MaxEntConfig(
            soft_vi=SoftVIConfig(
                discount=self.maxent_discount, inverse_temperature=self.maxent_inverse_temperature
            ),
            learning_rate=self.maxent_learning_rate,
            decay_rate=self.maxent_decay_rate,
            tolerance=self.maxent_tolerance,
            stop_rule=self.maxent_stop_rule,
            max_iterations=self.maxent_max_iterations,
        )

    def maxent_converged(self) -> MaxEntConfig:
        """The check: the same soft VI, constant learning rate 1, the gradient rule."""
        return MaxEntConfig(
            soft_vi=self.maxent().soft_vi,
            learning_rate=1.0,
            decay_rate=0.0,
            tolerance=self.maxent_tolerance,
            stop_rule="gradient",
            max_iterations=self.maxent_max_iterations,
        )


def state_reward_mdp(mdp: TabularMDP, state_rewards: ArrayLike) -> TabularMDP:
    """The same dynamics with r(s, a, s') = R(s'): a reward earned on arrival in s'
    (``state_rewards`` float[S])."""
    state_rewards = np.asarray(state_rewards, dtype=np.float32)
    next_states = np.asarray(mdp.next_states)
    return TabularMDP.create(
        next_states, mdp.next_probs, state_rewards[next_states], mdp.terminal, mdp.start_probs,
        mdp.max_steps,
    )  # fmt: skip


def _plan(mdp: TabularMDP, state_rewards, discount: float):
    # A tight tolerance: with gamma = 0.5 the values 20 steps away are ~1e-6.
    return value_iteration(
        state_reward_mdp(mdp, state_rewards), discount, tolerance=1e-12, max_iterations=20_000
    )


def policy_agreement(
    policy: ArrayLike, true_q_values: ArrayLike, terminal: ArrayLike, tolerance: float = 1e-4
) -> float:
    """Fraction of non-terminal states where ``policy`` attains the true optimal Q.

    Args:
        policy: int[S]; true_q_values: float[S, A]; terminal: bool[S].
        tolerance: relative to max |Q|.
    """
    q = np.asarray(true_q_values, dtype=np.float64)
    policy = np.asarray(policy)
    slack = tolerance * max(np.abs(q).max(), 1e-12)
    good = q[np.arange(q.shape[0]), policy] >= q.max(axis=1) - slack
    live = ~np.asarray(terminal)
    return float(good[live].mean())


def run(config: Config, out_dir: str | os.PathLike) -> dict:
    """Run experiment 4.2 on ``config.env``; write figures, ``rewards.npz``, ``results.json``."""
    with output_folder(out_dir, command="reward-recovery") as out:
        return _run(config, out)


def _run(config: Config, out: Path) -> dict:
    started = time.perf_counter()
    domain = make_domain(config.env)
    if not domain.is_free(*config.goal):
        raise InputError(f"goal {tuple(config.goal)} is a wall or off the map of {config.env}")
    task = Task(
        "reward recovery",
        StateSet(None),
        StateSet(tuple(config.goal)),
        "reach the goal from a random cell",
        max_steps=config.max_steps,
    )
    mdp = make_mdp(domain, task)
    terminal = np.asarray(mdp.terminal)
    goal_state = domain.encode(config.goal)
    true_rewards = np.zeros(domain.num_states)
    true_rewards[goal_state] = 1.0

    true_plan = _plan(mdp, true_rewards, config.planning_discount)
    true_q = np.asarray(true_plan.q_values, dtype=np.float64)
    slack = config.agreement_tolerance * np.abs(true_q).max()
    optimal_actions = true_q >= true_q.max(axis=1, keepdims=True) - slack

    # Linear IRL from the optimal policy.
    clock = time.perf_counter()
    policy = np.asarray(true_plan.policy)
    threshold = l1_penalty_threshold(mdp, policy, config.linear_discount, optimal_actions)
    penalty = (
        config.linear_l1_fraction * threshold
        if config.linear_l1_penalty is None
        else config.linear_l1_penalty
    )
    linear = linear_irl(mdp, policy, config.linear(penalty), optimal_actions)
    linear_seconds = time.perf_counter() - clock

    # MaxEnt IRL from demonstrations of the optimal policy.
    key = jax.random.key(config.seed)
    demonstrations = rollout(
        key, state_reward_mdp(mdp, true_rewards), true_plan.q_values, config.demonstrations
    )
    clock = time.perf_counter()
    maxent = maxent_irl(mdp, domain.features, demonstrations, config.maxent())
    maxent_rewards = np.asarray(jax.block_until_ready(maxent.rewards), dtype=np.float64)
    maxent_seconds = time.perf_counter() - clock

    rewards = {"true": true_rewards, "linear": linear.rewards, "maxent": maxent_rewards}
    discounts = {
        "true": config.planning_discount,
        "linear": config.linear_discount,
        "maxent": config.maxent_discount,
    }
    plans = {name: _plan(mdp, rewards[name], discounts[name]) for name in METHODS}
    visits = _hallway_visits(domain, demonstrations) if config.env == "four-rooms" else None

    def scores(state_rewards, plan) -> dict:
        entry = {
            "policy_agreement": policy_agreement(
                plan.policy, true_q, terminal, config.agreement_tolerance
            ),
            "argmax_reward_cell": list(domain.decode(int(np.argmax(state_rewards)))[:2]),
            "goal_reward": float(state_rewards[goal_state]),
            "median_reward": float(np.median(state_rewards)),
        }
        if visits is not None:
            hallway = {
                name: float(state_rewards[domain.encode(cell)]) for name, cell in HALLWAYS.items()
            }
            entry["hallway_reward"] = hallway
            entry["hallways_above_median"] = bool(
                all(value > entry["median_reward"] for value in hallway.values())
            )
        return entry

    results: dict = {
        "env": config.env,
        "goal": list(config.goal),
        "num_demonstrations": int(demonstrations.num_trajectories),
        "mean_demonstration_length": float(np.mean(np.asarray(demonstrations.lengths))),
    }
    if visits is not None:
        results["hallway_visit_fraction"] = visits
    results["linear"] = {
        **scores(linear.rewards, plans["linear"]),
        "l1_penalty": float(penalty),
        "l1_penalty_threshold": float(threshold),
        "objective": linear.objective,
        "nonzero_rewards": int(np.sum(np.abs(linear.rewards) > 1e-9)),
        "wall_seconds": round(linear_seconds, 4),
    }
    results["maxent"] = {
        **scores(maxent_rewards, plans["maxent"]),
        **_fit_summary(maxent, demonstrations.num_trajectories),
        "wall_seconds": round(maxent_seconds, 4),
    }
    if config.converged_check:
        clock = time.perf_counter()
        converged = maxent_irl(mdp, domain.features, demonstrations, config.maxent_converged())
        converged_rewards = np.asarray(jax.block_until_ready(converged.rewards), np.float64)
        seconds = time.perf_counter() - clock
        results["maxent_converged"] = {
            **scores(converged_rewards, _plan(mdp, converged_rewards, config.maxent_discount)),
            **_fit_summary(converged, demonstrations.num_trajectories),
            "settings": "learning rate 1 (constant), stop when gradient max-abs < delta",
            "wall_seconds": round(seconds, 4),
        }
        rewards_to_save = {**rewards, "maxent_converged": converged_rewards}
    else:
        rewards_to_save = rewards

    names = FIGURES[config.env]
    _figures(domain, rewards, plans, goal_state, terminal, out, names)
    atomic_save_npz(
        out / "rewards.npz", cells=domain.cells,
        **{f"{name}_rewards": value for name, value in rewards_to_save.items()},
    )  # fmt: skip
    results["figures"] = [names[k] for k in ("rewards", *METHODS)]
    results = {**run_metadata(config, config.seed, time.perf_counter() - started), **results}
    atomic_write_json(out / "results.json", results)
    return results


def _fit_summary(result, num_demonstrations: int) -> dict:
    return {
        "iterations": int(result.iterations),
        "converged": bool(result.converged),
        "gradient_max_abs": float(result.gradient_max_abs),
        "log_likelihood_per_demonstration": float(result.log_likelihood) / num_demonstrations,
    }


def _hallway_visits(domain, demonstrations) -> dict:
    """Fraction of demonstrations that pass through each hallway."""
    states = np.asarray(demonstrations.states)
    lengths = np.asarray(demonstrations.lengths)
    real = np.arange(states.shape[1])[None, :] <= lengths[:, None]
    out = {}
    for name, cell in HALLWAYS.items():
        out[name] = float(np.mean(np.any((states == domain.encode(cell)) & real, axis=1)))
    return out


def _figures(domain, rewards, plans, goal_state, terminal, out: Path, names) -> None:
    from npbrs.plotting import draw_cell_values, draw_policy, mark_cells, plt

    goal_cell = domain.cells[goal_state]
    live = ~terminal
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for ax, (label, name) in zip(
        axes, (("(a)", "true"), ("(b)", "linear"), ("(c)", "maxent")), strict=True
    ):
        draw_cell_values(ax, domain, rewards[name], cmap="viridis", title=f"{label} {TITLES[name]}")
    fig.suptitle(f"{domain.name}: rewards, goal {tuple(int(v) for v in goal_cell)}")
    fig.tight_layout()
    atomic_savefig(fig, out / names["rewards"], dpi=110)
    plt.close(fig)

    for name in METHODS:
        plan = plans[name]
        fig, ax = plt.subplots(figsize=(6.2, 5.4))
        draw_cell_values(
            ax,
            domain,
            np.asarray(plan.values),
            cmap="magma",
            title=f"{domain.name}: values and greedy policy, {TITLES[name]}",
        )
        draw_policy(ax, domain.cells[live], np.asarray(plan.policy)[live], color="tab:cyan")
        mark_cells(ax, goal_cell, "goal")
        ax.legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        atomic_savefig(fig, out / names[name], dpi=110)
        plt.close(fig)
