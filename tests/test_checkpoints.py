"""The curriculum's phase checkpoints (`npbrs.curriculum.checkpoint.Checkpoints`) alone.

Everything a phase hands on -- its files and its data record -- is verified on reading, and
so is the config it was computed under; phase folders without a run.json are refused;
staging folders of a killed run go when the checkpoints are next opened; and a phase is
never committed after a signal, even one whose KeyboardInterrupt was lost. The same through
the pipeline is in tests/test_curriculum.py.
"""

import hashlib
import json
import shutil
import signal

import numpy as np
import pytest

from npbrs import signals
from npbrs.curriculum.checkpoint import SCHEMA_VERSION, Checkpoints
from npbrs.errors import InputError

CONFIG = {"seeds": 2, "tasks": ["a", "b"]}
OTHER = {"seeds": 3, "tasks": ["a", "b"]}
KEY = "task-01/q_learning"


def _writer(folder):
    np.savez(folder / "curves.npz", steps=np.arange(4))
    return {"seeds": [1, 2], "mean_demonstration_length": 12.0, "missing": float("nan")}


@pytest.fixture
def written(tmp_path):
    root = tmp_path / "checkpoints"
    checkpoints = Checkpoints(root, CONFIG, resume=False)
    checkpoints.write(KEY, _writer)
    return root


def _edit_done(folder, edit):
    done = folder / "done.json"
    record = json.loads(done.read_text())
    edit(record)
    done.write_text(json.dumps(record, indent=2))


def test_a_phase_reads_back_its_data_and_files(written):
    folder, data = Checkpoints(written, CONFIG, resume=True).read(KEY)
    assert data == {"seeds": [1, 2], "mean_demonstration_length": 12.0, "missing": None}
    assert np.load(folder / "curves.npz")["steps"].tolist() == [0, 1, 2, 3]
    assert Checkpoints(written, CONFIG, resume=True).finished() == [KEY]


def test_edited_data_in_done_json_is_refused(written):
    _edit_done(written / KEY, lambda r: r["data"].update(mean_demonstration_length=99))
    with pytest.raises(
        InputError,
        match=r"corrupted checkpoint .*q_learning/done.json: its "
        r"record does not match .*delete .*q_learning",
    ):
        Checkpoints(written, CONFIG, resume=True).read(KEY)


def test_a_file_and_its_recorded_hash_edited_together_are_refused(written):
    curves = written / KEY / "curves.npz"
    np.savez(curves, steps=np.zeros(4))
    digest = hashlib.sha256(curves.read_bytes()).hexdigest()
    _edit_done(written / KEY, lambda r: r["files"].update({"curves.npz": digest}))
    with pytest.raises(InputError, match="record does not match"):
        Checkpoints(written, CONFIG, resume=True).read(KEY)


def test_a_phase_computed_under_another_config_is_refused(written, tmp_path):
    other = tmp_path / "other"
    checkpoints = Checkpoints(other, OTHER, resume=False)
    shutil.copytree(written / "task-01", other / "task-01")
    with pytest.raises(InputError) as refused:
        checkpoints.read(KEY)
    message = str(refused.value)
    assert str(other / KEY) in message and "another config" in message
    assert "delete" in message and "--out" in message and len(message.splitlines()) == 1


def test_a_phase_record_under_another_phase_name_is_refused(written):
    shutil.copytree(written / KEY, written / "task-02" / "q_learning")
    with pytest.raises(
        InputError, match="record of phase 'task-01/q_learning', not 'task-02/q_learning'"
    ):
        Checkpoints(written, CONFIG, resume=True).read("task-02/q_learning")


@pytest.mark.parametrize("resume", [False, True])
def test_phases_without_run_json_are_refused_under_any_config(written, resume):
    (written / "run.json").unlink()
    for config in (CONFIG, OTHER):
        with pytest.raises(InputError, match="holds finished phases but no run.json.*delete"):
            Checkpoints(written, config, resume=resume)
    assert not (written / "run.json").exists()  # a refused open writes nothing


def test_checkpoints_of_the_old_schema_are_refused(written):
    run_file = written / "run.json"
    run = json.loads(run_file.read_text())
    run_file.write_text(json.dumps({**run, "schema_version": 1}))
    with pytest.raises(
        InputError,
        match=f"checkpoints of schema version 1, from another npbrs "
        f"version \\(this one reads {SCHEMA_VERSION}\\)",
    ):
        Checkpoints(written, CONFIG, resume=True)
    run_file.write_text(json.dumps({**run, "format": "something else"}))
    with pytest.raises(InputError, match="not the checkpoints of a curriculum run"):
        Checkpoints(written, CONFIG, resume=True)
    run_file.write_text(json.dumps(run))
    _edit_done(
        written / KEY, lambda r: [r.pop(k) for k in ("schema_version", "digest", "config_digest")]
    )
    with pytest.raises(InputError, match="q_learning: a phase checkpoint of schema version 1"):
        Checkpoints(written, CONFIG, resume=True).read(KEY)


def test_stale_staging_folders_are_removed_when_the_checkpoints_are_opened(written):
    stale = written / "task-01" / ".q_learning.abc.tmp"
    stale.mkdir()
    (stale / "curves.npz").write_bytes(b"half")
    (written / "task-02").mkdir()
    committed_late = written / "task-02" / ".npbrs.x1.tmp"  # killed between done.json and
    committed_late.mkdir()  # the rename
    (committed_late / "done.json").write_text("{}")
    (written / ".run.json.q2w.tmp").write_text("")
    checkpoints = Checkpoints(written, CONFIG, resume=True)
    assert not stale.exists() and not committed_late.exists()
    assert not (written / ".run.json.q2w.tmp").exists()
    assert checkpoints.finished() == [KEY] and checkpoints.read(KEY)[1]["seeds"] == [1, 2]


def test_a_new_run_removes_stale_staging_folders_and_counts_them_as_no_phase(tmp_path):
    root = tmp_path / "checkpoints"
    stale = root / "task-01" / ".demos.abc.tmp"
    stale.mkdir(parents=True)
    (stale / "done.json").write_text("{}")
    Checkpoints(root, CONFIG, resume=False)
    assert not stale.exists() and (root / "run.json").is_file()


def lose_an_interrupt():
    """Send SIGTERM and swallow its KeyboardInterrupt, as JAX's gc callback can. (SIGTERM
    takes Ctrl-C's path; pytest-xdist workers ignore SIGINT, which `npbrs.signals` respects.)"""
    try:
        signal.raise_signal(signal.SIGTERM)
    except KeyboardInterrupt:
        pass


def test_no_phase_is_committed_after_a_signal_whose_interrupt_was_lost(tmp_path):
    checkpoints = Checkpoints(tmp_path / "checkpoints", CONFIG, resume=False)

    def writer(folder):
        data = _writer(folder)
        lose_an_interrupt()
        return data

    with signals.handle_signals(), pytest.raises(KeyboardInterrupt):
        checkpoints.write(KEY, writer)
    assert not checkpoints.done(KEY) and not list((tmp_path / "checkpoints").rglob("*.tmp"))
