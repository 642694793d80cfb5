"""The curriculum pipeline (Algorithm 4), its checkpoints and ``npbrs curriculum``.

NPBRS on real demonstrations compiles for tens of seconds per task, so the default tests
replace `segment` inside the pipeline by `stand_in_segment`: a cheap, deterministic
segmentation with one new skill per task (reward +5 on the task's goal cells), which
honours iterative mode (earlier trajectories keep their rows and modes). Everything else --
the learners, demonstrations, options, checkpoints, metrics, figures and the CLI -- is the
real code. The real NPBRS end to end is the slow test at the bottom.
"""

import dataclasses
import json
import shutil

import numpy as np
import pytest

from interrupt import InterruptAt
from npbrs import signals
from npbrs.bphmm.segment import SegmentationResult
from npbrs.bphmm.state import MOVES
from npbrs.cli import main
from npbrs.curriculum import pipeline, scoring
from npbrs.curriculum.checkpoint import Checkpoints, derive_seed
from npbrs.curriculum.config import (
    BOUNDS,
    DEFAULT_TASKS,
    CurriculumConfig,
    config_differences,
    preset,
    resolve_task,
)
from npbrs.envs import make_code_game_world, make_four_rooms
from npbrs.errors import InputError
from npbrs.io import to_jsonable
from npbrs.skills import OptionLibrary, OptionsConfig
from test_checkpoints import lose_an_interrupt

TASKS = ("bottom-right->bottom-left", "bottom-right->top-right", "bottom-right->top-left")
#: A cheap run, as `preset("quick", **TINY)` (dotted keys into the config's blocks).
TINY = {
    "tasks": TASKS,
    "env": "four-rooms",
    "seeds": 2,
    "learner.episodes": 30,
    "max_steps": 200,
    "demonstrations.teacher_episodes": 400,
    "demonstrations.demos": 6,
    "npbrs.chains": 1,
    "npbrs.warmup": 1,
    "npbrs.samples": 1,
    "npbrs.max_skills": 6,
    "npbrs.until_rhat": None,
}
#: TINY's settings as command-line flags (without the tasks).
TINY_FLAGS = [
    "--env",
    "four-rooms",
    "--seeds",
    "2",
    "--episodes",
    "30",
    "--max-steps",
    "200",
    "--teacher-episodes",
    "400",
    "--demos",
    "6",
    "--chains",
    "1",
    "--until-rhat",
    "none",
    "--warmup",
    "1",
    "--samples",
    "1",
    "--max-skills",
    "6",
]
TINY_ARGS = TINY_FLAGS + [a for t in TASKS for a in ("--task", t)]


