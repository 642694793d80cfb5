"""Output folders as units (`npbrs.folders`) and signals that are never lost (`npbrs.signals`).

Each test here would fail under the old writers: a folder written file by file, a fixed
temporary name, no lock, Python's default SIGINT handling.
"""

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from interrupt import FROM_A_TERMINAL
from npbrs import folders, signals
from npbrs.errors import InputError
from npbrs.folders import MARKER, claim, output_folder
from npbrs.io import atomic_save_npz, atomic_write_json, atomic_write_text


def _write_set(path, tag, command="segment"):
    with output_folder(path, command=command) as staging:
        atomic_write_text(staging / "a.txt", tag)
        atomic_write_json(staging / "b.json", {"tag": tag})


def _contents(path):
    return {p.name: p.read_text() for p in sorted(path.iterdir()) if p.name != MARKER}


def _hidden_beside(path):
    return sorted(p.name for p in path.parent.iterdir() if p.name.startswith("."))


def test_a_result_set_appears_whole_and_replaces_the_old_one_whole(tmp_path):
    out = tmp_path / "seg"
    _write_set(out, "old")
    assert _contents(out) == {"a.txt": "old", "b.json": '{\n  "tag": "old"\n}\n'}
    assert json.loads((out / MARKER).read_text())["command"] == "segment"
    (out / "stale-from-an-older-run.txt").write_text("x")
    _write_set(out, "new")
    assert set(_contents(out)) == {"a.txt", "b.json"}  # a unit: nothing of the old set stays
    assert (out / "a.txt").read_text() == "new"
    assert _hidden_beside(out) == []  # no staging folder, no lock file left


def test_a_failed_block_leaves_the_old_results_or_nothing(tmp_path):
    out = tmp_path / "a" / "b" / "seg"
    with pytest.raises(RuntimeError), output_folder(out, command="segment") as staging:
        atomic_write_text(staging / "a.txt", "half")
        raise RuntimeError("the sampler failed")
    assert not (tmp_path / "a").exists()  # the parents it made are removed again
    _write_set(out, "old")
    with pytest.raises(KeyboardInterrupt), output_folder(out, command="segment") as staging:
        atomic_write_text(staging / "a.txt", "half")
        raise KeyboardInterrupt
    assert (out / "a.txt").read_text() == "old"
    assert _hidden_beside(out) == []


def test_a_full_disk_is_one_error_naming_the_result_and_the_old_results_stay(tmp_path, monkeypatch):
    out = tmp_path / "seg"
    _write_set(out, "old")

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("numpy.savez", full)
    with pytest.raises(InputError) as err, output_folder(out, command="segment") as staging:
        atomic_write_text(staging / "a.txt", "new")
        atomic_save_npz(staging / "state.npz", x=[1])
    message = str(err.value)
    assert str(out / "state.npz") in message and "No space left on device" in message
    assert "staging" not in message and ".tmp" not in message
    assert (out / "a.txt").read_text() == "old"
    assert _hidden_beside(out) == []


def test_a_foreign_or_other_commands_folder_is_refused_not_replaced(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("years of work")
    with pytest.raises(InputError, match="not empty and is not an `npbrs segment` result"):
        _write_set(home, "x")
    assert (home / "thesis.tex").read_text() == "years of work"
    _write_set(tmp_path / "data", "demos", command="synth")
    with pytest.raises(InputError, match="holds the results of `npbrs synth`"):
        _write_set(tmp_path / "data", "x")
    (tmp_path / "empty").mkdir()
    _write_set(tmp_path / "empty", "fine")  # an empty folder is anyone's
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="exists and is not a directory"):
        _write_set(tmp_path / "file", "x")


def test_through_a_symlink_the_target_is_replaced_and_the_link_kept(tmp_path):
    target = tmp_path / "real"
    _write_set(target, "old")
    link = tmp_path / "link"
    link.symlink_to(target)
    _write_set(link, "new")
    assert link.is_symlink() and (target / "a.txt").read_text() == "new"


