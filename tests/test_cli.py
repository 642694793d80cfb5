"""The ``npbrs`` command: outputs, and one-line errors with exit code 2 on bad input."""

import json
import warnings

import arviz as az
import numpy as np
import pytest

from interrupt import InterruptAt
from npbrs.bphmm.convergence import CHECKED
from npbrs.cli import main
from npbrs.experiments.hallway_options import Config, run
from npbrs.rl import LearnerConfig
from synth_demos import synth_demos


def test_hallway_options_config_defaults():
    config = Config()
    assert (config.seeds, config.seed, config.max_steps, config.learner.episodes) == (
        10,
        0,
        1000,
        200,
    )
    assert config.metrics.first_episodes == 10


def test_tasks_json_lists_the_dissertation_optimal_steps(capsys):
    assert main(["tasks", "--json"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert [r["task"] for r in records] == list(range(1, 9))
    assert [r["optimal_steps"] for r in records] == [12, 14, 20, 20, 17, 19, 25, 67]


def test_tasks_with_another_password(capsys):
    assert main(["tasks", "--password", "CBA", "--task", "8", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["optimal_steps"] == 67


@pytest.mark.parametrize(
    "argv, message",
    [
        (["tasks", "--password", "ABA"], "permutation"),
        (["tasks", "--password", "ABCD"], "permutation"),
        (["tasks", "--task", "9"], "argument --task: must be an integer in [1, 8], got 9"),
        (["tasks", "--task", "x"], "argument --task: must be an integer in [1, 8], got 'x'"),
        (["hallway-options", "--out", "OUT", "--seeds", "0"], "seeds"),
        (["hallway-options", "--out", "OUT", "--seeds", "-3"], "seeds"),
        (["hallway-options", "--out", "OUT", "--episodes", "0"], "episodes"),
        (["hallway-options", "--out", "/proc/npbrs-cannot-write"], "cannot write"),
        (["hallway-options", "--out", "FILE"], "not a directory"),
    ],
)
def test_bad_input_prints_one_line_and_exits_2(argv, message, tmp_path, capsys):
    (tmp_path / "FILE").write_text("x")
    argv = [str(tmp_path / a) if a in ("OUT", "FILE") else a for a in argv]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "OUT").exists()  # nothing half-written


def test_hallway_options_writes_results_and_figures(tmp_path, capsys):
    out = tmp_path / "hw"
    assert main(["hallway-options", "--out", str(out), "--seeds", "2", "--episodes", "12"]) == 0
    results = json.loads((out / "results.json").read_text())
    for key in ("config", "seed", "npbrs_version", "wall_seconds"):
        assert key in results
    for goal in ("G1", "G2"):
        for arm in ("primitives", "options"):
            curves = results[goal][arm]["steps_per_episode"]
            assert len(curves) == 2 and len(curves[0]) == 12
            assert results[goal][arm]["mean_steps_first_episodes"] > 0
    for name in ("fig4_8_steps_per_episode.png", "figB2_G1.png", "figB3_G2.png"):
        assert (out / name).stat().st_size > 10_000
    assert not list(out.glob(".*tmp"))


def test_experiment_4_3_options_give_a_jumpstart_over_10_seeds(tmp_path):
    # The dissertation's finding, at its 10 seeds (0-9, the default), on the first 10 episodes.
    results = run(Config(seeds=10, learner=LearnerConfig(episodes=10)), tmp_path)
    for goal in ("G1", "G2"):
        options = results[goal]["options"]["mean_steps_first_episodes"]
        primitives = results[goal]["primitives"]["mean_steps_first_episodes"]
        assert options < primitives, (goal, options, primitives)


# slow (about 80 s): each command's own tests run in the default suite
@pytest.mark.slow
def test_synth_segment_diagnose_end_to_end(tmp_path, capsys, monkeypatch):
    demos = tmp_path / "demos.npz"
    synth_demos(demos, skills=2, trajectories=4, length=30)
    out = tmp_path / "seg"
    assert (
        main(
            [
                "segment",
                str(demos),
                "--env",
                "four-rooms",
                "--out",
                str(out),
                "--chains",
                "2",
                "--samples",
                "5",
                "--warmup",
                "2",
                "--split-merge",
                "2",
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "num_skills",
        "rhat_log_joint",
        "rhat_num_skills",
        "ess_log_joint",
        "hamming",
        "acceptance",
        "wall_seconds",
        "config",
        "seed",
        "npbrs_version",
    ):
        assert key in summary
    assert summary["config"]["npbrs"]["split_merge_per_sweep"] == 2
    # by default 2 or more chains run until converged, at most 10 x (warmup + samples) sweeps
    assert summary["until_rhat"] == 1.05 and summary["config"]["args"]["max_sweeps"] == 70
    assert 5 <= summary["num_samples"] <= 68
    assert {"split", "merge"} <= set(summary["acceptance"])
    assert summary["loo"]["num_trajectories"] == 4 and np.isfinite(summary["loo"]["elpd_loo"])
    segments = json.loads((out / "segments.json").read_text())
    assert len(segments["trajectories"]) == 4 and segments["skills"]
    for trajectory in segments["trajectories"]:  # the chosen switches, with P(switch)
        switches = [s[1] for s in trajectory["segments"][1:]]
        assert [w["step"] + 1 for w in trajectory["switches"]] == switches
        assert all(0.0 <= w["probability"] <= 1.0 for w in trajectory["switches"])
    for name in ("posterior.nc", "traces.png", "change_points.png", "state.json", "state.npz"):
        assert (out / name).is_file()
    # the saved posterior is one ArviZ reads for LOO and WAIC
    idata = az.from_netcdf(out / "posterior.nc")
    assert idata.log_likelihood["actions"].dims == ("chain", "draw", "trajectory")
    assert {"states", "actions", "lengths"} <= set(idata.observed_data)
    assert idata.segmentation["switch_probability"].shape == (4, 29)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Pareto k on 10 draws
        assert np.isfinite(az.waic(idata).elpd_waic) and np.isfinite(az.loo(idata).elpd_loo)
    capsys.readouterr()
    assert main(["diagnose", str(out)]) == 0
    report = capsys.readouterr().out
    assert "log_joint" in report and "Predictive fit (PSIS-LOO over 4 trajectories)" in report
    _ctrl_c_during_segment(demos, tmp_path, monkeypatch, capsys)
    # bad input: another env, a missing file, a folder that is not a segment run
    assert main(["segment", str(demos), "--env", "grid-world", "--out", str(tmp_path / "x")]) == 2
    assert (
        main(
            [
                "segment",
                str(tmp_path / "none.json"),
                "--env",
                "four-rooms",
                "--out",
                str(tmp_path / "y"),
            ]
        )
        == 2
    )
    assert main(["diagnose", str(tmp_path)]) == 2
    assert (
        main(
            [
                "segment",
                str(demos),
                "--env",
                "four-rooms",
                "--split-merge",
                "-1",
                "--out",
                str(tmp_path / "z"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 4 and "Traceback" not in err
    assert "argument --split-merge: must be an integer in [0, 1000], got -1" in err
    for extra, message in (
        (
            ["--start", "per-trajectory", "--max-skills", "3"],
            "--start per-trajectory needs --max-skills >= the 4 trajectories, got 3",
        ),
        (["--start", "per-trajectory", "--previous", str(out)], "is for a first run"),
        (["--start", "random"], "argument --start: invalid choice: 'random'"),
    ):
        assert (
            main(
                ["segment", str(demos), "--env", "four-rooms", *extra, "--out", str(tmp_path / "w")]
            )
            == 2
        )
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and not (tmp_path / "w").exists()


def _ctrl_c_during_segment(demos, tmp_path, monkeypatch, capsys):
    command = [
        "segment", str(demos), "--env", "four-rooms", "--chains", "2", "--samples", "5",
        "--until-rhat", "none",
    ]  # fmt: skip
    # during the warmup: exit 130, one line, nothing written
    monkeypatch.setattr("npbrs.bphmm.run._progress_bar", lambda total: InterruptAt(1))
    capsys.readouterr()
    assert main([*command, "--warmup", "2", "--out", str(tmp_path / "early")]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted" in err
    assert not (tmp_path / "early").exists()
    # after the first block of draws: the draws so far are written and marked
    monkeypatch.setattr("npbrs.bphmm.run._progress_bar", lambda total: InterruptAt(1))
    assert main([*command, "--warmup", "0", "--out", str(tmp_path / "late")]) == 0
    assert "interrupted after 5 of 5" in capsys.readouterr().out
    summary = json.loads((tmp_path / "late" / "summary.json").read_text())
    assert summary["interrupted"] and any("interrupted" in w for w in summary["warnings"])


def test_segment_runs_until_converged_unless_one_chain_or_none(tmp_path, capsys):
    """The sweeps of `npbrs segment`: until R-hat <= 1.05 with 2 or more chains (the
    default), a fixed --warmup + --samples with --chains 1 or --until-rhat none."""
    demos = synth_demos(tmp_path / "demos.npz", trajectories=3, length=12)
    base = ["segment", str(demos), "--env", "four-rooms", "--warmup", "2", "--samples", "4"]
    runs = {
        "until": ["--chains", "2"],
        "one-chain": ["--chains", "1"],
    }  # (--until-rhat none with 2 chains: the other tests' runs)
    for name, extra in runs.items():
        assert main([*base, *extra, "--out", str(tmp_path / name)]) == 0
    summaries = {n: json.loads((tmp_path / n / "summary.json").read_text()) for n in runs}
    until = summaries["until"]
    assert until["until_rhat"] == 1.05 and until["config"]["args"]["max_sweeps"] == 60
    assert 4 <= until["num_samples"] <= 58
    passed = all(until[f"rhat_{n}"] <= 1.05 and until[f"ess_{n}"] >= 100 for n in CHECKED)
    assert until["converged"] == passed
    fixed = summaries["one-chain"]
    assert fixed["until_rhat"] is None and fixed["num_samples"] == 4
    assert fixed["config"]["args"]["max_sweeps"] is None
    capsys.readouterr()
    for extra, message in (
        (
            ["--chains", "1", "--until-rhat", "1.05"],
            "--until-rhat compares chains: give --chains 2",
        ),
        (["--chains", "1", "--max-sweeps", "50"], "--chains 1 runs a fixed number of sweeps"),
        (
            ["--until-rhat", "none", "--max-sweeps", "50"],
            "and --until-rhat none: drop --max-sweeps",
        ),
        (["--until-rhat", "1"], "argument --until-rhat: must be a finite number in (1, 2] or none"),
    ):
        assert main([*base, *extra, "--out", str(tmp_path / "bad")]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (extra, err)
        assert not (tmp_path / "bad").exists()
