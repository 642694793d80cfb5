"""The Taxi experiment: its ground truth from the states, the switch and purity scores on
segmentations whose answers are known, and one tiny run of ``npbrs taxi`` end to end."""

import json

import numpy as np
import pytest

from npbrs.cli import main
from npbrs.curriculum.metrics import MetricsConfig
from npbrs.envs.expert import roll_out
from npbrs.envs.toy_text import gymnasium_model
from npbrs.experiments.taxi import (
    ENV,
    LANDMARKS,
    Config,
    pickup_steps,
    purity,
    score_segmentation,
    subtask_labels,
    switches_at_pickup,
)


@pytest.fixture(scope="module")
def demos():
    model = gymnasium_model(ENV)
    rollouts = roll_out(model, 0.0, 40, seed=5)
    width = max(rollouts.lengths)
    states = np.zeros((40, width + 1), np.int64)
    for i, path in enumerate(rollouts.states):
        states[i, : len(path)] = path
        states[i, len(path) :] = path[-1]
    return model.domain.state_table, states, rollouts.lengths, rollouts


def test_phase_target_and_pickup_come_from_the_states(demos):
    table, states, lengths, rollouts = demos
    phase, target = subtask_labels(table, states, lengths)
    pickups = pickup_steps(table, states, lengths)
    for i, n in enumerate(lengths):
        actions = rollouts.actions[i]
        p = int(pickups[i])
        assert actions[p] == 4  # the pickup action
        assert (phase[i, : p + 1] == 0).all() and (phase[i, p + 1 : n] == 1).all()
        passenger, destination = table[states[i, 0], 2], table[states[i, 0], 3]
        assert (target[i, : p + 1] == passenger).all()
        assert (target[i, p + 1 : n] == destination).all()
        assert (phase[i, n:] == -1).all() and (target[i, n:] == -1).all()
    # a demonstration cut just before its pickup action has none
    i = int(np.argmax(pickups >= 1))
    p = int(pickups[i])
    assert p >= 1 and pickup_steps(table, states[i : i + 1, : p + 1], np.array([p]))[0] == -1


def test_switch_offsets_are_measured_from_the_boundary_after_the_pickup():
    pickups = np.array([3, 3, 3, 3, 3, -1])
    lengths = np.array([8, 8, 8, 8, 8, 8])
    modes = np.array(
        [
            [0, 0, 0, 0, 1, 1, 1, 1],  # switch at 4 = 3 + 1: offset 0
            [0, 0, 0, 1, 1, 1, 1, 1],  # at 3: offset -1
            [0, 0, 0, 0, 0, 0, 1, 1],  # at 6: offset 2, not within 1
            [0, 0, 0, 0, 0, 0, 0, 0],  # no switch
            [0, 1, 1, 1, 1, 2, 2, 2],  # switches at 1 and 5: the nearest is 5, offset 1
            [0, 1, 0, 1, 0, 1, 0, 1],  # no pickup: not counted
        ]
    )
    scores = switches_at_pickup(modes, pickups, lengths)
    assert scores["demonstrations_with_pickup"] == 5 and scores["without_any_switch"] == 1
    assert scores["within"] == 3 and scores["fraction_within"] == pytest.approx(0.6)
    assert scores["offset_counts"] == {"-1": 1, "0": 1, "1": 1, "2": 1}
    assert switches_at_pickup(modes, pickups, lengths, tolerance=2)["within"] == 4


def test_purity_and_its_converse_on_a_known_table():
    # skill 0: labels a a b; skill 1: labels b b; skill 2: label a (padding -1 ignored)
    modes = np.array([[0, 0, 0, 1, 1, -1], [2, -1, -1, -1, -1, -1]])
    labels = np.array([[7, 7, 8, 8, 8, -1], [7, -1, -1, -1, -1, -1]])
    lengths = np.array([5, 1])
    scores = purity(modes, labels, lengths)
    assert scores["purity"] == pytest.approx((2 + 2 + 1) / 6)
    assert scores["converse"] == pytest.approx((2 + 2) / 6)  # a: 2 in skill 0; b: 2 in 1
    assert scores["table"] == {"0": {"7": 2, "8": 1}, "1": {"8": 2}, "2": {"7": 1}}


class Segmentation:
    def __init__(self, modes):
        self.modes = modes


