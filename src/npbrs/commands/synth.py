"""``npbrs synth``: synthetic demonstrations from K expert skills, with their segmentation."""

from __future__ import annotations

import jax
import numpy as np

from npbrs.bphmm.synthetic import goal_rewards, synthetic_demonstrations
from npbrs.demos import Demonstrations, save_demonstrations
from npbrs.envs import DOMAINS, free_running_mdp, make_domain
from npbrs.errors import InputError

HELP = "write synthetic demonstrations of K skills with the true segmentation (JSON or .npz)"


def add_arguments(parser):
    parser.add_argument("--env", required=True, choices=list(DOMAINS))
    parser.add_argument("--skills", type=int, default=3, help="number of expert skills K")
    parser.add_argument("--trajectories", type=int, default=16, help="number of trajectories N")
    parser.add_argument("--length", type=int, default=128, help="actions per trajectory T")
    parser.add_argument("--switch-prob", type=float, default=0.02,
                        help="probability per step of switching to another skill")
    parser.add_argument("--reward", type=float, default=5.0,
                        help="reward of each skill's goal state")
    parser.add_argument("--out", required=True, help="output file (.json or .npz)")
    parser.add_argument("--seed", type=int, default=0)


def run(args) -> int:
    for name in ("skills", "trajectories", "length"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name} must be a positive integer, got {getattr(args, name)}")
    if not 0.0 <= args.switch_prob <= 1.0:
        raise InputError(f"--switch-prob must lie in [0, 1], got {args.switch_prob}")
    if not str(args.out).endswith((".json", ".npz")):
        raise InputError(f"--out must end in .json or .npz, got {args.out!r}")
    domain = make_domain(args.env)
    if args.skills > domain.num_states:
        raise InputError(f"--skills cannot exceed the {domain.num_states} states of {args.env}")
    rng = np.random.default_rng(args.seed)
    goals = rng.choice(domain.num_states, size=args.skills, replace=False)
    rewards = goal_rewards(domain.num_states, goals, args.reward)
    synthetic = synthetic_demonstrations(jax.random.key(args.seed), free_running_mdp(domain),
                                         rewards, args.trajectories, args.length,
                                         args.switch_prob)
    demos = Demonstrations(args.env, dict(domain.params), synthetic.trajectories,
                           np.asarray(synthetic.true_modes))
    save_demonstrations(args.out, demos)
    cells = ", ".join(str(domain.decode(g)) for g in goals)
    print(f"wrote {args.trajectories} trajectories x {args.length} steps of {args.skills} skills "
          f"(goal states {cells}) to {args.out}")
    return 0