def stand_in_segment(problem, config=None, run=None, previous=None):
    """One new skill per call, in the next free slot, rewarded on the new goal states."""
    trajectories, features, domain = problem.trajectories, problem.features, problem.domain
    seed = 0 if run is None else run.seed
    config = previous.config if previous is not None else config
    k_max = config.max_skills
    new_lengths = np.asarray(trajectories.lengths)
    states = np.asarray(trajectories.states)
    goals = np.unique(states[np.arange(new_lengths.size), new_lengths])
    slot = 0 if previous is None else int(previous.features.any(axis=0).sum())
    weights = (
        np.zeros((k_max, features.shape[1]), np.float32)
        if previous is None
        else previous.reward_weights.copy()
    )
    weights[slot, goals] = 5.0
    n_new = new_lengths.size
    length = int(new_lengths.max())
    if previous is not None:
        length = max(length, previous.modes.shape[1])
    new_modes = np.where(np.arange(length)[None, :] < new_lengths[:, None], slot, -1)
    new_features = np.zeros((n_new, k_max), bool)
    new_features[:, slot] = True
    if previous is None:
        modes, features_, lengths, frozen = (
            new_modes,
            new_features,
            new_lengths,
            np.zeros(n_new, bool),
        )
    else:
        old = np.pad(
            previous.modes, ((0, 0), (0, length - previous.modes.shape[1])), constant_values=-1
        )
        modes = np.concatenate([old, new_modes])
        features_ = np.concatenate([previous.features, new_features])
        lengths = np.concatenate([previous.lengths, new_lengths])
        frozen = np.concatenate([np.ones(previous.modes.shape[0], bool), np.zeros(n_new, bool)])
    n = modes.shape[0]
    draws = {
        "log_joint": np.array([[-float(seed % 97), -1.0]]),
        "num_skills": np.array([[slot + 1, slot + 1]]),
        "skills_per_trajectory": np.ones((1, 2, n)),
        "segments_per_trajectory": np.ones((1, 2, n)),
        "mass": np.ones((1, 2)),
        "alpha": np.ones((1, 2)),
        "kappa": np.ones((1, 2)),
    }
    return SegmentationResult(
        config=config,
        run={
            "seed": int(seed),
            "interrupted": False,
            "births_blocked": 0,
            "num_chains": 1,
            "num_warmup": 0,
            "num_samples": 2,
            "converged": False,
            "until_rhat": None,
            "chosen": {"chain": 0, "sweep": 2},
            "compile_seconds": 0.0,
            "wall_seconds": 0.0,
        },
        features=features_,
        modes=modes.astype(np.int32),
        reward_weights=weights,
        lengths=lengths.astype(np.int32),
        frozen=frozen,
        mass=1.0,
        alpha=1.0,
        kappa=10.0,
        log_joint=-float(seed % 97),
        draws=draws,
        proposed=np.ones((1, 2, len(MOVES)), np.int32),
        accepted=np.ones((1, 2, len(MOVES)), np.int32),
        domain=dict(domain or {}),
    )


def interrupting_segment(calls: int):
    """The stand-in, pressing Ctrl-C (as the progress bar stand-in does) on call ``calls``."""
    count = [0]
    bar = InterruptAt(calls)

    def segment(*args, **kwargs):
        count[0] += 1
        bar.update(1)
        return stand_in_segment(*args, **kwargs)

    return segment


def without_wall_times(results: dict) -> dict:
    def strip(value):
        if isinstance(value, dict):
            return {
                k: strip(v) for k, v in value.items() if k not in ("wall_seconds", "phase_seconds")
            }
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    return strip(results)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cur") / "run"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(pipeline, "segment", stand_in_segment)
        results = pipeline.run(preset("quick", **TINY), out)
    return out, results


def test_refinement_figure_pairs_a_skill_first_and_last_library(tiny_run, tmp_path):
    from npbrs.skills.figures import plot_option_refinement

    out, _ = tiny_run
    domain = make_four_rooms()
    libraries = [
        (
            f"task {i + 1}",
            OptionLibrary.load(
                out / "checkpoints" / f"task-0{i + 1}" / "options" / "library", num_states=104
            ),
        )
        for i in range(3)
    ]
    assert plot_option_refinement(libraries, domain, tmp_path / "both.png")
    assert (tmp_path / "both.png").stat().st_size > 5_000
    # One library, or a last library sharing no skill with the earlier ones: no figure.
    assert not plot_option_refinement(libraries[-1:], domain, tmp_path / "one.png")
    only_new = libraries[-1][1].select([libraries[-1][1].num_options - 1])
    assert not plot_option_refinement(
        [libraries[0], ("task 3", only_new)], domain, tmp_path / "none.png"
    )
    assert not (tmp_path / "one.png").exists() and not (tmp_path / "none.png").exists()


# ------------------------------------------------------------------------------- config


