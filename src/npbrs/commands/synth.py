"""``npbrs synth``: synthetic demonstrations from K expert skills, with their segmentation."""

from __future__ import annotations

import argparse

import jax
import numpy as np

from npbrs.bphmm.synthetic import goal_rewards, synthetic_demonstrations
from npbrs.commands.arguments import (
    add_env_arguments,
    count,
    env_from_args,
    number,
    probability,
    seed,
    with_bounds,
)
from npbrs.demos import Demonstrations, save_demonstrations
from npbrs.envs import free_running_mdp, make_domain
from npbrs.errors import InputError
from npbrs.limits import MAX_LENGTH, MAX_SKILLS, MAX_TOTAL_STEPS, MAX_TRAJECTORIES

HELP = "write synthetic demonstrations of K skills with the true segmentation (JSON or .npz)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    skills, trajectories, length = (
        count(1, MAX_SKILLS),
        count(1, MAX_TRAJECTORIES),
        count(1, MAX_LENGTH),
    )
    switch, reward, first = probability(), number(-1000.0, 1000.0), seed()
    add_env_arguments(parser, what="the environment the skills act in")
    parser.add_argument(
        "--skills",
        type=skills,
        default=3,
        help=with_bounds("number of expert skills K, at most the states", skills),
    )
    parser.add_argument(
        "--trajectories",
        type=trajectories,
        default=16,
        help=with_bounds("number of trajectories N", trajectories),
    )
    parser.add_argument(
        "--length",
        type=length,
        default=128,
        help=with_bounds(f"actions per trajectory T (N x T at most {MAX_TOTAL_STEPS:,})", length),
    )
    parser.add_argument(
        "--switch-prob",
        type=switch,
        default=0.02,
        help=with_bounds("probability per step of switching to another skill", switch),
    )
    parser.add_argument(
        "--reward",
        type=reward,
        default=5.0,
        help=with_bounds("reward of each skill's goal state", reward),
    )
    parser.add_argument("--out", required=True, help="output file (.json or .npz)")
    parser.add_argument("--seed", type=first, default=0, help=with_bounds("seed", first))


def run(args: argparse.Namespace) -> int:
    if not str(args.out).endswith((".json", ".npz")):
        raise InputError(f"--out must end in .json or .npz, got {args.out!r}")
    env, params = env_from_args(args)
    domain = make_domain(env, **params)
    if args.skills > domain.num_states:
        raise InputError(f"--skills cannot exceed the {domain.num_states} states of {env}")
    rng = np.random.default_rng(args.seed)
    goals = rng.choice(domain.num_states, size=args.skills, replace=False)
    rewards = goal_rewards(domain.num_states, goals, args.reward)
    synthetic = synthetic_demonstrations(
        jax.random.key(args.seed),
        free_running_mdp(domain),
        rewards,
        args.trajectories,
        args.length,
        args.switch_prob,
    )
    demos = Demonstrations(
        env, dict(domain.params), synthetic.trajectories, np.asarray(synthetic.true_modes)
    )
    save_demonstrations(args.out, demos)
    cells = ", ".join(str(domain.decode(g)) for g in goals)
    print(
        f"wrote {args.trajectories} trajectories x {args.length} steps of {args.skills} skills "
        f"(goal states {cells}) to {args.out}"
    )
    return 0
