"""NPBRS sampler speed: sweeps per second and seconds until R-hat <= 1.05.

Two problems:
- ``paper``: the NPBRS paper's recovery protocol on four-rooms, 3 skills with distinct
  rewards, 16 trajectories of 128 steps, switch probability 0.02;
- ``curriculum``: curriculum scale on code-game-world, 1000 trajectories of about 60 steps.

Part 1, speed: the same chains run ``--speed-sweeps`` sweeps vectorized (one ``jax.vmap``,
what `segment()` does) and sequentially (one chain after another, the baseline), after a
compiling call; chain-sweeps per second of each and their ratio.

Part 2, convergence: 4 vectorized chains run in blocks of ``--block`` sweeps after
``--warmup``; after every block R-hat of the log joint and of K+ is computed on all draws
so far, until both are <= 1.05 or ``--max-seconds`` pass. Compile time is reported
separately. The reference point is the NPBRS paper's 10 chains of 40 minutes each.

    python benchmarks/bench_npbrs.py --problem paper
"""

from __future__ import annotations

import argparse
import sys
import time

import arviz as az
import jax
import numpy as np

from npbrs.bphmm import NPBRSConfig, NPBRSKernel, initial_state, prepare_data
from npbrs.bphmm.chains import init_chains, run_chains
from npbrs.bphmm.synthetic import goal_rewards, synthetic_demonstrations
from npbrs.envs import free_running_mdp, make_code_game_world, make_four_rooms


def problem(name: str, seed: int):
    if name == "paper":
        domain = make_four_rooms()
        goals = [domain.encode(c) for c in ((1, 1), (11, 11), (1, 11))]
        n, t = 16, 128
    else:
        domain = make_code_game_world()
        goals = [domain.encode((1, 1, 0, 0, 0, 0, 0, 0, 0)),
                 domain.encode((11, 11, 0, 0, 0, 0, 1, 1, 1)),
                 domain.encode((1, 11, 0, 0, 0, 0, 0, 0, 0))]
        n, t = 1000, 60
    mdp = free_running_mdp(domain)
    rewards = goal_rewards(domain.num_states, goals, 5.0)
    demos = synthetic_demonstrations(jax.random.key(seed), mdp, rewards, n, t, 0.02)
    return domain, mdp, demos


def rhat(draws: np.ndarray) -> float:
    return float(az.rhat(az.convert_to_dataset(draws[None] if draws.ndim == 1 else draws))
                 .to_array().values.max())


def timed(function):
    start = time.perf_counter()
    out = function()
    jax.block_until_ready(out.states)
    return time.perf_counter() - start, out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problem", choices=("paper", "curriculum"), default="paper")
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--block", type=int, default=25)
    parser.add_argument("--speed-sweeps", type=int, default=50)
    parser.add_argument("--max-seconds", type=float, default=600.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # progress lines also when redirected

    domain, mdp, demos = problem(args.problem, args.seed)
    config = NPBRSConfig()
    t0 = time.perf_counter()
    data = prepare_data(jax.random.key(1), demos.trajectories, mdp, domain.features, config)
    init = initial_state(jax.random.key(2), data, config)
    setup = time.perf_counter() - t0
    kernel = NPBRSKernel(data, config, init_state=init, record_latents=False)
    start = init_chains(kernel, jax.random.key(args.seed), args.chains, args.warmup)
    print(f"problem {args.problem}: N={demos.trajectories.num_trajectories}, "
          f"T={demos.trajectories.max_length}, K_max={config.max_skills}, {args.chains} chains, "
          f"jax {jax.__version__}; setup (birth pool + global skill fit) {setup:.1f} s")

    # Part 1: vectorized against sequential chains, each timed after its compiling call.
    rates = {}
    for method in ("vectorized", "sequential"):
        def go(states, sweeps, method=method):
            return run_chains(kernel, states, sweeps, block_size=args.block, chain_method=method)

        compile_seconds, warm = timed(lambda go=go: go(start, 1))
        seconds, _ = timed(lambda go=go, warm=warm: go(warm.states, args.speed_sweeps))
        rates[method] = args.chains * args.speed_sweeps / seconds
        print(f"{method:10s}: compile {compile_seconds:6.1f} s, "
              f"{rates[method]:6.1f} chain-sweeps/s ({rates[method] / args.chains:5.1f} per chain)")
    print(f"vectorized / sequential: {rates['vectorized'] / rates['sequential']:.2f}x")

    # Part 2: seconds until R-hat <= 1.05 (vectorized, compiled already).
    elapsed, warm = timed(lambda: run_chains(kernel, start, args.warmup,
                                             block_size=args.block, keep_draws=False))
    states, log_joint, num_skills = warm.states, [], []
    while True:
        seconds, block = timed(lambda states=states: run_chains(kernel, states, args.block,
                                                                block_size=args.block))
        elapsed += seconds
        states = block.states
        log_joint.append(block.draws["log_joint"])
        num_skills.append(block.draws["num_skills"])
        lj, ks = np.concatenate(log_joint, 1), np.concatenate(num_skills, 1)
        r_lj, r_k = rhat(lj), rhat(ks.astype(float))
        print(f"{lj.shape[1]:5d} draws/chain  R-hat log joint {r_lj:.3f}  K+ {r_k:.3f}  "
              f"K+ mean {ks.mean():.2f}  {elapsed:7.1f} s after warmup start")
        if (r_lj <= 1.05 and r_k <= 1.05) or elapsed > args.max_seconds:
            break
    converged = r_lj <= 1.05 and r_k <= 1.05
    print(f"seconds to R-hat <= 1.05 on log joint and K+ ({args.warmup} warmup sweeps, "
          f"compilation excluded): {elapsed:.1f}" + ("" if converged else " (not reached)"))
    print("reference: the NPBRS paper ran 10 chains of 40 minutes (24,000 s of chain time)")


if __name__ == "__main__":
    main()
