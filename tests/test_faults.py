"""Fault injection: SIGINT and SIGKILL at several points of `npbrs segment`'s writes.

Each fault runs the real command in a subprocess whose NPBRS sampling is replaced by a saved
result (the faults are about the writes, and the sampler would cost a compile per run), with
a real signal sent to itself at a chosen point: before the n-th file of the result set
reaches its place, or just after the staging folder was swapped in. Afterwards ``--out``
must hold exactly the complete old result set or the complete new one, never a mix.
"""

import hashlib
import json
import signal
import subprocess
import sys
import textwrap

import arviz as az
import numpy as np
import pytest

from interrupt import FROM_A_TERMINAL
from npbrs.cli import main
from npbrs.folders import MARKER
from synth_demos import synth_demos

DRIVER = FROM_A_TERMINAL + textwrap.dedent("""
    import os, signal, sys
    from npbrs import folders
    from npbrs.bphmm.segment import SegmentationResult
    from npbrs.cli import main
    import npbrs.commands.segment as command

    saved, point, signame, argv = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
    result = SegmentationResult.load(saved)
    command.segment = lambda *args, **kwargs: result  # the sampling is not under test
    fault = lambda: os.kill(os.getpid(), getattr(signal, signame))

    if point.startswith("file-"):  # before the n-th file of the set is renamed into place
        count, replace = [0], os.replace
        def counted(src, dst, *args, **kwargs):
            count[0] += 1
            if count[0] == int(point[5:]):
                fault()
            return replace(src, dst, *args, **kwargs)
        os.replace = counted
    elif point == "after-swap":  # the new set is in place, the old one not yet deleted
        exchange = folders._exchange
        def exchanged(a, b):
            done = exchange(a, b)
            fault()
            return done
        folders._exchange = exchanged
    sys.exit(main(argv))
""")

FILES = [
    "segments.json",
    "state.npz",
    "state.json",
    "posterior.nc",
    "demonstrations.npz",
    "traces.png",
    "change_points.png",
    "summary.json",
    MARKER,
]


def _fingerprint(path):
    """What a file says, without what differs between two runs of the same result (the
    wall times, the creation stamps of the netCDF and of the marker)."""
    if path.name == MARKER:
        return json.loads(path.read_text())["command"]
    if path.suffix == ".json":

        def strip(value):
            if isinstance(value, dict):
                return {k: strip(v) for k, v in value.items() if "seconds" not in k}
            return [strip(v) for v in value] if isinstance(value, list) else value

        return json.dumps(strip(json.loads(path.read_text())), sort_keys=True)
    if path.suffix == ".nc":
        idata = az.from_netcdf(path)
        return float(np.sum(idata.sample_stats["lp"].values))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _snapshot(folder):
    return {p.name: _fingerprint(p) for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Demonstrations and two complete result sets of different seeds (old and new)."""
    root = tmp_path_factory.mktemp("faults")
    demos = root / "demos.json"
    synth_demos(demos, skills=2, trajectories=4, length=12, seed=0)
    sets = {}
    for name, seed in (("old", "1"), ("new", "2")):
        assert (
            main(
                [
                    "segment",
                    str(demos),
                    "--env",
                    "four-rooms",
                    "--chains",
                    "2",
                    "--until-rhat",
                    "none",
                    "--samples",
                    "4",
                    "--warmup",
                    "2",
                    "--seed",
                    seed,
                    "--out",
                    str(root / name),
                ]
            )
            == 0
        )
        sets[name] = _snapshot(root / name)
    assert sorted(sets["old"]) == sorted(sets["new"]) == sorted(FILES)
    assert all(sets["old"][f] != sets["new"][f] for f in ("state.npz", "posterior.nc"))
    return root, demos, sets


def _fault(root, demos, point, signame, out):
    argv = [
        "segment",
        str(demos),
        "--env",
        "four-rooms",
        "--chains",
        "2",
        "--until-rhat",
        "none",
        "--samples",
        "4",
        "--warmup",
        "2",
        "--seed",
        "2",
        "--out",
        str(out),
    ]
    return subprocess.run(
        [sys.executable, "-c", DRIVER, str(root / "new"), point, signame, *argv],
        capture_output=True,
        text=True,
        timeout=300,
    )


# SIGINT's variant is slow (about 55 s); SIGKILL's, the harder fault, runs by default
@pytest.mark.parametrize("signame", [pytest.param("SIGINT", marks=pytest.mark.slow), "SIGKILL"])
def test_a_fault_at_any_point_leaves_the_old_set_or_the_new_set(runs, tmp_path, signame):
    root, demos, sets = runs
    out = tmp_path / "seg"
    # the new set as the fault runs write it (from the saved result, to this --out)
    assert _fault(root, demos, "none", signame, out).returncode == 0
    new = _snapshot(out)
    subprocess.run(["rm", "-r", str(out)], check=True)
    subprocess.run(["cp", "-r", str(root / "old"), str(out)], check=True)
    for point in ("file-1", "file-4", "file-8", "after-swap"):
        before = _snapshot(out)
        done = _fault(root, demos, point, signame, out)
        after = _snapshot(out)
        expected = "new" if point == "after-swap" else "before"
        assert after == (new if expected == "new" else before), (point, signame)
        if signame == "SIGINT" and point == "after-swap":
            # held back during the swap: the new set is in place, and the status says why
            # the run ended (128 + SIGINT)
            assert done.returncode == 130 and "wrote" in done.stdout, done.stderr
        elif signame == "SIGINT":
            assert done.returncode == 130, (point, done.stderr)
            # one line says so (after the progress lines), no traceback
            last = done.stderr.strip().splitlines()[-1]
            assert last == "npbrs segment: interrupted; no results were written", point
            assert "Traceback" not in done.stderr
            # the interrupted process cleaned up after itself
            assert sorted(p.name for p in tmp_path.iterdir()) == ["seg"], point
        else:
            assert done.returncode == -signal.SIGKILL, (point, done.stderr)
        if point == "after-swap":  # back to the old set for the next point
            subprocess.run(["rm", "-r", str(out)], check=True)
            subprocess.run(["cp", "-r", str(root / "old"), str(out)], check=True)
    # whatever the killed runs left beside --out goes with the next complete run
    assert _fault(root, demos, "none", signame, out).returncode == 0
    assert _snapshot(out) == new
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seg"]


PHASE_DRIVER = FROM_A_TERMINAL + textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    from npbrs.curriculum.checkpoint import Checkpoints
    from npbrs.io import atomic_write_text

    root, point, signame = sys.argv[1:4]
    checkpoints = Checkpoints(root, {"run": 1}, resume=Path(root, "run.json").exists())
    fault = lambda: os.kill(os.getpid(), getattr(signal, signame))

    def writer(folder):
        atomic_write_text(folder / "one.txt", "1")
        if point == "between-files":
            fault()
        atomic_write_text(folder / "two.txt", "2")
        return {"files": 2}

    rename = Path.rename
    def renamed(self, target):
        if point == "before-commit" and Path(target).name == "q_learning":
            fault()
        done = rename(self, target)
        if point == "after-commit" and Path(target).name == "q_learning":
            fault()
        return done

    Path.rename = renamed
    checkpoints.write("task-01/q_learning", writer)
""")


