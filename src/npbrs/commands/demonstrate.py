"""``npbrs demonstrate``: demonstrations of a policy rolled out in a Gymnasium env's own task.

The episodes run in the real env (`npbrs.envs.expert.roll_out`), each reset with its own
seed drawn from ``--seed``, and end where the env ends them: ``terminated``, or
``truncated`` by its time limit (the env's ``max_episode_steps``;
`npbrs.envs.toy_text.DEFAULT_MAX_STEPS` for an env without one); every step the env takes
is checked against its model.

- ``optimal``: greedy in Q* of the env's own reward (`value_iteration`, ``--discount``);
  ties among optimal actions are broken uniformly at random, so the demonstrations of a
  task with several optimal paths (Taxi) vary among them.
- ``epsilon-greedy:EPS``: with probability EPS a uniform random action (any of the env's
  actions), else an optimal one as above; ``epsilon-greedy:0`` is ``optimal``, step for step.

The built-in worlds have no task of their own (their tasks are the curriculum's goals), so
they are refused; their Gymnasium forms (`npbrs.envs.gym`) have one, e.g.
``gymnasium:npbrs.envs.gym:npbrs/FourRooms-v0`` with ``--env-kwargs '{"goal": [7, 9]}'``.
"""

from __future__ import annotations

import argparse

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
from npbrs.envs.expert import roll_out
from npbrs.envs.toy_text import gymnasium_model, is_gymnasium_name
from npbrs.errors import InputError
from npbrs.limits import MAX_DEMOS
from npbrs.rl.trajectories import trajectories_from_lists

__all__ = ["HELP", "POLICIES", "parse_policy", "add_arguments", "run"]

HELP = (
    "write demonstrations of a policy (optimal or epsilon-greedy) in a Gymnasium env's "
    "own task (JSON or .npz)"
)

#: What ``--policy`` accepts, as its errors and help say it.
POLICIES = "optimal or epsilon-greedy:EPS (EPS in [0, 1])"

_epsilon = probability()

#: The Gymnasium form of each built-in world (`npbrs.envs.gym`): id, its task, an example.
_BUILT_IN = {
    "grid-world": ("npbrs/GridWorld-v0", "goal", '{"goal": [5, 5]}'),
    "four-rooms": ("npbrs/FourRooms-v0", "goal", '{"goal": [7, 9]}'),
    "code-game-world": ("npbrs/CodeGameWorld-v0", "curriculum task", '{"task": 5}'),
}


def parse_policy(text: str) -> float:
    """The exploration rate of policy ``text``: 0 for ``optimal``, EPS for
    ``epsilon-greedy:EPS``; an `argparse.ArgumentTypeError` naming the valid ones otherwise."""
    if text == "optimal":
        return 0.0
    name, colon, value = text.partition(":")
    if name == "epsilon-greedy" and colon:
        try:
            return _epsilon(value)
        except argparse.ArgumentTypeError:
            pass  # reported below, with the whole text
    shown = text if len(text) <= 40 else f"{text[:37]}..."
    raise argparse.ArgumentTypeError(f"must be {POLICIES}, got {shown!r}")


parse_policy.__name__ = "policy"  # what argparse's usage names

_unit = number(0.0, 1.0, low_open=True)


def _discount(text: str) -> float:
    """A discount in (0, 1): value iteration needs it below 1."""
    try:
        value = _unit(text)
    except argparse.ArgumentTypeError:
        value = 1.0
    if value >= 1.0:
        shown = text if len(text) <= 40 else f"{text[:37]}..."
        raise argparse.ArgumentTypeError(f"must be a finite number in (0, 1), got {shown!r}")
    return value


_discount.__name__ = "number"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    episodes, first = count(1, MAX_DEMOS), seed()
    add_env_arguments(
        parser,
        what="the env; it needs a task of its own, so gymnasium:ID (the "
        "built-in worlds have none). Names",
    )
    parser.add_argument(
        "--policy",
        type=parse_policy,
        required=True,
        metavar="POLICY",
        help=f"the policy: {POLICIES}; ties among optimal actions are broken at random",
    )
    parser.add_argument(
        "--episodes",
        type=episodes,
        required=True,
        help=with_bounds("number of episodes (demonstrations)", episodes),
    )
    parser.add_argument("--out", required=True, help="output file (.json or .npz)")
    parser.add_argument("--seed", type=first, default=0, help=with_bounds("seed", first))
    parser.add_argument(
        "--discount",
        type=_discount,
        default=0.99,
        help="discount of the value iteration that finds the optimal actions "
        "(default 0.99; in (0, 1))",
    )
    parser.add_argument(
        "--observations",
        action="store_true",
        help="also write each step's state variables (e.g. Taxi's row, col, "
        "passenger, destination)",
    )


def run(args: argparse.Namespace) -> int:
    if not str(args.out).endswith((".json", ".npz")):
        raise InputError(f"--out must end in .json or .npz, got {args.out!r}")
    name, params = env_from_args(args)
    if not is_gymnasium_name(name):
        raise InputError(
            f"{name} has no task of its own to demonstrate; give gymnasium:ID, a "
            "Gymnasium env with its own reward (e.g. gymnasium:Taxi-v4, or for "
            f"{name} with a {_BUILT_IN[name][1]}: gymnasium:npbrs.envs.gym:"
            f"{_BUILT_IN[name][0]} --env-kwargs '{_BUILT_IN[name][2]}')"
        )
    model = gymnasium_model(name, **params)
    if args.observations and not model.domain.decoded:
        raise InputError(
            f"--observations: npbrs knows no decoder of {name}'s states into the "
            "env's own variables (it knows Taxi's, FrozenLake's and "
            "CliffWalking's)"
        )
    epsilon = args.policy
    rollouts = roll_out(model, epsilon, args.episodes, args.seed, args.discount)
    demos = Demonstrations(
        name,
        dict(params),
        trajectories_from_lists(rollouts.states, rollouts.actions, rollouts.rewards),
    )
    save_demonstrations(args.out, demos, observations=args.observations)
    policy = "optimal" if epsilon == 0 else f"epsilon-greedy:{epsilon:g}"
    ended = int(rollouts.terminated.sum())
    print(
        f"wrote {args.episodes} episodes of {name} ({policy}; {ended} terminated, "
        f"{args.episodes - ended} truncated at {model.mdp.max_steps} steps) to {args.out}: "
        f"mean length {rollouts.lengths.mean():.2f} steps, mean return "
        f"{rollouts.returns.mean():.4g} (the env's reward, undiscounted)"
        + (", with observations" if args.observations else "")
    )
    return 0
