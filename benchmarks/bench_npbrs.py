"""NPBRS sampler speed: sweeps per second and seconds until R-hat <= 1.05.

Two problems:
- ``paper``: the NPBRS paper's recovery protocol on four-rooms, 3 skills with distinct
  rewards, 16 trajectories of 128 steps, switch probability 0.02;
- ``curriculum``: curriculum scale on code-game-world, 1000 trajectories of about 60 steps.

For each, 4 chains run in blocks of ``--block`` sweeps (after ``--warmup``); after every
block R-hat of the log joint and of K+ is computed on all draws so far, until both are
<= 1.05 or ``--max-seconds`` pass. Compile time is reported separately. The reference
point is the NPBRS paper's 10 chains of 40 minutes each.

    python benchmarks/bench_npbrs.py --problem paper
"""

from __future__ import annotations

import argparse
import time

import arviz as az
import jax
import numpy as np
import numpyro

from npbrs.bphmm import NPBRSConfig, NPBRSKernel, initial_state, prepare_data
from npbrs.bphmm.synthetic import goal_rewards, synthetic_demonstrations
from npbrs.commands.synth import skill_mdp
from npbrs.envs import make_code_game_world, make_four_rooms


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
    mdp = skill_mdp(domain)
    rewards = goal_rewards(domain.num_states, goals, 5.0)
    demos = synthetic_demonstrations(jax.random.key(seed), mdp, rewards, n, t, 0.02)
    return domain, mdp, demos


def rhat(draws: np.ndarray) -> float:
    return float(az.rhat(az.convert_to_dataset(draws[None] if draws.ndim == 1 else draws))
                 .to_array().values.max())


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problem", choices=("paper", "curriculum"), default="paper")
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--block", type=int, default=50)
    parser.add_argument("--max-seconds", type=float, default=600.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    domain, mdp, demos = problem(args.problem, args.seed)
    config = NPBRSConfig()
    t0 = time.perf_counter()
    data = prepare_data(jax.random.key(1), demos.trajectories, mdp, domain.features, config)
    init = initial_state(jax.random.key(2), data, config)
    setup = time.perf_counter() - t0
    kernel = NPBRSKernel(data, config, init_state=init, record_latents=False)
    mcmc = numpyro.infer.MCMC(kernel, num_warmup=args.warmup, num_samples=args.block,
                              num_chains=args.chains, chain_method="sequential",
                              progress_bar=False)
    t1 = time.perf_counter()
    mcmc.run(jax.random.key(args.seed))
    first_block = time.perf_counter() - t1
    log_joint = [np.asarray(mcmc.get_samples(group_by_chain=True)["log_joint"])]
    num_skills = [np.asarray(mcmc.get_samples(group_by_chain=True)["num_skills"])]
    sampling, sweeps = 0.0, 0
    while True:
        lj, ks = np.concatenate(log_joint, 1), np.concatenate(num_skills, 1)
        r_lj, r_k = rhat(lj), rhat(ks.astype(float))
        elapsed = first_block + sampling
        print(f"{lj.shape[1]:5d} draws/chain  R-hat log joint {r_lj:.3f}  K+ {r_k:.3f}  "
              f"K+ mean {ks.mean():.2f}  {elapsed:7.1f} s")
        if (r_lj <= 1.05 and r_k <= 1.05) or elapsed > args.max_seconds:
            break
        mcmc.post_warmup_state = mcmc.last_state
        t2 = time.perf_counter()
        mcmc.run(mcmc.post_warmup_state.rng_key)
        jax.block_until_ready(mcmc.last_state)
        sampling += time.perf_counter() - t2
        sweeps += args.chains * args.block
        samples = mcmc.get_samples(group_by_chain=True)
        log_joint.append(np.asarray(samples["log_joint"]))
        num_skills.append(np.asarray(samples["num_skills"]))
    rate = sweeps / sampling if sampling else float("nan")
    converged = r_lj <= 1.05 and r_k <= 1.05
    print(f"problem {args.problem}: N={demos.trajectories.num_trajectories}, "
          f"T={demos.trajectories.max_length}, {args.chains} chains, jax {jax.__version__}")
    print(f"setup (birth pool + global skill fit, incl. compile) {setup:.1f} s; first block "
          f"(compile + {args.warmup + args.block} sweeps per chain) {first_block:.1f} s")
    print(f"sweeps per second after compilation: {rate:.1f} (all chains, sequential)")
    print(f"seconds to R-hat <= 1.05 on log joint and K+: "
          f"{first_block + sampling:.1f}" + ("" if converged else " (not reached)"))
    print("reference: the NPBRS paper ran 10 chains of 40 minutes (24,000 s of chain time)")


if __name__ == "__main__":
    main()