@pytest.mark.parametrize("signame", ["SIGINT", "SIGKILL"])
def test_a_fault_in_a_curriculum_phase_write_leaves_no_phase_or_the_whole_phase(tmp_path, signame):
    from npbrs.curriculum.checkpoint import Checkpoints

    key = "task-01/q_learning"
    for point in ("between-files", "before-commit", "after-commit"):
        root = tmp_path / point / "checkpoints"
        done = subprocess.run(
            [sys.executable, "-c", PHASE_DRIVER, str(root), point, signame],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode != 0, point
        if signame == "SIGINT":  # the interrupted write removed its staging folder
            assert not list((root / "task-01").glob(".*")), point
        reopened = Checkpoints(root, {"run": 1}, resume=True)  # removes a killed run's staging
        assert not list((root / "task-01").glob(".*")), point
        if point == "after-commit":
            folder, data = reopened.read(key)  # whole, and verified by its hashes
            assert data == {"files": 2} and (folder / "two.txt").read_text() == "2"
        else:
            assert not reopened.done(key) and reopened.finished() == [], point


def test_sigterm_during_real_sampling_keeps_the_draws_so_far_and_exits_143(runs, tmp_path):
    import os
    import time

    _, demos, _ = runs
    out = tmp_path / "seg"
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            FROM_A_TERMINAL + "from npbrs.cli import console_main; console_main()",
            "segment",
            str(demos),
            "--env",
            "four-rooms",
            "--chains",
            "2",
            "--until-rhat",
            "none",
            "--warmup",
            "0",
            "--samples",
            "100000",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    seen, deadline = b"", time.monotonic() + 600
    while b"sweeps/s" not in seen and time.monotonic() < deadline:  # a block of draws is done
        chunk = os.read(child.stderr.fileno(), 4096)
        if not chunk:
            break
        seen += chunk
    child.send_signal(signal.SIGTERM)
    stdout, _ = child.communicate(timeout=300)
    assert child.returncode == 143 and b"interrupted after" in stdout, seen[-500:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and 0 < summary["num_samples"] < 100000
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
