"""epsilon-greedy Q-learning and SMDP Q-learning over options, jitted and vmapped over seeds.

One engine runs both: Q-learning is SMDP Q-learning with an empty option library. The
agent picks a *decision* d at each decision point, a primitive action (d < A) or option
k (d = A + k, only where ``initiation[k, s]``), runs it call-and-return, and on its end
applies the SMDP update (Bradtke & Duff 1995; Sutton, Precup & Singh 1999, eq. 2.20):

    Q(s, d) <- Q(s, d) + alpha [R + gamma^k max_{d' available at s'} Q(s', d') - Q(s, d)],

with R the discounted reward over the k primitive steps, and the bootstrap 0 when s' is
terminal. A primitive action is the special case k = 1. Truncation at ``max_steps`` is not
termination: the last update still bootstraps. Steps always count primitive steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.rl.options import Options, check_options, no_options
from npbrs.rl.trajectories import Trajectories

__all__ = [
    "LearnerConfig",
    "LearningCurves",
    "smdp_target",
    "available_decisions",
    "epsilon_greedy",
    "train",
    "train_seeds",
    "initial_q",
    "rollout",
]


@dataclass(frozen=True)
class LearnerConfig:
    """Settings of the tabular learners (hashable, static under ``jit``).

    Attributes:
        discount: gamma in [0, 1).
        learning_rate: alpha in (0, 1].
        epsilon: probability of a uniformly random available decision.
        episodes: episodes per run.
        q_init: initial Q-value of every non-terminal (state, decision); 0 is optimistic
            under -1 step rewards.
        max_option_steps: an option runs at most this many primitive steps.
    """

    discount: float = 0.9
    learning_rate: float = 0.125
    epsilon: float = 0.1
    episodes: int = 200
    q_init: float = 0.0
    max_option_steps: int = 100

    def __post_init__(self):
        if not 0.0 <= self.discount < 1.0:
            raise InputError(f"discount must lie in [0, 1), got {self.discount}")
        if not 0.0 < self.learning_rate <= 1.0:
            raise InputError(f"learning_rate must lie in (0, 1], got {self.learning_rate}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise InputError(f"epsilon must lie in [0, 1], got {self.epsilon}")
        if int(self.episodes) < 1:
            raise InputError(f"episodes must be a positive integer, got {self.episodes}")
        if int(self.max_option_steps) < 1:
            raise InputError(f"max_option_steps must be positive, got {self.max_option_steps}")


class LearningCurves(NamedTuple):
    """q_values: float[..., S, A + K]; steps, returns, decisions: [..., episodes]."""

    q_values: jax.Array
    steps: jax.Array
    returns: jax.Array
    decisions: jax.Array


def smdp_target(discounted_reward, duration, discount, next_value, next_terminal):
    """R + gamma^k max Q(s', .), with the bootstrap dropped at a terminal s'."""
    return discounted_reward + jnp.where(next_terminal, 0.0, discount**duration * next_value)


def available_decisions(options: Options, num_actions: int, state) -> jax.Array:
    """bool[A + K]: primitives always, option k where ``initiation[k, state]``."""
    return jnp.concatenate([jnp.ones(num_actions, bool), options.initiation[:, state]])


def epsilon_greedy(key, q_row, available, epsilon):
    """A random available decision w.p. epsilon, else a greedy one (ties broken at random)."""
    key_explore, key_tie, key_random = jax.random.split(key, 3)
    masked = jnp.where(available, q_row, -jnp.inf)
    best = available & (masked >= jnp.max(masked))
    noise = jax.random.uniform(key_tie, q_row.shape)
    greedy = jnp.argmax(jnp.where(best, noise, -1.0))
    random = jnp.argmax(jnp.where(available, jax.random.uniform(key_random, q_row.shape), -1.0))
    return jnp.where(jax.random.uniform(key_explore) < epsilon, random, greedy).astype(jnp.int32)


def _pad_library(options: Options) -> Options:
    # A never-available dummy keeps gathers valid when the library is empty.
    if options.num_options:
        return options
    s = options.num_states
    return Options(jnp.zeros((1, s), bool), jnp.zeros((1, s), jnp.int32), jnp.ones((1, s)))


def initial_q(mdp: TabularMDP, num_options: int, q_init: float) -> jax.Array:
    """float[S, A + K]: ``q_init`` everywhere except terminal states (0)."""
    q = jnp.full((mdp.num_states, mdp.num_actions + num_options), q_init, jnp.float32)
    return jnp.where(mdp.terminal[:, None], 0.0, q)


class _Step(NamedTuple):
    key: jax.Array
    q: jax.Array
    state: jax.Array
    t: jax.Array
    ret: jax.Array
    running: jax.Array  # a multi-step option is in progress
    decision: jax.Array
    origin: jax.Array  # state where the running decision started
    reward_sum: jax.Array  # discounted reward since origin
    duration: jax.Array
    done: jax.Array
    num_decisions: jax.Array


def _episode(key, q, mdp: TabularMDP, options: Options, config: LearnerConfig, learn: bool,
             record: bool, epsilon):
    """Run one episode; returns (q, steps, return, decisions, record arrays)."""
    num_actions = mdp.num_actions
    num_real = q.shape[1] - num_actions  # options in the library (the dummy excluded)
    library = _pad_library(options)
    key, key_start = jax.random.split(key)
    s0 = jax.random.choice(key_start, mdp.num_states, p=mdp.start_probs).astype(jnp.int32)
    max_steps = mdp.max_steps
    zeros_i = jnp.zeros(max_steps if record else 0, jnp.int32)
    zeros_f = jnp.zeros(max_steps if record else 0, jnp.float32)

    def available(state):
        mask = available_decisions(library, num_actions, state)
        return mask[: num_actions + num_real]

    def body(carry):
        step, (rec_s, rec_a, rec_r, rec_d) = carry
        key, key_choose, key_branch, key_stop = jax.random.split(step.key, 4)
        chosen = epsilon_greedy(key_choose, step.q[step.state], available(step.state), epsilon)
        decision = jnp.where(step.running, step.decision, chosen)
        origin = jnp.where(step.running, step.origin, step.state)
        reward_sum = jnp.where(step.running, step.reward_sum, 0.0)
        duration = jnp.where(step.running, step.duration, 0)
        num_decisions = step.num_decisions + jnp.where(step.running, 0, 1)
        is_option = decision >= num_actions
        option = jnp.clip(decision - num_actions, 0, library.num_options - 1)
        action = jnp.where(is_option, library.policy[option, step.state], decision)

        branch = jax.random.choice(
            key_branch, mdp.next_states.shape[2], p=mdp.next_probs[step.state, action]
        )
        next_state = mdp.next_states[step.state, action, branch]
        reward = mdp.rewards[step.state, action, branch]
        reward_sum = reward_sum + config.discount**duration * reward
        duration = duration + 1
        t = step.t + 1
        terminal = mdp.terminal[next_state]
        stops = jax.random.uniform(key_stop) < library.termination[option, next_state]
        ends = (
            ~is_option
            | terminal
            | stops
            | (duration >= config.max_option_steps)
            | (t >= max_steps)
        )
        q = step.q
        if learn:
            next_value = jnp.max(jnp.where(available(next_state), q[next_state], -jnp.inf))
            target = smdp_target(reward_sum, duration, config.discount, next_value, terminal)
            updated = q[origin, decision] + config.learning_rate * (target - q[origin, decision])
            q = q.at[origin, decision].set(jnp.where(ends, updated, q[origin, decision]))
        if record:
            rec_s = rec_s.at[step.t].set(step.state)
            rec_a = rec_a.at[step.t].set(action)
            rec_r = rec_r.at[step.t].set(reward)
            rec_d = rec_d.at[step.t].set(decision)
        new = _Step(key, q, next_state, t, step.ret + reward, ~ends, decision, origin,
                    reward_sum, duration, terminal, num_decisions)
        return new, (rec_s, rec_a, rec_r, rec_d)

    def cond(carry):
        step, _ = carry
        return ~step.done & (step.t < max_steps)

    f0 = jnp.float32(0.0)
    i0 = jnp.int32(0)
    start = _Step(key, q, s0, i0, f0, jnp.bool_(False), i0, s0, f0, i0,
                  mdp.terminal[s0], i0)
    step, records = jax.lax.while_loop(cond, body, (start, (zeros_i, zeros_i, zeros_f, zeros_i)))
    return step.q, step.t, step.ret, step.num_decisions, step.state, records


@partial(jax.jit, static_argnames=("config",))
def train(key, mdp: TabularMDP, options: Options, config: LearnerConfig,
          q_start: jax.Array | None = None) -> LearningCurves:
    """Learn for ``config.episodes`` episodes from one key.

    ``q_start`` (float[S, A + K]) overrides the constant ``config.q_init``.
    """
    q0 = initial_q(mdp, options.num_options, config.q_init) if q_start is None else q_start

    def one_episode(q, key_episode):
        q, steps, ret, decisions, _, _ = _episode(
            key_episode, q, mdp, options, config, True, False, config.epsilon
        )
        return q, (steps, ret, decisions)

    keys = jax.random.split(key, config.episodes)
    q, (steps, returns, decisions) = jax.lax.scan(one_episode, q0, keys)
    return LearningCurves(q, steps, returns, decisions)


def train_seeds(seeds, mdp: TabularMDP, options: Options | None, config: LearnerConfig,
                q_start: jax.Array | None = None) -> LearningCurves:
    """`train` for several integer seeds in one vmapped call; outputs get a leading seed axis."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise InputError("need at least one seed")
    options = no_options(mdp.num_states) if options is None else check_options(
        options, mdp.num_states, mdp.num_actions
    )
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))
    return jax.vmap(train, in_axes=(0, None, None, None, None))(
        keys, mdp, options, config, q_start
    )


