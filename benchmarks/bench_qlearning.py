"""Benchmark: the vectorised JAX Q-learner against a Python Q-learning loop over the gym env.

Both run epsilon-greedy tabular Q-learning on the same task (four-rooms, a random start,
the goal the right hallway (7, 9) by default) with the same hyperparameters (gamma 0.9,
alpha 0.125, epsilon 0.1, Q initialised to 0, ties between greedy actions broken at random)
and the same integer seeds, in one run:

- ``jax``: `npbrs.rl.train_seeds` over all seeds in one jitted, vmapped call, on the
  `TabularMDP` of the gym env (``env.unwrapped.mdp``, so both learners see the same
  arrays). The jit is warmed up first; the compile time is reported separately.
- ``python``: what a user would otherwise write: a loop over seeds and episodes that steps
  ``gymnasium.make("npbrs/FourRooms-v0", ...)`` and updates a NumPy Q table. The same loop
  over ``env.unwrapped`` (no Gymnasium wrappers) is timed too, as the stronger baseline.

Throughput counts primitive environment steps actually taken (the sum of episode
lengths); the iterations in which a vmapped seed idles while it waits for the others are
not counted. Each learner is timed ``--repeats`` times and the best run is reported (the
one least disturbed by other processes on a shared machine). Run::

    python benchmarks/bench_qlearning.py --seeds 10 --episodes 100
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium
import jax
import numpy as np

import npbrs.envs.gym  # noqa: F401  (registers the npbrs/... ids)
from npbrs.rl import LearnerConfig, train_seeds

GOALS = {"right-hallway": (7, 9), "bottom-right": (11, 11)}


def python_q_learning(env, seed: int, config: LearnerConfig) -> tuple[np.ndarray, np.ndarray]:
    """epsilon-greedy tabular Q-learning stepping a Gymnasium env; returns (Q, lengths).

    The same algorithm as `npbrs.rl.train`: a random action w.p. epsilon, else a greedy one
    with ties broken at random; Q(s, a) += alpha [r + gamma max Q(s', .) - Q(s, a)], the
    bootstrap dropped on termination and kept on truncation. Randomness: the env's own
    generator (seeded on the first reset) and a NumPy generator seeded with ``seed``.
    """
    num_states, num_actions = env.observation_space.n, env.action_space.n
    rng = np.random.default_rng(seed)
    q = np.full((num_states, num_actions), config.q_init, dtype=np.float64)
    lengths = np.zeros(config.episodes, dtype=np.int64)
    discount, learning_rate, epsilon = config.discount, config.learning_rate, config.epsilon
    for episode in range(config.episodes):
        obs, _ = env.reset(seed=seed if episode == 0 else None)
        steps = 0
        while True:
            if rng.random() < epsilon:
                action = int(rng.integers(num_actions))
            else:
                row = q[obs]
                best = np.flatnonzero(row == row.max())
                action = int(best[0] if best.size == 1 else best[rng.integers(best.size)])
            next_obs, reward, terminated, truncated, _ = env.step(action)
            target = reward if terminated else reward + discount * q[next_obs].max()
            q[obs, action] += learning_rate * (target - q[obs, action])
            obs = next_obs
            steps += 1
            if terminated or truncated:
                break
        lengths[episode] = steps
    return q, lengths


def time_python(env, seeds, config, repeats: int) -> tuple[list[float], np.ndarray]:
    """(times of ``repeats`` full runs over all seeds, lengths[seeds, episodes])."""
    times, lengths = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        run = np.stack([python_q_learning(env, seed, config)[1] for seed in seeds])
        times.append(time.perf_counter() - start)
        if lengths is not None and not np.array_equal(run, lengths):
            raise RuntimeError("the Python learner is not deterministic for fixed seeds")
        lengths = run
    return times, lengths


def time_jax(seeds, mdp, config, repeats: int) -> tuple[float, list[float], np.ndarray]:
    """(first call incl. compile, ``repeats`` warm times, steps[seeds, episodes])."""
    start = time.perf_counter()
    steps = np.asarray(jax.block_until_ready(train_seeds(seeds, mdp, None, config)).steps)
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        curves = jax.block_until_ready(train_seeds(seeds, mdp, None, config))
        times.append(time.perf_counter() - start)
        if not np.array_equal(np.asarray(curves.steps), steps):
            raise RuntimeError("the JAX learner is not deterministic for fixed seeds")
    return first, times, steps


def describe(name: str, seconds: float, lengths: np.ndarray) -> float:
    steps = int(lengths.sum())
    rate = steps / seconds
    print(
        f"{name:<28} {steps:>10,d} steps  {seconds:8.3f} s  {rate:>12,.0f} steps/s   "
        f"mean length: first 10 ep {lengths[:, :10].mean():7.1f}, "
        f"last 10 ep {lengths[:, -10:].mean():6.1f}"
    )
    return rate


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10, help="number of seeds (0, 1, ...)")
    parser.add_argument("--first-seed", type=int, default=0, help="first seed")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per seed")
    parser.add_argument(
        "--goal",
        choices=sorted(GOALS),
        default="right-hallway",
        help="goal cell of the four-rooms task",
    )
    parser.add_argument("--max-steps", type=int, default=1000, help="episode cap")
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="timed runs of each learner (JAX after its warm-up); the best is reported",
    )
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.episodes < 1 or args.repeats < 1 or args.max_steps < 1:
        parser.error("--seeds, --episodes, --repeats and --max-steps must be positive")

    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    config = LearnerConfig(
        discount=0.9, learning_rate=0.125, epsilon=0.1, episodes=args.episodes, q_init=0.0
    )
    kwargs = {"goal": GOALS[args.goal], "max_steps": args.max_steps}
    env = gymnasium.make("npbrs/FourRooms-v0", **kwargs)
    mdp = env.unwrapped.mdp
    print(
        f"four-rooms, goal {args.goal} {GOALS[args.goal]}, random start, "
        f"{len(seeds)} seeds x {args.episodes} episodes, max_steps {args.max_steps}; "
        f"gamma {config.discount}, alpha {config.learning_rate}, epsilon {config.epsilon}, "
        f"q_init {config.q_init}; jax {jax.__version__} on {jax.devices()[0].platform}"
    )

    # Best of `repeats` for every learner: on a shared machine the minimum is the time least
    # disturbed by other processes, and it treats all three alike.
    first, jax_times, jax_lengths = time_jax(seeds, mdp, config, args.repeats)
    python_times, python_lengths = time_python(env, seeds, config, args.repeats)
    raw_times, raw_lengths = time_python(env.unwrapped, seeds, config, args.repeats)
    jax_seconds, python_seconds, raw_seconds = min(jax_times), min(python_times), min(raw_times)

    jax_rate = describe(f"jax train_seeds ({len(seeds)} seeds)", jax_seconds, jax_lengths)
    python_rate = describe("python loop, gymnasium.make", python_seconds, python_lengths)
    raw_rate = describe("python loop, env.unwrapped", raw_seconds, raw_lengths)
    print(
        f"jax first call (trace + compile + run) {first:.3f} s; "
        f"compile ~ {first - jax_seconds:.3f} s (first call minus a warm call)"
    )
    for name, times in (
        ("jax", jax_times),
        ("python, make", python_times),
        ("python, unwrapped", raw_times),
    ):
        print(
            f"  {name} timed runs: "
            + ", ".join(f"{t:.3f}" for t in times)
            + f" s (median {statistics.median(times):.3f})"
        )
    per_seed = jax_lengths.sum(axis=1)
    print(
        f"jax steps per seed {per_seed.min():,d}-{per_seed.max():,d} (a vmapped loop runs "
        "until the slowest seed is done; only steps taken are counted)"
    )
    ratio, raw_ratio = jax_rate / python_rate, jax_rate / raw_rate
    print(
        f"ratio jax / python loop: {ratio:.1f}x (gymnasium.make), {raw_ratio:.1f}x (env.unwrapped)"
    )
    goal = 10.0
    verdict = "met" if min(ratio, raw_ratio) >= goal else "NOT met"
    print(f"acceptance (>= {goal:.0f}x against the faster baseline): {verdict}")
    return {
        "jax_steps_per_second": jax_rate,
        "python_steps_per_second": python_rate,
        "python_unwrapped_steps_per_second": raw_rate,
        "ratio": ratio,
        "ratio_unwrapped": raw_ratio,
        "compile_seconds": first - jax_seconds,
    }


if __name__ == "__main__":
    main()
