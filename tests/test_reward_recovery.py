"""Experiment 4.2 (``npbrs reward-recovery``): results, figures, and one-line input errors."""

import json

import numpy as np
import pytest

from npbrs.cli import main
from npbrs.errors import InputError
from npbrs.experiments.reward_recovery import FIGURES, Config, policy_agreement, run


def test_cli_writes_results_and_figures_for_four_rooms(tmp_path, capsys):
    out = tmp_path / "fr"
    code = main(
        [
            "reward-recovery",
            "--env",
            "four-rooms",
            "--out",
            str(out),
            "--demonstrations",
            "50",
            "--seed",
            "1",
        ]
    )
    assert code == 0
    assert "policy agreement" in capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())
    for key in ("config", "seed", "npbrs_version", "wall_seconds"):
        assert key in results
    assert results["seed"] == 1 and results["num_demonstrations"] == 50
    for method in ("linear", "maxent", "maxent_converged"):
        entry = results[method]
        assert 0.0 <= entry["policy_agreement"] <= 1.0
        assert set(entry["hallway_reward"]) == {"top", "left", "right", "bottom"}
        assert entry["wall_seconds"] >= 0.0
    assert results["maxent"]["argmax_reward_cell"] == [11, 11]
    assert results["linear"]["argmax_reward_cell"] == [11, 11]
    for name in FIGURES["four-rooms"].values():
        assert (out / name).stat().st_size > 10_000
    with np.load(out / "rewards.npz", allow_pickle=False) as saved:
        assert saved["maxent_rewards"].shape == (104,)
    assert not list(out.glob(".*tmp"))


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "mountain-car"], "unknown env"),
        (["--demonstrations", "0"], "demonstrations"),
        (["--demonstrations", "-5"], "demonstrations"),
        (["--seed", "-1"], "seed"),
        (["--out", "/proc/npbrs-cannot-write"], "cannot write"),
        (["--out", "FILE"], "not a directory"),
        (["--demonstrations", "many"], "argument --demonstrations: must be an integer"),
    ],
)
def test_bad_input_prints_one_line_and_exits_2(argv, message, tmp_path, capsys):
    (tmp_path / "FILE").write_text("x")
    if "--out" not in argv:
        argv = [*argv, "--out", "OUT"]
    argv = [str(tmp_path / a) if a in ("OUT", "FILE") else a for a in argv]
    code = main(["reward-recovery", *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "OUT").exists()


def test_config_validation():
    with pytest.raises(InputError, match="linear_l1_fraction"):
        Config(linear_l1_fraction=1.5)
    with pytest.raises(InputError, match="stop_rule"):
        Config(maxent_stop_rule="sometimes")
    with pytest.raises(InputError, match="l1_penalty"):
        Config(linear_l1_penalty=-1.0)


def test_policy_agreement_counts_ties_as_optimal():
    q = np.array([[1.0, 1.0, 0.0], [0.5, 0.2, 0.5], [0.0, 0.0, 0.0]])
    terminal = np.array([False, False, True])
    assert policy_agreement(np.array([1, 0, 0]), q, terminal) == 1.0
    assert policy_agreement(np.array([2, 1, 0]), q, terminal) == 0.0
    assert policy_agreement(np.array([0, 1, 0]), q, terminal) == 0.5


@pytest.mark.slow
@pytest.mark.parametrize("env", ["grid-world", "four-rooms"])
def test_dissertation_settings_recover_the_goal(env, tmp_path):
    results = run(Config(env=env), tmp_path)
    assert results["figures"] == [FIGURES[env][k] for k in ("rewards", "true", "linear", "maxent")]
    assert ("hallway_reward" in results["maxent"]) == (env == "four-rooms")
    for method in ("linear", "maxent"):
        assert results[method]["argmax_reward_cell"] == [11, 11]
        assert results[method]["policy_agreement"] >= 0.95
    if env == "four-rooms":
        assert results["maxent"]["hallways_above_median"]
