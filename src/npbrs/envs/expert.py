"""An expert in a Gymnasium env's own task: its optimal actions, and its episodes in the
real env (what ``npbrs demonstrate`` writes and the Taxi experiment segments).

The episodes run in ``gymnasium.make(ID, **kwargs)``, each reset with its own seed drawn
from the given one, and end where the env ends them (``terminated``, or ``truncated`` by
its time limit; the model's ``max_steps`` for an env without one). The policy acts on the
env's model (`npbrs.envs.toy_text`), and every step the env takes is checked against that
model, so no demonstration comes from dynamics the model does not hold.
"""

from __future__ import annotations

import numbers
import warnings
from dataclasses import dataclass

import numpy as np

from npbrs.envs.toy_text import GymnasiumModel
from npbrs.errors import InputError
from npbrs.limits import MAX_DEMOS, MAX_STEPS, SEED_MAX, check_int
from npbrs.rl.planning import value_iteration

__all__ = ["TIE_TOLERANCE", "Rollouts", "optimal_actions", "roll_out"]

#: Actions within this much (relative to |max Q|, at least absolute) of the best are tied:
#: float32 value iteration leaves equal values a few ulps apart at most.
TIE_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Rollouts:
    """Episodes in a Gymnasium env: per episode its states s0..sT, actions a0..aT-1 and the
    env's rewards r0..rT-1; ``terminated[i]`` False where the time limit ended episode i."""

    states: list[np.ndarray]
    actions: list[np.ndarray]
    rewards: list[np.ndarray]
    terminated: np.ndarray

    @property
    def lengths(self) -> np.ndarray:
        return np.array([len(a) for a in self.actions])

    @property
    def returns(self) -> np.ndarray:
        """The undiscounted return of each episode under the env's reward."""
        return np.array([float(np.sum(r, dtype=np.float64)) for r in self.rewards])


def optimal_actions(model: GymnasiumModel, discount: float) -> list[np.ndarray]:
    """Per state, the actions greedy in Q* of the env's task (all of them where tied)."""
    q = np.asarray(value_iteration(model.mdp, discount).q_values, np.float64)
    best = q.max(axis=1, keepdims=True)
    tied = q >= best - TIE_TOLERANCE * np.maximum(1.0, np.abs(best))
    return [np.flatnonzero(row) for row in tied]


def roll_out(
    model: GymnasiumModel, epsilon: float, episodes: int, seed: int, discount: float = 0.99
) -> Rollouts:
    """``episodes`` episodes of the epsilon-greedy policy in Q* (``epsilon`` 0: the optimal
    policy) in the real env of ``model``; the same seed gives the same episodes."""
    import gymnasium

    check_int("episodes", episodes, 1, MAX_DEMOS)
    check_int("seed", seed, 0, SEED_MAX)
    if (
        isinstance(epsilon, bool)
        or not isinstance(epsilon, numbers.Real)
        or not (0 <= epsilon <= 1)
    ):  # NaN compares False
        raise InputError(f"epsilon must be a number in [0, 1], got {epsilon!r}")
    if model.mdp.max_steps > MAX_STEPS:
        raise InputError(
            f"{model.domain.name}: a time limit of {model.mdp.max_steps} steps; "
            f"demonstrate records at most {MAX_STEPS} per episode (give a smaller "
            "max_episode_steps)"
        )
    best = optimal_actions(model, discount)
    # one stream for the policy, one for the env's resets, so neither shifts the other
    policy_seeds, env_seeds = np.random.SeedSequence(seed).spawn(2)
    rng = np.random.default_rng(policy_seeds)
    resets = env_seeds.generate_state(episodes)
    next_states, next_probs = model.domain.next_states, model.domain.next_probs
    rewards_of = np.asarray(model.mdp.rewards)
    terminal = np.asarray(model.mdp.terminal)
    num_actions, cap = model.domain.num_actions, model.mdp.max_steps
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the env's deprecation notices, not the user's
        env = gymnasium.make(model.env_id, **model.kwargs)
    states, actions, rewards, terminated = [], [], [], []
    try:
        for i, reset in enumerate(resets):
            state = int(env.reset(seed=int(reset))[0])
            if terminal[state]:
                raise InputError(
                    f"{model.domain.name}: episode {i} starts in the terminal "
                    f"state {state}; there is nothing to demonstrate"
                )
            path, taken, got, done = [state], [], [], False
            while not done and len(taken) < cap:  # cap: for an env without a TimeLimit
                if epsilon > 0 and rng.random() < epsilon:
                    action = int(rng.integers(num_actions))
                else:
                    choices = best[state]
                    action = int(choices[0] if len(choices) == 1 else rng.choice(choices))
                observation, reward, ended, truncated, _ = env.step(action)
                nxt, ended = int(observation), bool(ended)
                branch = (
                    (next_states[state, action] == nxt)
                    & (next_probs[state, action] > 0)
                    & np.isclose(rewards_of[state, action], reward, rtol=1e-6, atol=1e-6)
                )
                if not branch.any() or ended != bool(terminal[nxt]):
                    raise InputError(
                        f"{model.domain.name}: episode {i}, step {len(taken)}: the env went "
                        f"from state {state} with action {action} to {nxt} (reward {reward}, "
                        f"terminated {ended}), which its P does not list; P is not this "
                        "env's model"
                    )
                path.append(nxt)
                taken.append(action)
                got.append(float(reward))
                state = nxt
                done = ended or bool(truncated)
            states.append(np.array(path, np.int64))
            actions.append(np.array(taken, np.int64))
            rewards.append(np.array(got, np.float64))
            terminated.append(bool(terminal[state]))
    finally:
        env.close()
    return Rollouts(states, actions, rewards, np.array(terminated))
