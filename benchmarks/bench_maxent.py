"""Benchmark: npbrs's batched causal MaxEnt IRL against the ``irl-maxent`` package.

Part 1, side by side on one problem: grid-world, goal (11, 11) (terminal), a uniformly
random non-goal start per episode, demonstrations of the optimal policy (value iteration,
ties broken at random), one-hot state features. Every fit uses the seed's settings:

- causal MaxEnt, soft-VI discount 0.9, inverse temperature 1;
- plain gradient ascent from w = 0 with lr_k = 0.2 / (1 + k) (irl-maxent's
  ``Sga(linear_decay(lr0=0.2))``; ``MaxEntConfig(learning_rate=0.2, decay_rate=1)``);
- the same stopping rule, irl-maxent's: stop when a step changes no weight by more than
  delta = 0.01 (``stop_rule="step"``), and the same inner tolerance for the soft-VI and
  visitation loops (irl-maxent's default 1e-5);
- the same demonstrations, converted to irl-maxent's ``Trajectory`` objects, and its dense
  transition table ``p[s, s', a]`` built from our domain's arrays.

Rows: irl-maxent's ``irl_causal``; npbrs with ``gradient="feature-matching"``, the same
algorithm (Ziebart's gradient: demonstrated minus undiscounted expected feature counts from
the demonstrations' start states); npbrs with its default ``gradient="exact"`` (the
gradient of the discounted likelihood, a different estimator). irl-maxent earns a state's
reward *in* the state (and lets its soft VI continue from terminal states), npbrs on
arrival with terminal states absorbing, so the rewards differ in level. Each recovered
reward is solved by value iteration (gamma 0.9) and scored by policy agreement with the
true optimal policy (`npbrs.experiments.reward_recovery.policy_agreement`). npbrs is timed
after a warm-up call (jit compile reported separately); every fit is timed ``--repeats``
times, in interleaved rounds, and the best run is kept (the machine may be shared).

Part 2: one batched soft-VI + log-likelihood + gradient evaluation for ``--batch`` (16)
rewards on code-game-world (880 states, 8 actions, one-hot features over all states), the
call NPBRS makes for every skill in each MCMC sweep; batch-last (the library's layout)
against ``jax.vmap`` of the one-reward function.

irl-maxent is not a dependency of npbrs: ``pip install irl-maxent`` (0.1.0) first. Its
0.1.0 release still uses ``np.float``, which NumPy 1.24 removed; the script restores that
alias to the builtin ``float`` in this process only. Run::

    python benchmarks/bench_maxent.py --demonstrations 500 --repeats 5

(500 demonstrations, the issue's setting, is the default.) From w = 0 the feature-matching
fit's first occupancy is the expensive part on both sides: irl-maxent's soft policy drifts
slowly to the goal (hundreds of expected steps per demonstration), npbrs's avoids it
(terminal states are worth 0 on arrival), so its undiscounted occupancy loop runs to its
cap of ``max_iterations`` sweeps; see ``blocked_sweeps`` in `npbrs.rl._linear_solve`.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.envs import (
    StateSet,
    Task,
    curriculum_task,
    make_code_game_world,
    make_grid_world,
    make_mdp,
)
from npbrs.experiments.reward_recovery import policy_agreement, state_reward_mdp
from npbrs.irl import (
    MaxEntConfig,
    dense_transitions,
    log_likelihood_and_gradient,
    maxent_irl,
    state_action_counts,
)
from npbrs.rl import SoftVIConfig, rollout, value_iteration


def import_irl_maxent():
    try:
        from irl_maxent import maxent, optimizer, trajectory
    except ImportError:
        sys.exit("this benchmark compares against irl-maxent: run `pip install irl-maxent` first")
    if not hasattr(np, "float"):
        np.float = float  # irl-maxent 0.1.0 uses the alias NumPy 1.24 removed
    return maxent, optimizer, trajectory


def best_of(repeats: int, function):
    """(best wall seconds, last result) over ``repeats`` calls."""
    best, result = np.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def compare_with_irl_maxent(args) -> None:
    maxent, optimizer, trajectory = import_irl_maxent()
    domain = make_grid_world()
    mdp = make_mdp(domain, Task("goal", StateSet(None), StateSet((11, 11))))
    goal = domain.encode((11, 11))
    true_rewards = np.zeros(domain.num_states)
    true_rewards[goal] = 1.0
    true_mdp = state_reward_mdp(mdp, true_rewards)
    true_plan = value_iteration(true_mdp, args.discount, tolerance=1e-12)
    demos = rollout(jax.random.key(args.seed), true_mdp, true_plan.q_values, args.demonstrations)

    # irl-maxent's inputs from the same arrays and demonstrations.
    p_transition = np.transpose(dense_transitions(mdp), (1, 2, 0))  # [s, s', a]
    features = np.eye(domain.num_states)
    theirs_trajectories = [
        trajectory.Trajectory([(int(s[t]), int(a[t]), int(s[t + 1])) for t in range(len(a))])
        for s, a in ((d["states"], d["actions"]) for d in demos.to_lists())
    ]

    def fit_theirs():
        optim = optimizer.Sga(lr=optimizer.linear_decay(lr0=args.learning_rate))
        return maxent.irl_causal(
            p_transition, features, [goal], theirs_trajectories, optim,
            optimizer.Constant(0.0), args.discount, eps=args.delta,
            eps_svf=args.inner_tolerance, eps_lap=args.inner_tolerance,
        )  # fmt: skip

    def agreement(rewards):
        plan = value_iteration(state_reward_mdp(mdp, rewards), args.discount, tolerance=1e-12)
        return policy_agreement(plan.policy, true_plan.q_values, mdp.terminal)

    fits = {"irl-maxent irl_causal": fit_theirs}
    first_calls = {}
    for gradient in ("feature-matching", "exact"):
        config = MaxEntConfig(
            soft_vi=SoftVIConfig(discount=args.discount, inverse_temperature=1.0,
                                 tolerance=args.inner_tolerance),
            learning_rate=args.learning_rate, decay_rate=1.0, tolerance=args.delta,
            stop_rule="step", gradient=gradient,
        )  # fmt: skip

        def fit_ours(config=config):
            return jax.block_until_ready(maxent_irl(mdp, domain.features, demos, config))

        name = "npbrs gradient=" + gradient
        start = time.perf_counter()
        fit_ours()  # jit warm-up, reported separately
        first_calls[name] = time.perf_counter() - start
        fits[name] = fit_ours
    # Rounds of one fit per row, interleaved so that a busy spell on a shared machine hits
    # every row alike; each row keeps its best round.
    seconds = dict.fromkeys(fits, np.inf)
    results = {}
    for _ in range(args.repeats):
        for name, fit in fits.items():
            wall, results[name] = best_of(1, fit)
            seconds[name] = min(seconds[name], wall)
    theirs = seconds["irl-maxent irl_causal"]
    print(
        f"grid-world, goal (11, 11), {args.demonstrations} demonstrations, discount "
        f"{args.discount}, lr {args.learning_rate}/(1+k), stop when max |step| < {args.delta}, "
        f"inner tolerance {args.inner_tolerance:g}, best of {args.repeats}"
    )
    for name, result in results.items():
        rewards = np.asarray(result if name.startswith("irl-maxent") else result.rewards)
        line = (
            f"  {name:34s} {seconds[name]:8.3f} s   policy agreement "
            f"{agreement(rewards):.3f}   argmax reward at "
            f"{domain.decode(int(np.argmax(rewards)))}"
        )
        if name in first_calls:
            line += (
                f"   {theirs / seconds[name]:.1f}x faster ({int(result.iterations)} steps; "
                f"first call with jit compile {first_calls[name]:.2f} s)"
            )
        print(line)


def batched_evaluation(args) -> None:
    domain = make_code_game_world()
    mdp = make_mdp(domain, curriculum_task(8))
    plan = value_iteration(mdp, 0.9)
    demos = rollout(jax.random.key(args.seed), mdp, plan.q_values, 50)
    counts, _ = state_action_counts(mdp, demos)
    counts = jnp.repeat(counts, args.batch, axis=2)  # one column per reward
    features = jnp.asarray(domain.features)
    weights = 0.1 * jax.random.normal(
        jax.random.key(args.seed + 1), (args.batch, domain.num_features)
    )
    config = SoftVIConfig(discount=0.9, inverse_temperature=1.0)

    def batch_last():
        return jax.block_until_ready(
            log_likelihood_and_gradient(mdp, features, weights, counts, config)
        )

    @jax.jit
    def vmapped(weights, counts):
        def one(w, c):  # one reward: float[d] weights, float[S, A] counts
            return log_likelihood_and_gradient(mdp, features, w, c, config)

        return jax.vmap(one, in_axes=(0, 2))(weights, counts)

    def with_vmap():
        return jax.block_until_ready(vmapped(weights, counts))

    batch_last()
    with_vmap()
    last_seconds = vmap_seconds = np.inf
    for _ in range(args.repeats):  # interleaved rounds, as in part 1
        wall, (ll_last, grad_last) = best_of(1, batch_last)
        last_seconds = min(last_seconds, wall)
        wall, (ll_vmap, grad_vmap) = best_of(1, with_vmap)
        vmap_seconds = min(vmap_seconds, wall)
    print(
        f"  (largest difference between the two: log-likelihood "
        f"{float(np.max(np.abs(ll_last - ll_vmap))):.2e}, gradient "
        f"{float(np.max(np.abs(grad_last - grad_vmap))):.2e} of "
        f"{float(np.max(np.abs(grad_last))):.2e})"
    )
    print(
        f"code-game-world ({domain.num_states} states, {domain.num_actions} actions, "
        f"{domain.num_features} features): soft VI + log-likelihood + gradient, "
        f"{args.batch} rewards"
    )
    print(
        f"  batch-last  {last_seconds * 1e3:8.2f} ms per call, "
        f"{last_seconds / args.batch * 1e3:.2f} ms per reward"
    )
    print(
        f"  jax.vmap    {vmap_seconds * 1e3:8.2f} ms per call, "
        f"{vmap_seconds / args.batch * 1e3:.2f} ms per reward"
    )
    print(f"  batch-last is {vmap_seconds / last_seconds:.2f} x faster than vmap")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demonstrations", type=int, default=500)
    parser.add_argument("--discount", type=float, default=0.9)
    parser.add_argument("--learning-rate", type=float, default=0.2)
    parser.add_argument("--delta", type=float, default=0.01)
    parser.add_argument(
        "--inner-tolerance", type=float, default=1e-5,
        help="tolerance of the soft-VI and visitation loops (irl-maxent's default 1e-5; npbrs "
        "applies it relative to max(1, max |x|))",
    )  # fmt: skip
    parser.add_argument("--batch", type=int, default=16, help="rewards in part 2")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--skip-comparison", action="store_true", help="only part 2 (no irl-maxent needed)"
    )
    args = parser.parse_args(argv)
    if min(args.demonstrations, args.batch, args.repeats) < 1:
        parser.error("--demonstrations, --batch and --repeats must be positive")
    if not args.skip_comparison:
        compare_with_irl_maxent(args)
    batched_evaluation(args)


if __name__ == "__main__":
    main()
