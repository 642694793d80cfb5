"""`npbrs protocol`: ideal options and the q_init x learner grid on a target task."""

import json

import numpy as np
import pytest

from npbrs.cli import main
from npbrs.curriculum import resolve_task
from npbrs.envs import free_running_mdp, make_code_game_world, make_mdp
from npbrs.errors import InputError
from npbrs.experiments.protocol import Config, ideal_options, run
from npbrs.skills import option_outcomes, state_starts

TASKS = ("task 1", "task 5")  # bottom-left corner; then bottom-left and code-game 3


def test_ideal_options_reach_their_goals_from_every_initiation_state():
    domain = make_code_game_world()
    mdps = [make_mdp(domain, resolve_task(domain, name, 1000), 1000) for name in TASKS]
    options = ideal_options(domain, mdps, 0.9, 100)
    initiation = np.asarray(options.initiation)
    for k, mdp in enumerate(mdps):
        goal = np.asarray(mdp.terminal)
        assert not initiation[k][goal].any()
        assert np.array_equal(np.asarray(options.termination[k]), goal.astype(np.float32))
        starts = np.flatnonzero(initiation[k])
        assert starts.size > domain.num_states // 2  # callable far beyond the task's start
        end = option_outcomes(
            options, free_running_mdp(domain), 100, state_starts(starts, domain.num_states)
        ).end[k]
        assert np.allclose(end[:, goal].sum(axis=1), 1.0)
        # the task's own start state is among them
        assert initiation[k][np.asarray(mdp.start_probs) > 0].all()


def test_a_small_grid_writes_its_table_and_metadata(tmp_path):
    config = Config(
        tasks=TASKS,
        q_inits=(0.0, -9.9),
        seeds=2,
        episodes=20,
        library="models/curriculum-quick/library",
        all_tasks=True,
    )
    results = run(config, tmp_path / "out")
    saved = json.loads((tmp_path / "out" / "protocol.json").read_text())
    assert saved["config"]["q_inits"] == [0.0, -9.9] and saved["seeds"] == [0, 1]
    assert {"npbrs_version", "wall_seconds", "seed", "learner_settings"} <= set(saved)
    rows = results["rows"]
    assert [(r["q_init"], r["arm"], r["learner"]) for r in rows] == [
        (q, arm, learner)
        for q in (0.0, -9.9)
        for arm, learner in [
            ("q_learning", "-"),
            ("ideal", "smdp"),
            ("ideal", "intra-option"),
            ("library", "smdp"),
            ("library", "intra-option"),
        ]
    ]
    for r in rows:
        assert r["num_seeds"] == 2 and 0 <= r["seeds_reaching_threshold"] <= 2
        if r["arm"] != "q_learning":
            base = next(b for b in rows if b["q_init"] == r["q_init"] and b["arm"] == "q_learning")
            assert r["reduction"]["mean"] == pytest.approx(1 - r["ttt_mean"] / base["ttt_mean"])
    assert set(results["q_learning_per_task"]) == set(TASKS)
    table = (tmp_path / "out" / "protocol.md").read_text()
    assert "| -9.9 | ideal | smdp |" in table and "per task" in table
    assert results["num_ideal_options"] == 1


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"q_inits": ()}, "q_inits"),
        ({"q_inits": (float("nan"),)}, "q_inits"),
        ({"tasks": ("task 8",)}, "at least two tasks"),
        ({"tasks": ("task 1", "task 9")}, "task 9"),
        ({"seeds": 0}, "seeds"),
    ],
)
def test_bad_settings_are_named(changes, message):
    with pytest.raises(InputError, match=message):
        Config(**changes)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--q-init", "zero"], "comma-separated numbers"),
        (["--task", "task 8"], "at least two tasks"),
        (
            [
                "--library",
                "NOWHERE",
                "--task",
                "task 1",
                "--task",
                "task 5",
                "--episodes",
                "10",
                "--seeds",
                "1",
            ],
            "missing",
        ),
    ],
)
def test_cli_bad_input_prints_one_line_and_exits_2(argv, message, tmp_path, capsys):
    argv = [str(tmp_path / "nowhere") if a == "NOWHERE" else a for a in argv]
    assert main(["protocol", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "o").exists()  # nothing half-written