def test_defaults_are_the_dissertations_and_every_task_of_appendix_c():
    config = CurriculumConfig()
    assert config.tasks == DEFAULT_TASKS and len(DEFAULT_TASKS) == 8
    learner = config.learner
    assert (learner.discount, learner.learning_rate, learner.epsilon) == (0.9, 0.5, 0.1)
    assert learner.learner == "smdp" and learner.episodes == 1500
    # Where the protocol departs from the dissertation (docs/decisions.md): a just-optimistic
    # q_init and initiation sets extended to where the options work.
    assert config.pessimistic_q_init == -10.0
    assert learner.q_init == pytest.approx(0.99 * config.pessimistic_q_init)
    assert config.options.initiation_reach == 0.9
    assert OptionsConfig().initiation_reach is None  # the skills' own default stays Cockcroft's
    paper = preset("paper")
    assert (paper.demonstrations.demos, paper.seeds, paper.tasks) == (1000, 10, DEFAULT_TASKS)
    for name in ("quick", "paper"):  # real inference on every task (4 chains, converged)
        assert (preset(name).npbrs.chains, preset(name).npbrs.until_rhat) == (4, 1.05)
    assert preset("quick", seeds=4).seeds == 4
    assert preset("paper", **{"demonstrations.demos": 5}).demonstrations.demos == 5


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"seeds": 0}, "^seeds"),
        ({"learner.episodes": 1}, "^learner.episodes must be at least 2"),
        ({"learner.learner": "sarsa"}, "^learner.learner"),
        ({"password": "ABA"}, "password"),
        ({"env": "mars"}, "^env"),
        ({"tasks": ()}, "^tasks"),
        ({"metrics.window": 10_000}, "^metrics.window"),
        ({"learner.discount": 1.0}, "^learner.discount"),
        ({"demonstrations.demo_tie_decimals": -1}, "^demonstrations.demo_tie_decimals"),
        ({"metrics.threshold_factor": 0.5}, "^metrics.threshold_factor"),
        ({"npbrs.reward_features": "pixels"}, "^npbrs.reward_features"),
        (
            {"npbrs.iterative_start": "warm"},
            "^npbrs.iterative_start must be one of new-skill, known-skills",
        ),
        ({"npbrs.until_rhat": 1.0}, "until_rhat"),
        ({"npbrs.until_rhat": 2.5}, "until_rhat"),
        ({"npbrs.max_sweeps": 0}, "^npbrs.max_sweeps"),
        ({"npbrs.chains": 0}, "^npbrs.chains"),
        ({"npbrs.chains": 1}, "at least 2"),
        ({"npbrs.max_sweeps": 100}, "warmup \\+ samples"),
    ],
)
def test_bad_config_fields_are_named(changes, field):
    with pytest.raises(InputError, match=field):
        preset("quick", **changes)


def test_the_iterative_start_reaches_every_later_tasks_npbrs(tmp_path, monkeypatch):
    starts = []

    def spy(problem, config=None, run=None, previous=None):
        starts.append(run.iterative_start)
        return stand_in_segment(problem, config, run, previous)

    monkeypatch.setattr(pipeline, "segment", spy)
    config = preset(
        "quick",
        **{
            **TINY,
            "tasks": TASKS[:2],
            "sensitivity": False,
            "npbrs.iterative_start": "known-skills",
        },
    )
    pipeline.run(config, tmp_path / "run")
    assert starts == ["known-skills", "known-skills"]  # segment() ignores it on task 1


def test_tasks_resolve_by_number_or_as_navigation_pairs():
    cgw, rooms = make_code_game_world(), make_four_rooms()
    assert resolve_task(cgw, "task 8", 1000).name == "task 8"
    assert resolve_task(cgw, "3", 500).max_steps == 500
    own = resolve_task(rooms, "11,11->top-left", 100)
    assert own.start.cell() == (11, 11) and own.goal.cell() == (1, 1)
    for name, message in (
        ("task 9", "undefined task"),
        ("fly", "undefined task"),
        ("0,0->top-left", "wall"),
    ):
        with pytest.raises(InputError, match=message):
            resolve_task(cgw, name, 100)
    with pytest.raises(InputError, match="code-game-world"):
        resolve_task(rooms, "task 1", 100)


def test_phase_seeds_depend_only_on_seed_task_and_phase():
    assert derive_seed(0, 2, "npbrs") == derive_seed(0, 2, "npbrs")
    seeds = {derive_seed(s, i, p) for s in (0, 1) for i in (0, 1) for p in ("npbrs", "demos")}
    assert len(seeds) == 8 and all(0 <= s < 2**31 for s in seeds)