def test_a_skill_per_landmark_scores_one_against_the_target(demos):
    """Navigate(t) as the segmentation (the skill is the target landmark): purity 1 against
    the target, a switch at the pickup boundary wherever the two landmarks differ, and
    against (phase, target) the share of each landmark's larger phase."""
    table, states, lengths, _ = demos
    phase, target = subtask_labels(table, states, lengths)
    scores = score_segmentation(Segmentation(target), table, states, lengths)
    assert scores["purity_target"] == 1.0 and scores["converse_purity_target"] == 1.0
    assert {s["target"] for s in scores["skills"]} <= set(LANDMARKS)
    switch = scores["switch_at_pickup"]
    assert switch["within"] == switch["demonstrations_with_pickup"] == 40
    assert switch["offset_counts"] == {"0": 40}  # Taxi's starts never have passenger == dest
    assert scores["purity_phase_and_target"] < 1.0
    joint = phase * 4 + target
    both = score_segmentation(Segmentation(np.where(phase >= 0, joint, -1)), table, states, lengths)
    assert both["purity_phase_and_target"] == 1.0


def test_the_candidate_segmentations_of_scripts_taxi_segmentations(demos):
    """The labellings `scripts/taxi_segmentations.py` fits: no switch for one skill or a
    skill per destination, exactly one (at the pickup) for Navigate(t) and for
    (phase, target); ``cells-x-riding`` is one-hot over (cell, riding)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "taxi_segmentations.py"
    spec = importlib.util.spec_from_file_location("taxi_segmentations", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    table, states, lengths, _ = demos
    labels = script.labellings(table, states, np.asarray(lengths))
    assert set(labels) == set(script.LABELLINGS)
    n = len(lengths)
    assert script.switches(labels["one"]) == script.switches(labels["destination"]) == 0
    assert script.switches(labels["target"]) == script.switches(labels["phase-target"]) == n
    assert len(np.unique(labels["phase-target"][labels["phase-target"] >= 0])) <= 8
    phi = script.cells_x_riding(table)
    assert phi.shape == (500, 50) and np.all(phi.sum(axis=1) == 1)
    riding = table[:, 2] == 4
    same_cell = (table[:, 0] == table[0, 0]) & (table[:, 1] == table[0, 1])
    assert len({int(np.argmax(phi[s])) for s in np.flatnonzero(same_cell)}) == 2
    assert not np.any(phi[riding & same_cell] @ phi[~riding & same_cell].T)


def test_taxi_config_defaults_are_the_shipped_runs():
    """The flat config's defaults (models/taxi/results.json's), field by field, now in blocks."""
    config = Config()
    npbrs = config.npbrs
    assert (config.demos, config.seed, config.seeds, config.discount_expert) == (300, 0, 10, 0.99)
    assert (npbrs.reward_features, npbrs.chains, npbrs.warmup, npbrs.samples) == (
        "cells",
        4,
        200,
        400,
    )
    assert (npbrs.until_rhat, npbrs.max_sweeps, npbrs.max_skills, npbrs.split_merge) == (
        1.05,
        8000,
        10,
        0,
    )
    learner = config.learner
    assert (learner.discount, learner.learning_rate, learner.episodes) == (0.99, 0.1, 1000)
    assert learner.max_option_steps == 50
    assert config.metrics == MetricsConfig()  # the defaults the metrics were called with


@pytest.mark.slow  # two minutes, most of it compiling NPBRS for Taxi's 500 states
def test_npbrs_taxi_end_to_end_on_a_tiny_run(tmp_path, capsys):
    out = tmp_path / "taxi"
    assert (
        main(
            [
                "taxi",
                "--out",
                str(out),
                "--demos",
                "12",
                "--chains",
                "2",
                "--warmup",
                "3",
                "--samples",
                "3",
                "--until-rhat",
                "1.5",
                "--max-sweeps",
                "6",
                "--seeds",
                "2",
                "--episodes",
                "30",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "switch within 1 step of the pickup" in printed
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["demos"] == 12 and results["seed"] == 0
    assert results["npbrs_version"] and results["wall_seconds"] > 0
    assert results["demonstrations"]["all_terminated"]
    assert results["segmentation"]["sweeps_per_chain"] <= 6
    assert 0 <= results["subtasks"]["purity_target"] <= 1
    assert results["learning"]["threshold_steps"] == pytest.approx(2 * 13.07, abs=0.2)
    for name in (
        "skills.png",
        "switches.png",
        "learning.png",
        "demonstrations.json",
        "segmentation/posterior.nc",
        "library/library.json",
    ):
        assert (out / name).exists(), name