@partial(jax.jit, static_argnames=("num_episodes", "config"))
def _rollouts(key, mdp, options, q_values, num_episodes, config, epsilon):
    def one(key_episode):
        _, steps, _, _, last, (s, a, r, d) = _episode(
            key_episode, q_values, mdp, options, config, False, True, epsilon
        )
        return steps, last, s, a, r, d

    steps, last, s, a, r, d = jax.vmap(one)(jax.random.split(key, num_episodes))
    valid = jnp.arange(mdp.max_steps)[None, :] < steps[:, None]
    # states[i, :steps[i]] were visited before each action; the rest is the final state.
    visited = jnp.concatenate([valid, jnp.zeros_like(valid[:, :1])], axis=1)
    states = jnp.where(visited, jnp.pad(s, ((0, 0), (0, 1))), last[:, None])
    return Trajectories(
        states.astype(jnp.int32),
        jnp.where(valid, a, 0).astype(jnp.int32),
        jnp.where(valid, r, 0.0),
        steps.astype(jnp.int32),
        jnp.where(valid, d, -1).astype(jnp.int32),
    )


def rollout(key, mdp: TabularMDP, q_values, num_episodes: int, options: Options | None = None,
            epsilon: float = 0.0, config: LearnerConfig | None = None) -> Trajectories:
    """Episodes of the (epsilon-)greedy policy of ``q_values`` over primitives and options.

    The trajectories hold the primitive actions taken, also inside options, with the
    decision behind each in ``decisions``. Ties between equal Q-values are broken at random.
    """
    if int(num_episodes) < 1:
        raise InputError(f"num_episodes must be positive, got {num_episodes}")
    options = no_options(mdp.num_states) if options is None else check_options(
        options, mdp.num_states, mdp.num_actions
    )
    q_values = jnp.asarray(q_values, jnp.float32)
    expected = (mdp.num_states, mdp.num_actions + options.num_options)
    if q_values.shape != expected:
        raise InputError(f"q_values must have shape {expected}, got {q_values.shape}")
    config = config or LearnerConfig()
    return _rollouts(key, mdp, options, q_values, int(num_episodes), config, jnp.float32(epsilon))