def test_config_differences_name_the_fields():
    a = to_jsonable(preset("quick", **TINY))
    options = dataclasses.replace(CurriculumConfig().options, nu=0.2)
    b = to_jsonable(preset("quick", **{**TINY, "seeds": 3, "options": options}))
    assert config_differences(a, b) == ["options.nu: 0.1 -> 0.2", "seeds: 2 -> 3"]
    c = to_jsonable(preset("quick", **{**TINY, "options": OptionsConfig()}))
    assert config_differences(a, c) == ["options.initiation_reach: 0.9 -> None"]


# ------------------------------------------------------------------------------ the run


def test_tiny_curriculum_end_to_end(tiny_run):
    out, results = tiny_run
    assert results["config"]["tasks"] == list(TASKS) and results["seed"] == 0
    assert [t["task"] for t in results["tasks"]] == list(TASKS)
    # Task 3's skill (to the top-left corner) starts where task 1's does and takes the same
    # first step there, but they part later on: not duplicates, so not merged.
    assert results["num_options_per_task"] == [1, 2, 3]
    assert results["tasks"][2]["merged_options"] == []
    first, last = results["tasks"][0], results["tasks"][-1]
    assert first["arms"]["options_before"] is None
    assert (first["optimal_steps"], first["threshold_steps"]) == (12.0, 24.0)
    for task in results["tasks"]:
        assert task["demonstrations"]["mean_demonstration_length"] == task["optimal_steps"]
        for arm, metrics in task["arms"].items():
            if metrics is None:
                continue
            for name in scoring.METRICS:
                m = metrics[name]
                seeds = 1 if arm == "optimal" else 2
                assert len(m["per_seed"]) == seeds
                assert m["ci95"][0] <= m["mean"] <= m["ci95"][1]
        arms = task["arms"]
        assert arms["q_learning"]["transfer_ratio"]["mean"] == 1.0
        assert arms["q_learning"]["jumpstart"]["mean"] == 0.0
        assert arms["optimal"]["time_to_threshold"]["mean"] == 5 * task["optimal_steps"]
        assert arms["optimal"]["transfer_ratio"]["mean"] > 1.0
    reduction = results["task8_reduction"]
    assert reduction["task"] == TASKS[-1] and reduction["bound"] in (
        "exact",
        "lower",
        "upper",
        "unknown",
    )
    ttt = last["arms"]
    expected = 1 - (
        ttt["options_after"]["time_to_threshold"]["mean"]
        / ttt["q_learning"]["time_to_threshold"]["mean"]
    )
    assert reduction["mean"] == pytest.approx(expected)
    cells = results["sensitivity"]["cells"]
    assert [(c["q_init"], c["learner"]) for c in cells] == [
        (-9.9, "smdp"),
        (-9.9, "intra-option"),
        (0.0, "smdp"),
        (0.0, "intra-option"),
        (-10.0, "smdp"),
        (-10.0, "intra-option"),
    ]
    assert [c["default"] for c in cells] == [True] + [False] * 5
    assert cells[0]["reduction"]["mean"] == reduction["mean"]
    assert all(isinstance(c["q_learning_all_reached"], bool) for c in cells)
    library = OptionLibrary.load(out / "library", num_states=104)
    assert library.num_options == 3
    curves = np.load(out / "curves.npz")
    assert curves["task-03/options_after/steps"].shape == (2, 30)
    for name in (
        "task-01_curves.png",
        "task-03_npbrs_traces.png",
        "transfer_ratio.png",
        "time_to_threshold.png",
        "library.png",
        "option_refinement.png",
    ):
        assert (out / name).stat().st_size > 5_000
    assert json.loads((out / "results.json").read_text())["tasks"][2]["num_options"] == 3
    assert not list(out.glob("**/*.tmp"))


