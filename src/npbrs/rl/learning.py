"""epsilon-greedy Q-learning, SMDP Q-learning and intra-option Q-learning over options,
jitted and vmapped over seeds.

One engine runs all three: Q-learning is SMDP Q-learning with an empty option library. The
agent picks a *decision* d at each decision point, a primitive action (d < A) or option
k (d = A + k, only where ``initiation[k, s]``), and runs it call-and-return. The behaviour
is the same for every learner; ``LearnerConfig.learner`` only chooses the update.

``learner="smdp"`` (the default, the dissertation's): on the end of a decision, the SMDP
update (Bradtke & Duff 1995; Sutton, Precup & Singh 1999, eq. 2.20)

    Q(s, d) <- Q(s, d) + alpha [R + gamma^k max_{d' available at s'} Q(s', d') - Q(s, d)],

with R the discounted reward over the k primitive steps, and the bootstrap 0 when s' is
terminal. A primitive action is the special case k = 1.

``learner="intra-option"`` (Sutton, Precup & Singh 1999, section 3.2): after *every*
primitive step (s, a, r, s'), whether taken as a primitive decision or inside an option,
the primitive action a (always a decision here) and every option o *consistent* with the
step, ``policy[o, s] == a``, are updated at s from the same pre-step Q:

    Q(s, o) <- Q(s, o) + alpha [r + gamma U(s', o) - Q(s, o)],
    U(s', o) = (1 - beta_o(s')) Q(s', o) + beta_o(s') max_{d' available at s'} Q(s', d'),

with beta = 1 for a primitive action (so its target is the Q-learning one) and the
bootstrap 0 when s' is terminal. An option is updated at s when it can *be* at s: where it
can start (``initiation[o, s]``) or continue (``termination[o, s] < 1``). For options
whose beta is 1 outside their initiation set (the hallway options) that is just the
initiation set; for learned options, whose beta can be < 1 outside it, it keeps
Q(s', o) -- the continuation value in U -- learned instead of frozen at ``q_init`` (see
docs/decisions.md). The executed option is always among the updated ones. The
``max_option_steps`` cap is part of the behaviour, not of the option the values describe.

For both, truncation at ``max_steps`` is not termination: the last update still
bootstraps. Steps always count primitive steps.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from npbrs.envs.tabular import TabularMDP
from npbrs.errors import InputError
from npbrs.limits import MAX_EPISODES, MAX_OPTION_STEPS
from npbrs.rl.options import Options, check_options, no_options
from npbrs.rl.trajectories import Trajectories
from npbrs.settings import Validated, setting

__all__ = [
    "LEARNERS",
    "LearnerConfig",
    "LearningCurves",
    "smdp_target",
    "availability_table",
    "epsilon_greedy",
    "train",
    "train_seeds",
    "initial_q",
    "rollout",
    "intra_option_update",
]

#: The update rules of `LearnerConfig.learner`.
LEARNERS = ("smdp", "intra-option")


@dataclass(frozen=True)
class LearnerConfig(Validated):
    """Settings of the tabular learners (hashable, static under ``jit``).

    Attributes:
        discount: gamma in [0, 1).
        learning_rate: alpha in (0, 1].
        epsilon: probability of a uniformly random available decision.
        episodes: episodes per run.
        q_init: initial Q-value of every non-terminal (state, decision); terminal states
            are 0. Under -1 step rewards, 0 is optimistic (every untried decision looks
            better than any tried one, so greedy learning explores systematically) and
            ``-1 / (1 - discount)`` (the value of never reaching the goal) is pessimistic.
            ``train(..., q_start=...)`` overrides it with a full table.
        max_option_steps: an option runs at most this many primitive steps.
        learner: the update rule, one of ``LEARNERS``: ``"smdp"`` (SMDP Q-learning, one
            update per finished decision) or ``"intra-option"`` (intra-option Q-learning,
            every primitive step updates its action and every consistent option). Without
            options both are Q-learning. The behaviour policy is the same for both.
    """

    discount: float = setting(0.9, low=0.0, high=1.0, high_open=True)
    learning_rate: float = setting(0.125, low=0.0, high=1.0, low_open=True)
    epsilon: float = setting(0.1, low=0.0, high=1.0)
    episodes: int = setting(200, low=1, high=MAX_EPISODES)
    q_init: float = setting(0.0)
    max_option_steps: int = setting(100, low=1, high=MAX_OPTION_STEPS)
    learner: str = setting("smdp", choices=LEARNERS)


class LearningCurves(NamedTuple):
    """q_values: float[..., S, A + K]; steps, returns, decisions: [..., episodes]."""

    q_values: jax.Array
    steps: jax.Array
    returns: jax.Array
    decisions: jax.Array


def smdp_target(
    discounted_reward: ArrayLike,
    duration: ArrayLike,
    discount: ArrayLike,
    next_value: ArrayLike,
    next_terminal: ArrayLike,
) -> jax.Array:
    """R + gamma^k max Q(s', .), with the bootstrap dropped at a terminal s'.

    Scalars or arrays of one broadcast shape (k = ``duration``, max Q(s', .) = ``next_value``).

    gamma^k is formed in ``next_value``'s dtype (a Python-float gamma to an int32 power k
    would otherwise be the default float, float64 under x64).
    """
    discount = jnp.asarray(discount, jnp.result_type(next_value))
    return discounted_reward + jnp.where(next_terminal, 0.0, discount**duration * next_value)


def intra_option_update(
    q: jax.Array,
    state: ArrayLike,
    action: ArrayLike,
    reward: ArrayLike,
    next_state: ArrayLike,
    next_terminal: ArrayLike,
    options: Options,
    availability: jax.Array,
    discount: ArrayLike,
    learning_rate: ArrayLike,
    learn: ArrayLike = True,
) -> jax.Array:
    """One intra-option Q-learning step on the table: returns the new float[S, A + K] ``q``.

    Updates Q(state, action) and Q(state, A + o) for every option o consistent with the
    step (``policy[o, state] == action``) that can be at ``state`` (``initiation[o, state]``
    or ``termination[o, state] < 1``), all from the Q-values before the step:

        target(o) = r + gamma [(1 - beta_o(s')) Q(s', o) + beta_o(s') max_{d' avail.} Q(s', d')],

    0 bootstrap if ``next_terminal``; a primitive action has beta = 1. ``options`` must have
    as many options as ``q`` has option columns (``A + K == q.shape[1]``), ``availability``
    is bool[S, A + K] and ``learn`` a boolean gate (no change when False). The table keeps
    its dtype (a float32 table learning from float64 rewards under x64 stays float32).
    """
    num_actions = q.shape[1] - options.num_options
    next_row = q[next_state]
    best_next = jnp.max(jnp.where(availability[next_state], next_row, -jnp.inf))
    target = smdp_target(reward, 1, discount, best_next, next_terminal)
    old = q[state, action]
    q_new = q.at[state, action].set(
        jnp.where(learn, old + learning_rate * (target - old), old).astype(q.dtype)
    )
    if options.num_options == 0:
        return q_new
    beta = options.termination[:, next_state]
    continuation = (1.0 - beta) * next_row[num_actions:] + beta * best_next
    option_targets = reward + jnp.where(next_terminal, 0.0, discount * continuation)
    consistent = (options.policy[:, state] == action) & (
        options.initiation[:, state] | (options.termination[:, state] < 1.0)
    )
    old_options = q[state, num_actions:]
    new_options = jnp.where(
        consistent & learn,
        old_options + learning_rate * (option_targets - old_options),
        old_options,
    )
    return q_new.at[state, num_actions:].set(new_options.astype(q.dtype))


def availability_table(options: Options, num_actions: int) -> jax.Array:
    """bool[S, A + K]: primitives are always available, option k where ``initiation[k, s]``."""
    primitives = jnp.ones((options.num_states, num_actions), bool)
    return jnp.concatenate([primitives, options.initiation.T], axis=1)


def _choose(u_explore, u_choice, q_row, available, epsilon):
    """epsilon-greedy from pre-drawn uniforms: u_explore scalar, u_choice float[A + K]."""
    masked = jnp.where(available, q_row, -jnp.inf)
    best = available & (masked >= jnp.max(masked))
    greedy = jnp.argmax(jnp.where(best, u_choice, -1.0))  # uniform among the maxima
    random = jnp.argmax(jnp.where(available, u_choice, -1.0))  # uniform among available
    return jnp.where(u_explore < epsilon, random, greedy).astype(jnp.int32)


def epsilon_greedy(
    key: jax.Array, q_row: jax.Array, available: jax.Array, epsilon: ArrayLike
) -> jax.Array:
    """A random available decision w.p. epsilon, else a greedy one (ties broken at random).

    key: a JAX PRNG key; ``q_row`` float[D] and ``available`` bool[D] over the D decisions.
    """
    u = jax.random.uniform(key, (q_row.shape[0] + 1,))
    return _choose(u[0], u[1:], q_row, available, epsilon)


def _pad_library(options: Options) -> Options:
    # A never-available dummy keeps gathers valid when the library is empty.
    if options.num_options:
        return options
    s = options.num_states
    return Options(
        jnp.zeros((1, s), bool),
        jnp.zeros((1, s), jnp.int32),
        jnp.ones((1, s), options.termination.dtype),
    )


def _empty_like(library: Options) -> Options:
    return Options(*(a[:0] for a in library))


def initial_q(mdp: TabularMDP, num_options: int, q_init: float) -> jax.Array:
    """float[S, A + K] in the dtype of ``mdp.rewards`` (float32 unless the MDP was made
    float64 under x64): ``q_init`` everywhere except terminal states (0)."""
    q = jnp.full((mdp.num_states, mdp.num_actions + num_options), q_init, mdp.rewards.dtype)
    return jnp.where(mdp.terminal[:, None], 0.0, q)


class _Agent(NamedTuple):
    """Where the agent is inside an episode (the loop carry of `_advance`)."""

    q: jax.Array
    state: jax.Array
    t: jax.Array  # primitive steps so far in the episode
    ret: jax.Array  # undiscounted return so far
    running: jax.Array  # a multi-step option is in progress
    decision: jax.Array
    origin: jax.Array  # state where the running decision started
    reward_sum: jax.Array  # discounted reward since origin
    duration: jax.Array
    num_decisions: jax.Array


class _Transition(NamedTuple):
    state: jax.Array
    action: jax.Array
    reward: jax.Array
    decision: jax.Array
    episode_over: jax.Array
    next_state: jax.Array


def _start(q, state, reward_dtype):
    """An agent at the start of an episode; its return and reward sum are ``reward_dtype``
    (the MDP's rewards'), the dtype `_advance` accumulates them in."""
    i0, f0 = jnp.int32(0), jnp.zeros((), reward_dtype)
    return _Agent(q, state, i0, f0, jnp.bool_(False), i0, state, f0, i0, i0)


def _advance(
    uniforms,
    agent: _Agent,
    mdp: TabularMDP,
    library: Options,
    availability,
    config: LearnerConfig,
    epsilon,
    learn,
):
    """One primitive step: choose (unless an option runs), act, update Q when a decision ends.

    ``uniforms``: float[4 + A + K] drawn for this step; ``availability``: bool[S, A + K].
    ``learn``: False (static) for no updates, or a boolean array that gates the update
    (False once training is over).
    """
    num_actions = mdp.num_actions
    chosen = _choose(
        uniforms[0], uniforms[4:], agent.q[agent.state], availability[agent.state], epsilon
    )
    running = agent.running
    decision = jnp.where(running, agent.decision, chosen)
    origin = jnp.where(running, agent.origin, agent.state)
    reward_sum = jnp.where(running, agent.reward_sum, 0.0)
    duration = jnp.where(running, agent.duration, 0)
    is_option = decision >= num_actions
    option = jnp.clip(decision - num_actions, 0, library.num_options - 1)
    action = jnp.where(is_option, library.policy[option, agent.state], decision)

    if mdp.next_states.shape[2] == 1:
        branch = 0
    else:
        cdf = jnp.cumsum(mdp.next_probs[agent.state, action])
        branch = jnp.minimum(jnp.searchsorted(cdf, uniforms[1] * cdf[-1]), cdf.shape[0] - 1)
    next_state = mdp.next_states[agent.state, action, branch]
    reward = mdp.rewards[agent.state, action, branch]
    # gamma^duration in the rewards' dtype: a Python float to an int32 power would be the
    # default float (float64 under x64) and turn the float32 carry into a float64 one.
    discount = jnp.asarray(config.discount, reward.dtype)
    reward_sum = reward_sum + discount**duration * reward
    duration = duration + 1
    t = agent.t + 1
    terminal = mdp.terminal[next_state]
    episode_over = terminal | (t >= mdp.max_steps)
    ends = (
        ~is_option
        | episode_over
        | (uniforms[2] < library.termination[option, next_state])
        | (duration >= config.max_option_steps)
    )
    q = agent.q
    if learn is not False and config.learner == "intra-option":
        real_library = library if q.shape[1] > num_actions else _empty_like(library)
        q = intra_option_update(
            q,
            agent.state,
            action,
            reward,
            next_state,
            terminal,
            real_library,
            availability,
            config.discount,
            config.learning_rate,
            learn,
        )
    elif learn is not False:
        next_value = jnp.max(jnp.where(availability[next_state], q[next_state], -jnp.inf))
        target = smdp_target(reward_sum, duration, config.discount, next_value, terminal)
        old = q[origin, decision]
        q = q.at[origin, decision].set(  # the table's dtype, whatever the rewards'
            jnp.where(ends & learn, old + config.learning_rate * (target - old), old).astype(
                q.dtype
            )
        )
    agent = _Agent(
        q,
        next_state,
        t,
        agent.ret + reward,
        ~ends,
        decision,
        origin,
        reward_sum,
        duration,
        agent.num_decisions + jnp.where(running, 0, 1),
    )
    return agent, _Transition(agent.state, action, reward, decision, episode_over, next_state)


_BLOCK = 256  # primitive steps per PRNG call in `train`


def _sample_start(u, start_cdf):
    return jnp.minimum(jnp.searchsorted(start_cdf, u * start_cdf[-1]), start_cdf.shape[0] - 1)


@partial(jax.jit, static_argnames=("config",))
def train(
    key: jax.Array,
    mdp: TabularMDP,
    options: Options,
    config: LearnerConfig,
    q_start: jax.Array | None = None,
) -> LearningCurves:
    """Learn for ``config.episodes`` episodes from one key (a JAX PRNG key).

    A single loop over primitive steps that starts the next episode as soon as one ends, so
    that under ``vmap`` over seeds no seed waits for another's episode to finish. Random
    numbers are drawn for blocks of ``_BLOCK`` steps at once: on the CPU one PRNG call per
    step cost more than the step itself. Steps past the last episode change nothing.
    ``q_start`` (float[S, A + K]) overrides the constant ``config.q_init``.
    """
    num_decisions = mdp.num_actions + options.num_options
    library = _pad_library(options)
    availability = availability_table(options, mdp.num_actions)
    q0 = initial_q(mdp, options.num_options, config.q_init) if q_start is None else q_start
    start_cdf = jnp.cumsum(mdp.start_probs)
    episodes = config.episodes
    # Uniforms in the dtype of the probabilities they sample (float32 for every MDP made by
    # `TabularMDP.create`, also under x64, where the default float would be float64).
    uniform_dtype = mdp.next_probs.dtype
    reward_dtype = mdp.rewards.dtype
    key, key_first = jax.random.split(key)
    first = _sample_start(jax.random.uniform(key_first, dtype=uniform_dtype), start_cdf).astype(
        jnp.int32
    )
    records = (
        jnp.zeros(episodes, jnp.int32),
        jnp.zeros(episodes, reward_dtype),
        jnp.zeros(episodes, jnp.int32),
    )

    def step(uniforms, carry):
        agent, episode, (steps, returns, decisions) = carry
        agent, transition = _advance(
            uniforms, agent, mdp, library, availability, config, config.epsilon, episode < episodes
        )
        over = transition.episode_over
        index = jnp.where(over, episode, episodes)  # out of range: the write is dropped
        steps = steps.at[index].set(agent.t, mode="drop")
        returns = returns.at[index].set(agent.ret, mode="drop")
        decisions = decisions.at[index].set(agent.num_decisions, mode="drop")
        restart = _start(
            agent.q, _sample_start(uniforms[3], start_cdf).astype(jnp.int32), reward_dtype
        )
        agent = jax.tree.map(lambda a, b: jnp.where(over, a, b), restart, agent)
        return agent, episode + over.astype(jnp.int32), (steps, returns, decisions)

    def body(carry):
        key, *rest = carry
        key, key_block = jax.random.split(key)
        block = jax.random.uniform(key_block, (_BLOCK, 4 + num_decisions), uniform_dtype)
        rest = jax.lax.fori_loop(0, _BLOCK, lambda i, c: step(block[i], c), tuple(rest))
        return (key, *rest)

    def cond(carry):
        return carry[2] < episodes

    carry = (key, _start(q0, first, reward_dtype), jnp.int32(0), records)
    _, agent, _, (steps, returns, decisions) = jax.lax.while_loop(cond, body, carry)
    return LearningCurves(agent.q, steps, returns, decisions)


def train_seeds(
    seeds: Iterable[int],
    mdp: TabularMDP,
    options: Options | None,
    config: LearnerConfig,
    q_start: jax.Array | None = None,
) -> LearningCurves:
    """`train` for several integer seeds in one vmapped call; outputs get a leading seed axis."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise InputError("need at least one seed")
    options = (
        no_options(mdp.num_states)
        if options is None
        else check_options(options, mdp.num_states, mdp.num_actions)
    )
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))
    return jax.vmap(train, in_axes=(0, None, None, None, None))(keys, mdp, options, config, q_start)


@partial(jax.jit, static_argnames=("num_episodes", "config"))
def _rollouts(key, mdp, options, q_values, num_episodes, config, epsilon):
    num_decisions = q_values.shape[1]
    library = _pad_library(options)
    availability = availability_table(options, mdp.num_actions)
    start_cdf = jnp.cumsum(mdp.start_probs)
    max_steps = mdp.max_steps
    uniform_dtype = mdp.next_probs.dtype  # as in `train`

    def one(key_episode):
        key_episode, key_first = jax.random.split(key_episode)
        first = _sample_start(jax.random.uniform(key_first, dtype=uniform_dtype), start_cdf).astype(
            jnp.int32
        )
        zeros_i = jnp.zeros(max_steps, jnp.int32)
        # rewards are stored float32, the dtype of `Trajectories.rewards`, whatever the MDP's
        record = (zeros_i, zeros_i, jnp.zeros(max_steps, jnp.float32), zeros_i)

        def body(carry):
            key, agent, over, (rs, ra, rr, rd) = carry
            key, key_step = jax.random.split(key)
            uniforms = jax.random.uniform(key_step, (4 + num_decisions,), uniform_dtype)
            t = agent.t
            state = agent.state
            agent, step = _advance(
                uniforms, agent, mdp, library, availability, config, epsilon, False
            )
            record = (
                rs.at[t].set(state),
                ra.at[t].set(step.action),
                rr.at[t].set(step.reward.astype(rr.dtype)),
                rd.at[t].set(step.decision),
            )
            return key, agent, step.episode_over, record

        def cond(carry):
            return ~carry[2]

        over0 = mdp.terminal[first]
        _, agent, _, record = jax.lax.while_loop(
            cond, body, (key_episode, _start(q_values, first, mdp.rewards.dtype), over0, record)
        )
        return agent.t, agent.state, record

    steps, last, (s, a, r, d) = jax.vmap(one)(jax.random.split(key, num_episodes))
    valid = jnp.arange(max_steps)[None, :] < steps[:, None]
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


def rollout(
    key: jax.Array,
    mdp: TabularMDP,
    q_values: ArrayLike,
    num_episodes: int,
    options: Options | None = None,
    epsilon: float = 0.0,
    config: LearnerConfig | None = None,
) -> Trajectories:
    """Episodes of the (epsilon-)greedy policy of ``q_values`` over primitives and options.

    The trajectories hold the primitive actions taken, also inside options, with the
    decision behind each in ``decisions``. Ties between equal Q-values are broken at random.
    key: a JAX PRNG key; ``q_values`` float[S, A + K].
    """
    if int(num_episodes) < 1:
        raise InputError(f"num_episodes must be positive, got {num_episodes}")
    options = (
        no_options(mdp.num_states)
        if options is None
        else check_options(options, mdp.num_states, mdp.num_actions)
    )
    q_values = jnp.asarray(q_values)
    # float32, or float64 for a float64 table under x64 (not rounded to float32 first)
    q_values = q_values.astype(jnp.promote_types(q_values.dtype, jnp.float32))
    expected = (mdp.num_states, mdp.num_actions + options.num_options)
    if q_values.shape != expected:
        raise InputError(f"q_values must have shape {expected}, got {q_values.shape}")
    config = config or LearnerConfig()
    epsilon = jnp.asarray(epsilon, mdp.next_probs.dtype)  # the uniforms' dtype (`_rollouts`)
    return _rollouts(key, mdp, options, q_values, int(num_episodes), config, epsilon)