HOLDER = textwrap.dedent("""
    import sys, time
    from npbrs.folders import claim
    with claim(sys.argv[1]):
        print("held", flush=True)
        time.sleep(60)
""")


def test_a_second_writer_is_refused_at_once_while_the_first_holds_the_folder(tmp_path):
    out = tmp_path / "seg"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(out)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        started = time.monotonic()
        with pytest.raises(InputError, match=rf"another npbrs process \(pid {holder.pid}\)"):
            _write_set(out, "second")
        assert time.monotonic() - started < 5  # refused, not queued
        assert not out.exists()
    finally:
        holder.kill()
        holder.communicate()
    _write_set(out, "after")  # the dead holder's lock went with it
    assert (out / "a.txt").read_text() == "after"


def test_claims_are_reentrant_within_a_process(tmp_path):
    out = tmp_path / "cmp"
    with claim(out):  # a command claims early ...
        _write_set(out, "x", command="compare")  # ... and a library function writes later
    assert (out / "a.txt").read_text() == "x"


KILLED_BETWEEN_RENAMES = textwrap.dedent("""
    import os, signal, sys
    from npbrs import folders
    from npbrs.io import atomic_write_text

    folders._exchange = lambda a, b: False  # the fallback of two renames
    rename = folders.Path.rename

    def rename_then_die(self, target):
        rename(self, target)
        if str(target).endswith("-old"):  # the old set is moved aside; the new not yet in
            os.kill(os.getpid(), signal.SIGKILL)

    folders.Path.rename = rename_then_die
    with folders.output_folder(sys.argv[1], command="segment") as staging:
        atomic_write_text(staging / "a.txt", "new")
""")


def test_leftovers_of_killed_runs_are_removed_or_repaired_by_the_next_claim(tmp_path):
    out = tmp_path / "seg"
    _write_set(out, "old")
    stale = tmp_path / ".seg.staging-killed"
    stale.mkdir()
    (stale / "a.txt").write_text("half")
    with claim(out):
        pass
    assert not stale.exists() and (out / "a.txt").read_text() == "old"
    # Without an atomic exchange, a kill between the two renames leaves no --out but the
    # complete new set in its staging folder: the next claim puts it in place.
    killed = subprocess.run([sys.executable, "-c", KILLED_BETWEEN_RENAMES, str(out)])
    assert killed.returncode == -signal.SIGKILL and not out.exists()
    with claim(out):
        pass
    assert (out / "a.txt").read_text() == "new" and _hidden_beside(out) == []


def test_the_two_rename_fallback_replaces_the_folder(tmp_path, monkeypatch):
    monkeypatch.setattr(folders, "_exchange", lambda a, b: False)
    out = tmp_path / "seg"
    _write_set(out, "old")
    _write_set(out, "new")
    assert (out / "a.txt").read_text() == "new" and _hidden_beside(out) == []


def test_atomic_files_name_the_file_asked_for_when_they_fail(tmp_path):
    (tmp_path / "isdir.png").mkdir()
    with pytest.raises(IsADirectoryError) as err:
        atomic_write_text(tmp_path / "isdir.png", "x")
    assert err.value.filename == str(tmp_path / "isdir.png")
    with pytest.raises(FileNotFoundError) as err:
        atomic_write_text(tmp_path / "missing" / "x.txt", "x")
    assert err.value.filename == str(tmp_path / "missing" / "x.txt")


# ---------------------------------------------------------------------------------- signals


def _swallowing_callback():
    """Like JAX's gc callback: whatever it raises is printed and ignored. (SIGTERM: pytest-xdist
    workers are started with SIGINT ignored, which `handle_signals` respects.)"""
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.5)  # the handler runs here and raises KeyboardInterrupt
    except BaseException:
        pass