def test_interrupted_during_npbrs_and_resumed_equals_an_uninterrupted_run(
    tiny_run, tmp_path, monkeypatch
):
    reference_dir, reference = tiny_run
    out = tmp_path / "run"
    monkeypatch.setattr(pipeline, "segment", interrupting_segment(3))  # NPBRS of task 3
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(preset("quick", **TINY), out)
    checkpoints = out / "checkpoints"
    assert (checkpoints / "task-03" / "demos" / "done.json").is_file()
    assert not (checkpoints / "task-03" / "npbrs").exists()
    assert not (out / "results.json").exists()
    monkeypatch.setattr(pipeline, "segment", stand_in_segment)
    with pytest.raises(InputError, match="--resume"):
        pipeline.run(preset("quick", **TINY), out)
    resumed = pipeline.run(preset("quick", **TINY), out, resume=True)
    assert without_wall_times(resumed) == without_wall_times(reference)
    assert resumed["phase_seconds"].keys() == reference["phase_seconds"].keys()
    a, b = np.load(reference_dir / "curves.npz"), np.load(out / "curves.npz")
    assert sorted(a.files) == sorted(b.files)
    assert all(np.array_equal(a[k], b[k]) for k in a.files)
    assert OptionLibrary.load(out / "library").equals(OptionLibrary.load(reference_dir / "library"))


def test_resume_refuses_another_config_and_corrupted_checkpoints(tiny_run, tmp_path):
    reference_dir, _ = tiny_run
    out = tmp_path / "run"
    shutil.copytree(reference_dir, out)
    with pytest.raises(InputError, match="seeds: 2 -> 3"):
        pipeline.run(preset("quick", **{**TINY, "seeds": 3}), out, resume=True)
    curves = out / "checkpoints" / "task-02" / "q_learning" / "curves.npz"
    curves.write_bytes(curves.read_bytes()[:-7])
    with pytest.raises(InputError, match="corrupted checkpoint .*curves.npz"):
        pipeline.run(preset("quick", **TINY), out, resume=True)
    (out / "checkpoints" / "task-01" / "demos" / "done.json").write_text("{not json")
    with pytest.raises(InputError, match="corrupted checkpoint .*done.json"):
        pipeline.run(preset("quick", **TINY), out, resume=True)
    with pytest.raises(InputError, match="holds no curriculum checkpoints"):
        pipeline.run(preset("quick", **TINY), tmp_path / "empty", resume=True)


