"""``npbrs discover`` and ``npbrs show-options``: outputs, and one-line errors with exit 2.

The end-to-end run of ``discover`` compiles NPBRS twice (about a minute) and is marked slow;
the default run checks its argument errors, its experiment stages on a hand-made
segmentation, and ``show-options`` on a hand-made library.
"""

import json

import numpy as np
import pytest

from handmade_skills import DOMAIN, INPUTS, MDP, PLANS, segmentation_of
from npbrs.cli import main
from npbrs.experiments.discover import Config, describe_options, termination_cells
from npbrs.skills import OptionLibrary, build_options
from npbrs.skills.library import JSON_NAME, NPZ_NAME


@pytest.fixture(scope="module")
def library_dir(tmp_path_factory):
    segmentation, trajectories = segmentation_of(PLANS)
    build = build_options(
        segmentation,
        trajectories,
        MDP,
        DOMAIN.features,
        INPUTS,
        trajectory_tasks=["task 1"] * len(PLANS),
    )
    return build.library.save(tmp_path_factory.mktemp("lib") / "library")


def test_show_options_draws_a_saved_library(library_dir, tmp_path, capsys):
    out = tmp_path / "figs" / "options.png"
    assert main(["show-options", str(library_dir), "--env", "four-rooms", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert "2 options" in capsys.readouterr().out
    assert (
        main(
            [
                "show-options",
                str(library_dir / JSON_NAME),
                "--env",
                "four-rooms",
                "--out",
                str(tmp_path / "o.svg"),
            ]
        )
        == 0
    )
    assert not list(tmp_path.glob("**/.*tmp"))


def test_describe_options_reports_initiation_duration_and_termination_cells(library_dir):
    library = OptionLibrary.load(library_dir)
    records = describe_options(library, DOMAIN, 100)
    by_skill = {r["provenance"]["skills"][0]: r for r in records}
    hallway_skill, corner_skill = by_skill[1], by_skill[3]
    assert hallway_skill["termination_cells"] == [[10, 6]]
    assert hallway_skill["terminates_in_hallway"] and not corner_skill["terminates_in_hallway"]
    assert corner_skill["termination_cells"] == [[11, 1]]
    assert hallway_skill["initiation_size"] >= 18
    assert 1.0 < hallway_skill["mean_duration"] < 7.0
    assert hallway_skill["stops_in"][0]["cell"] == [10, 6]
    assert termination_cells(DOMAIN, np.zeros(DOMAIN.num_states)) == []


@pytest.mark.parametrize(
    "argv, message",
    [
        (["discover", "--out", "OUT", "--seeds", "0"], "seeds"),
        (["discover", "--out", "OUT", "--demos", "0"], "demos"),
        (["discover", "--out", "OUT", "--chains", "-1"], "chains"),
        (["discover", "--out", "OUT", "--episodes", "5"], "first_episodes"),
        (["discover", "--out", "OUT", "--nu", "0"], "nu"),
        (["discover", "--out", "OUT", "--min-segments", "0"], "argument --min-segments: must be"),
        (
            ["discover", "--out", "OUT", "--initiation-reach", "1.5"],
            "argument --initiation-reach: must be a finite number in (0, 1], got 1.5",
        ),
        (["discover", "--out", "OUT", "--seeds", "x"], "argument --seeds: must be an integer"),
        (["discover", "--out", "FILE"], "not a directory"),
        (["discover", "--out", "/proc/npbrs-cannot-write"], "cannot write"),
        (["show-options", "NOWHERE", "--env", "four-rooms", "--out", "OUT/x.png"], "missing"),
        (["show-options", "LIB", "--env", "grid-world", "--out", "OUT/x.png"], "four-rooms"),
        (["show-options", "LIB", "--env", "four-rooms", "--out", "OUT/x.txt"], ".png"),
        (
            ["show-options", "LIB", "--env", "mars", "--out", "OUT/x.png"],
            "argument --env: 'mars'; valid: grid-world, four-rooms",
        ),
        (
            ["show-options", "FILE", "--env", "four-rooms", "--out", "OUT/x.png"],
            "not an npbrs option library",
        ),
        (["show-options", "BROKEN", "--env", "four-rooms", "--out", "OUT/x.png"], "SHA-256"),
    ],
)
def test_bad_input_prints_one_line_and_exits_2(argv, message, library_dir, tmp_path, capsys):
    (tmp_path / "FILE").write_text("x")
    broken = tmp_path / "BROKEN"
    OptionLibrary.load(library_dir).save(broken)
    data = (broken / NPZ_NAME).read_bytes()
    (broken / NPZ_NAME).write_bytes(data[:-10])
    names = {
        "OUT": tmp_path / "OUT",
        "FILE": tmp_path / "FILE",
        "LIB": library_dir,
        "NOWHERE": tmp_path / "nowhere",
        "BROKEN": broken,
    }
    argv = [
        str(names[a]) if a in names else (str(tmp_path / a) if a.startswith("OUT/") else a)
        for a in argv
    ]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and message in err and "Traceback" not in err, err
    assert not (tmp_path / "OUT").exists()  # nothing half-written


def test_discover_config_defaults_are_the_documented_ones():
    config = Config()
    # the flat config's defaults, field by field, now in their blocks
    demonstrations, npbrs = config.demonstrations, config.npbrs
    assert (config.seeds, config.seed, config.max_steps, config.learner.episodes) == (
        10,
        0,
        1000,
        50,
    )
    assert (demonstrations.demos, demonstrations.teacher_episodes) == (20, 1000)
    assert demonstrations.demo_tie_decimals == 4
    assert (npbrs.chains, npbrs.samples, npbrs.warmup, npbrs.max_skills) == (2, 40, 40, 10)
    assert config.metrics.first_episodes == 10
    # fixed sweeps, the move off, the features the experiment always had
    assert (npbrs.until_rhat, npbrs.split_merge, npbrs.reward_features) == (None, 0, "states")
    settings = npbrs.settings(config.seed)
    assert (settings.until_rhat, settings.max_sweeps, settings.iterative_start) == (
        None,
        None,
        "new-skill",
    )
    assert (config.options.nu, config.options.rbf_gamma) == (0.1, 0.5)
    assert (config.learner.discount, config.learner.learning_rate, config.learner.epsilon) == (
        0.9,
        0.125,
        0.1,
    )


@pytest.mark.slow
def test_discover_end_to_end_with_tiny_settings(tmp_path, capsys):
    out = tmp_path / "disc"
    assert (
        main(
            [
                "discover",
                "--out",
                str(out),
                "--seeds",
                "2",
                "--demos",
                "6",
                "--chains",
                "1",
                "--samples",
                "3",
                "--warmup",
                "2",
                "--learn-episodes",
                "600",
                "--episodes",
                "10",
                "--min-segments",
                "2",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "task 2" in printed and "wrote" in printed
    results = json.loads((out / "results.json").read_text())
    for key in (
        "config",
        "seed",
        "npbrs_version",
        "wall_seconds",
        "tasks",
        "options",
        "segmentation",
        "summary",
    ):
        assert key in results
    for name in ("task 1", "task 2"):
        task = results["tasks"][name]
        for arm in ("primitives", "options"):
            assert task[arm]["mean_steps_first_episodes"] > 0
            assert len(task[arm]["steps_per_episode"]) == 2
    assert "options_after_task_1" in results["tasks"]["task 2"]
    for option in results["options"]:
        assert option["initiation_size"] >= 1 and option["mean_duration"] > 0
        assert all(len(cell) == 2 for cell in option["termination_cells"])
    library = OptionLibrary.load(out / "library", num_states=DOMAIN.num_states)
    assert library.num_options == len(results["options"])
    for name in (
        "fig4_9_segmented_trajectories.png",
        "fig4_10_options_after_task_2.png",
        "options_after_task_1.png",
        "steps_per_episode.png",
    ):
        assert (out / name).stat().st_size > 10_000
    assert (out / "segmentation" / "state.json").is_file()
    assert (
        main(
            [
                "show-options",
                str(out / "library"),
                "--env",
                "four-rooms",
                "--out",
                str(out / "again.png"),
            ]
        )
        == 0
    )
