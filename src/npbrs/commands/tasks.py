"""``npbrs tasks``: the code-game-world curriculum with optimal steps by value iteration."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence

from npbrs.commands.arguments import count, with_bounds
from npbrs.envs import CURRICULUM, curriculum_task, make_code_game_world, make_mdp
from npbrs.envs.codegame import check_password
from npbrs.rl import optimal_steps

HELP = "list the curriculum tasks (start set, goal set, optimal steps)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--password", default="ABC", help="code-game password, a permutation of ABC"
    )
    task = count(min(CURRICULUM), max(CURRICULUM))
    parser.add_argument(
        "--task",
        type=task,
        action="append",
        metavar="N",
        help=with_bounds("only task N, repeatable", task),
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def describe_tasks(password: str = "ABC", numbers: Sequence[int] | None = None) -> list[dict]:
    """One record per task: number, description, start and goal sets, optimal steps (every
    curriculum task when ``numbers`` is None or empty)."""
    domain = make_code_game_world(check_password(password))
    numbers = list(CURRICULUM) if not numbers else numbers
    records = []
    for number in numbers:
        task = curriculum_task(number)
        mdp = make_mdp(domain, task)
        records.append(
            {
                "task": int(number),
                "description": task.description,
                "start": task.start.describe(),
                "goal": task.goal.describe(),
                "num_start_states": int((mdp.start_probs > 0).sum()),
                "optimal_steps": optimal_steps(mdp),
            }
        )
    return records


def run(args: argparse.Namespace) -> int:
    records = describe_tasks(args.password, args.task)
    if args.json:
        print(json.dumps(records, indent=2))
        return 0
    print(f"code-game-world, password {check_password(args.password)}")
    print("fields: (position, in_code_game, pwd1, pwd2, pwd3, done1, done2, done3)")
    for r in records:
        print(
            f"task {r['task']}: {r['description']}\n"
            f"  start {r['start']}  goal {r['goal']}  optimal steps {r['optimal_steps']:g}"
        )
    return 0