def test_resume_refuses_an_edited_data_record(tiny_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(tiny_run[0], out)
    done = out / "checkpoints" / "task-02" / "demos" / "done.json"
    record = json.loads(done.read_text())
    record["data"]["mean_demonstration_length"] = 99
    done.write_text(json.dumps(record, indent=2))
    with pytest.raises(
        InputError,
        match="corrupted checkpoint .*task-02/demos/done.json: its record does not match",
    ):
        pipeline.run(preset("quick", **TINY), out, resume=True)


def test_phases_made_under_another_config_are_refused(tiny_run, tmp_path):
    other = preset("quick", **{**TINY, "seeds": 3})
    out = tmp_path / "run"
    # run.json of the other config beside task 1's phases of this one (e.g. copied in)
    Checkpoints(out / "checkpoints", to_jsonable(other), resume=False)
    shutil.copytree(tiny_run[0] / "checkpoints" / "task-01", out / "checkpoints" / "task-01")
    with pytest.raises(InputError) as refused:
        pipeline.run(other, out, resume=True)
    message = str(refused.value)
    assert "task-01/demos: this phase was computed under another config" in message
    assert "delete" in message and "--out" in message and len(message.splitlines()) == 1


@pytest.mark.parametrize("resume", [False, True])
def test_phases_without_run_json_are_not_reused_by_a_run_with_other_settings(
    tiny_run, tmp_path, resume
):
    out = tmp_path / "run"
    shutil.copytree(tiny_run[0], out)
    (out / "checkpoints" / "run.json").unlink()
    with pytest.raises(InputError, match="holds finished phases but no run.json"):
        pipeline.run(preset("quick", **{**TINY, "seeds": 3}), out, resume=resume)
    assert not (out / "checkpoints" / "run.json").exists()


def test_a_lost_ctrl_c_stops_the_run_before_the_next_phase_is_committed(tmp_path, monkeypatch):
    def segment_losing_a_ctrl_c(*args, **kwargs):
        lose_an_interrupt()  # as if in JAX's gc callback: the run goes on to the phase's end
        return stand_in_segment(*args, **kwargs)

    monkeypatch.setattr(pipeline, "segment", segment_losing_a_ctrl_c)
    out = tmp_path / "run"
    config = preset("quick", **{**TINY, "tasks": TASKS[:1], "sensitivity": False})
    with signals.handle_signals(), pytest.raises(KeyboardInterrupt):
        pipeline.run(config, out)
    checkpoints = out / "checkpoints"
    assert (checkpoints / "task-01" / "q_learning" / "done.json").is_file()
    assert not (checkpoints / "task-01" / "npbrs").exists()
    assert not list(checkpoints.rglob("*.tmp")) and not (out / "results.json").exists()


def test_a_lost_ctrl_c_stops_a_resumed_run_at_its_first_phase(tiny_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(tiny_run[0], out)
    curriculum = pipeline.Curriculum(preset("quick", **TINY), out, resume=True)
    with signals.handle_signals(), pytest.raises(KeyboardInterrupt):
        lose_an_interrupt()
        curriculum.run()
    assert curriculum.resumed == []


def test_another_password_is_typed_by_the_demonstrations(tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, "segment", stand_in_segment)
    config = preset(
        "quick",
        tasks=("task 5",),
        password="B-C-A",
        seeds=1,
        sensitivity=False,
        **{
            "learner.episodes": 20,
            "demonstrations.teacher_episodes": 1500,
            "demonstrations.demos": 5,
            "npbrs.max_skills": 4,
            "metrics.num_resamples": 50,
        },
    )
    results = pipeline.run(config, tmp_path / "bca")
    assert results["config"]["password"] == "BCA"
    assert results["env"]["params"]["password"] == "BCA"
    assert results["tasks"][0]["optimal_steps"] == 17.0
    demos = np.load(tmp_path / "bca" / "checkpoints" / "task-01" / "demos" / "demonstrations.npz")
    actions = demos["actions"][0, : demos["lengths"][0]]
    typed = [int(a) for a in actions if a >= 5]  # 5, 6, 7: input A, B, C
    assert typed == [6, 7, 5]


# ------------------------------------------------------------------------------- the CLI


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--preset", "huge"], "invalid choice: 'huge'"),
        (["--task", "task 9"], "undefined task 'task 9'"),
        (["--task", "moon->top-left"], "unknown position"),
        (["--seeds", "0"], "seeds must be an integer in [1, 100], got 0"),
        (["--seeds", "100000000000000000000"], "seeds must be an integer in [1, 100]"),
        (["--episodes", str(10**20)], "learner.episodes must be an integer in [1, 100000]"),
        (["--episodes", "1"], "learner.episodes must be at least 2"),
        (["--set", "discount=0.95"], "unknown key 'discount' (now 'learner.discount')"),
        (["--set", "npbrs.chain=2"], "unknown key 'npbrs.chain'; valid keys: tasks, "),
        (["--max-steps", "10001"], "max_steps must be an integer in [1, 10000]"),
        (["--seed", str(2**32)], "seed must be an integer in [0, 4294967295]"),
        (["--demos", "5001"], "demos must be an integer in [1, 5000]"),
        (["--chains", "65"], "chains must be an integer in [1, 64]"),
        (["--samples", "10001"], "samples must be an integer in [1, 10000]"),
        (["--max-sweeps", str(10**20)], "max_sweeps must be an integer in [1, 10000]"),
        (["--split-merge", "-1"], "split_merge must be an integer in [0, 1000]"),
        (["--iterative-start", "warm"], "iterative_start must be one of new-skill, known-skills"),
        (["--learner", "sarsa"], "learner must be one of"),
        (["--initiation-reach", "2"], "initiation_reach must be null or a probability"),
        (["--initiation-reach", "often"], "expected a probability in (0, 1] or 'off'"),
    ],
)
def test_cli_bad_input_prints_one_line_and_exits_2(argv, message, tmp_path, capsys):
    assert main(["curriculum", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []  # refused before anything is written


def test_every_count_is_bounded_and_its_bounds_are_in_the_help(capsys):
    for name, (low, high) in BOUNDS.items():
        for value in (low - 1, high + 1):
            with pytest.raises(
                InputError,
                match=rf"^{name} must be an integer in \[{low}, "
                rf"{high}\], got {value}$",
            ):
                preset("quick", **{"npbrs.until_rhat": None, name: value})
    assert main(["curriculum", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "learner seeds per arm (1 to 100;" in text
    assert "NPBRS chains (1 to 64;" in text and "episode cap (1 to 10,000;" in text


def test_cli_resume_with_another_config_or_a_corrupted_checkpoint_exits_2(
    tiny_run, tmp_path, capsys
):
    out = tmp_path / "run"
    shutil.copytree(tiny_run[0], out)
    assert main(["curriculum", "--out", str(out), *TINY_ARGS[:-2], "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "another config" in err and "tasks:" in err and len(err.splitlines()) == 1
    Checkpoints(tmp_path / "fresh" / "checkpoints", to_jsonable(preset("quick")), resume=False)
    assert main(["curriculum", "--out", str(tmp_path / "fresh"), "--seeds", "7", "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "seeds: 3 -> 7" in err and len(err.splitlines()) == 1
    library = out / "checkpoints" / "task-01" / "options" / "library" / "library.npz"
    library.write_bytes(b"garbage")
    assert main(["curriculum", "--out", str(out), *TINY_ARGS, "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()  # progress lines, then the error
    assert "corrupted checkpoint" in err[-1] and sum("error" in line for line in err) == 1


def test_cli_resume_of_an_older_flat_config_is_refused_in_one_line(tmp_path, capsys):
    flat = {
        "tasks": list(DEFAULT_TASKS),
        "seeds": 3,
        "discount": 0.9,
        "chains": 4,
        "demos": 10,
        "episodes": 1500,
        "options": to_jsonable(preset("quick").options),
    }
    Checkpoints(tmp_path / "old" / "checkpoints", flat, resume=False)
    assert main(["curriculum", "--out", str(tmp_path / "old"), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "another npbrs version" in err
    assert "(chains, demos, discount, episodes)" in err and "another --out" in err


def test_a_config_comes_back_from_its_json(tiny_run):
    _, results = tiny_run
    config = CurriculumConfig.from_json(json.loads(json.dumps(results["config"])))
    assert config == preset("quick", **TINY)
    assert set(results["config"]["npbrs"]) >= {"chains", "until_rhat", "reward_features"}
    with pytest.raises(InputError, match="unknown setting.*discount"):
        CurriculumConfig.from_json({**results["config"], "discount": 0.9})


def test_cli_ctrl_c_keeps_checkpoints_and_says_how_to_resume(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(pipeline, "segment", interrupting_segment(2))
    out = tmp_path / "run"
    assert main(["curriculum", "--out", str(out), *TINY_ARGS, "--no-sensitivity"]) == 130
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert "interrupted" in last and "--resume" in last and "--no-sensitivity" in last
    assert (out / "checkpoints" / "task-01" / "options_after" / "done.json").is_file()
    monkeypatch.setattr(pipeline, "segment", stand_in_segment)
    assert main(["curriculum", "--out", str(out), *TINY_ARGS, "--no-sensitivity", "--resume"]) == 0
    printed = capsys.readouterr()
    assert "done (checkpoint)" in printed.err
    assert "reduction in samples to threshold" in printed.out
    results = json.loads((out / "results.json").read_text())
    assert results["sensitivity"] is None and results["num_options_per_task"] == [1, 2, 3]


# ---------------------------------------------------------------------- real NPBRS (slow)


@pytest.mark.slow
def test_real_npbrs_curriculum_resumed_after_ctrl_c_in_task_2(tmp_path, monkeypatch):
    config = preset(
        "quick",
        **{**TINY, "tasks": TASKS[:2], "npbrs.warmup": 2, "npbrs.samples": 2, "sensitivity": False},
    )
    reference = pipeline.run(config, tmp_path / "a")
    real = pipeline.segment
    calls = [0]

    def segment_then_ctrl_c(*args, **kwargs):
        calls[0] += 1
        if calls[0] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "segment", segment_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(config, tmp_path / "b")
    monkeypatch.setattr(pipeline, "segment", real)
    resumed = pipeline.run(config, tmp_path / "b", resume=True)
    assert without_wall_times(resumed) == without_wall_times(reference)