def test_an_interrupt_swallowed_by_a_callback_is_raised_at_the_next_check():
    before = signal.getsignal(signal.SIGTERM)
    with signals.handle_signals():
        _swallowing_callback()
        assert signals.interrupted_by() == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):
            signals.raise_if_interrupted()
        signals.acknowledge()  # turned into a result: later checks pass
        signals.raise_if_interrupted()
        assert signals.exit_status() == 143
    assert signal.getsignal(signal.SIGTERM) is before  # restored
    signals.raise_if_interrupted()  # outside the block: nothing recorded


def test_an_unacknowledged_signal_keeps_the_old_results(tmp_path):
    out = tmp_path / "seg"
    _write_set(out, "old")
    with signals.handle_signals():
        with pytest.raises(KeyboardInterrupt), output_folder(out, command="segment") as staging:
            atomic_write_text(staging / "a.txt", "new")
            _swallowing_callback()  # the run went on; the commit must not
    assert (out / "a.txt").read_text() == "old"


SIGNALLED = FROM_A_TERMINAL + textwrap.dedent("""
    import os, signal, sys, time
    from npbrs.cli import main
    import npbrs.commands.tasks as tasks

    def run(args):
        print("running", flush=True)
        time.sleep(30)
        return 0

    tasks.run = run
    sys.exit(main(["tasks"]))
""")


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_the_command_exits_128_plus_the_signal_with_one_line(signum, status):
    child = subprocess.Popen(
        [sys.executable, "-c", SIGNALLED], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert child.stdout.readline().strip() == "running"
    child.send_signal(signum)
    _, err = child.communicate(timeout=60)
    assert child.returncode == status
    assert err == "npbrs tasks: interrupted; no results were written\n"


SECOND = FROM_A_TERMINAL + textwrap.dedent("""
    import os, signal, sys, time
    from npbrs.cli import main
    import npbrs.commands.tasks as tasks

    def run(args):
        try:
            print("running", flush=True)
            time.sleep(30)
        finally:  # a slow cleanup: a second Ctrl-C must not wait for it
            print("cleaning", flush=True)
            time.sleep(30)
        return 0

    tasks.run = run
    sys.exit(main(["tasks"]))
""")


def test_a_second_ctrl_c_ends_the_process_at_once():
    child = subprocess.Popen(
        [sys.executable, "-c", SECOND], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert child.stdout.readline().strip() == "running"
    child.send_signal(signal.SIGINT)
    assert child.stdout.readline().strip() == "cleaning"
    started = time.monotonic()
    child.send_signal(signal.SIGINT)
    child.communicate(timeout=20)
    assert child.returncode == -signal.SIGINT and time.monotonic() - started < 10


def test_a_signal_during_a_deferred_step_is_recorded_not_raised():
    with signals.handle_signals():
        with signals.deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.2)  # the handler runs here: it must not raise
        assert signals.interrupted_by() == signal.SIGTERM and signals.exit_status() == 143
        signals.raise_if_interrupted()  # the step finished: nothing left to stop
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # a second one ends it


LATE = FROM_A_TERMINAL + textwrap.dedent("""
    import atexit, os, signal, sys, time

    def late():  # Ctrl-C while the interpreter shuts down (e.g. in JAX's exit handler)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)

    atexit.register(late)
    sys.argv = ["npbrs", "tasks", "--json"]
    from npbrs.cli import console_main
    console_main()
""")


def test_a_ctrl_c_during_exit_ends_the_process_quietly():
    done = subprocess.run([sys.executable, "-c", LATE], capture_output=True, text=True, timeout=60)
    assert done.returncode == -signal.SIGINT and done.stderr == ""


IGNORED = textwrap.dedent("""
    import os, signal, sys, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # as for a background job or nohup
    from npbrs import signals
    with signals.handle_signals():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)
        print(signals.interrupted_by(), signal.getsignal(signal.SIGINT) is signal.SIG_IGN)
""")


def test_a_signal_the_process_ignores_stays_ignored():
    done = subprocess.run(
        [sys.executable, "-c", IGNORED], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0 and done.stdout.split() == ["None", "True"], done.stderr
