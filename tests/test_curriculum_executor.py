"""`npbrs curriculum` on executors: the learning arms' seeds in a process pool or on Ray.

First the property the design rests on: `train_seeds` on a chunk of seeds gives bitwise
the curves those seeds get inside a larger vmapped batch. Then a tiny curriculum (the
stand-in for NPBRS of tests/test_curriculum.py; two four-rooms tasks, with the
sensitivity table) run serially and on a pool of 2 processes: the results and every
curve are identical; and a run resumes on another executor (the executor is not part of
the config a resume checks). The same on Ray, after an interruption, is a slow test.
"""

import numpy as np
import pytest

from npbrs.cli import main
from npbrs.curriculum import pipeline
from npbrs.curriculum.config import CurriculumConfig, preset, resolve_task
from npbrs.envs import make_four_rooms, make_mdp
from npbrs.executors import make_executor
from npbrs.overrides import config_keys
from npbrs.rl import LearnerConfig, train_seeds
from npbrs.rl.hallway import hallway_options
from npbrs.runner import seed_chunks
from test_curriculum import (
    TASKS,
    TINY,
    TINY_FLAGS,
    interrupting_segment,
    stand_in_segment,
    without_wall_times,
)

CONFIG = preset("quick", **{**TINY, "tasks": TASKS[:2]})
ARGS = TINY_FLAGS + [a for t in TASKS[:2] for a in ("--task", t)]


def test_train_seeds_on_chunks_equals_the_seeds_in_one_batch():
    domain = make_four_rooms()
    mdp = make_mdp(domain, resolve_task(domain, TASKS[2], 200), 200)
    # Intra-option learning with options: the update that touches the most of the table.
    config = LearnerConfig(episodes=25, learning_rate=0.5, learner="intra-option")
    options = hallway_options(domain)
    seeds = [101, 7, 123456, 42]
    whole = train_seeds(seeds, mdp, options, config)
    chunks = [train_seeds(chunk, mdp, options, config) for chunk in seed_chunks(seeds, 2)]
    for name in whole._fields:
        joined = np.concatenate([np.asarray(getattr(c, name)) for c in chunks])
        assert np.array_equal(np.asarray(getattr(whole, name)), joined), name


def test_seed_chunks_are_contiguous_and_cover_every_seed():
    assert seed_chunks([1, 2, 3, 4, 5], 2) == [[1, 2], [3, 4, 5]]
    assert seed_chunks([1, 2], 8) == [[1], [2]]
    assert seed_chunks([1, 2, 3], 1) == [[1, 2, 3]]


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "run"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(pipeline, "segment", stand_in_segment)
        results = pipeline.run(CONFIG, out)  # the default: serial, in this process
    return out, results


def _same_run(out, reference_dir, results, reference) -> None:
    assert without_wall_times(results) == without_wall_times(reference)
    a, b = np.load(reference_dir / "curves.npz"), np.load(out / "curves.npz")
    assert sorted(a.files) == sorted(b.files) and len(a.files) == 14
    assert all(np.array_equal(a[k], b[k]) for k in a.files)
    for phase in (
        "task-01/q_learning",
        "task-02/options_before",
        "task-02/options_after",
        "task-02/sensitivity-q_learning-q_init=-10",
        "task-02/sensitivity-options-q_init=-10-intra-option",
    ):
        x = np.load(reference_dir / "checkpoints" / phase / "curves.npz")
        y = np.load(out / "checkpoints" / phase / "curves.npz")
        assert np.array_equal(x["steps"], y["steps"]) and x["steps"].dtype == y["steps"].dtype
        assert np.array_equal(x["returns"], y["returns"])


# Slow (fresh worker processes compile every learner again); the default run keeps the
# chunked-seeds identity below and tests/test_executors.py's process-pool check.
@pytest.mark.slow
def test_process_pool_gives_the_serial_results_exactly(serial_run, tmp_path, monkeypatch, capsys):
    reference_dir, reference = serial_run
    monkeypatch.setattr(pipeline, "segment", stand_in_segment)
    with make_executor("local", 2) as executor:
        results = pipeline.run(CONFIG, tmp_path / "run", executor=executor, progress=True)
    err = capsys.readouterr().err
    # Task 2's arms without its NPBRS run at once; so do the sensitivity cells.
    assert (
        f"[task 2/2 {TASKS[1]}] q_learning, options_before: 2 jobs of seeds on a pool "
        "of 2 processes"
    ) in err
    assert "sensitivity-options-q_init=-10-intra-option: 7 jobs of seeds" in err
    _same_run(tmp_path / "run", reference_dir, results, reference)


def test_a_serial_run_resumes_on_another_executor(serial_run, tmp_path, capsys):
    """The executor is no part of the config --resume checks (the pool starts only if a
    phase is left to run: here none is)."""
    import json
    import shutil

    reference_dir, _ = serial_run
    out = tmp_path / "run"
    shutil.copytree(reference_dir, out)
    (out / "results.json").unlink()
    assert main(["curriculum", "--out", str(out), *ARGS, "--resume", "--workers", "2"]) == 0
    assert "done (checkpoint)" in capsys.readouterr().err
    _same_run(
        out,
        reference_dir,
        json.loads((out / "results.json").read_text()),
        json.loads((reference_dir / "results.json").read_text()),
    )


@pytest.mark.slow
def test_ray_after_a_resume_gives_the_serial_results(serial_run, tmp_path, monkeypatch, capsys):
    """Interrupted on a pool during task 2's NPBRS, resumed on a local Ray instance."""
    reference_dir, reference = serial_run
    out = tmp_path / "run"
    monkeypatch.setattr(pipeline, "segment", interrupting_segment(2))  # NPBRS of task 2
    with make_executor("local", 2) as executor, pytest.raises(KeyboardInterrupt):
        pipeline.run(CONFIG, out, executor=executor)
    assert (out / "checkpoints" / "task-02" / "options_before" / "done.json").is_file()
    assert not (out / "checkpoints" / "task-02" / "npbrs").exists()
    monkeypatch.setattr(pipeline, "segment", stand_in_segment)
    with make_executor("ray", 2) as executor:
        results = pipeline.run(CONFIG, out, resume=True, executor=executor, progress=True)
    assert "4 jobs of seeds on a local Ray instance (2 CPUs)" in capsys.readouterr().err
    _same_run(out, reference_dir, results, reference)


def test_resume_command_keeps_the_executor_options():
    from npbrs.cli import build_parser
    from npbrs.commands.curriculum import resume_command

    args = build_parser().parse_args(
        [
            "curriculum",
            "--out",
            "o",
            "--initiation-reach",
            "off",
            "--executor",
            "ray",
            "--workers",
            "3",
            "--address",
            "head:6379",
        ]
    )
    assert resume_command(args).endswith(
        "--initiation-reach off --executor ray --workers 3 --address head:6379 --resume"
    )
    # Where a run's seeds run is no part of the config that --resume compares.
    assert not {"executor", "workers", "address"} & {
        key.rsplit(".", 1)[-1] for key in config_keys(CurriculumConfig)
    }
