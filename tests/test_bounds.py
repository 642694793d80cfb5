"""Bounds on every number a command takes (issue 18, item 6), and NPBRS's memory guard.

A huge or non-finite value of any numeric option is refused while the arguments are
parsed: one line, exit 2, no output. ``diagnose`` takes no number; ``curriculum`` has its
own tests. The Python API refuses the same values with `InputError`.
"""

import argparse
import dataclasses
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from npbrs.bphmm import footprint
from npbrs.bphmm.state import NPBRSConfig
from npbrs.bphmm.synthetic import synthetic_demonstrations
from npbrs.cli import build_parser, main
from npbrs.commands.arguments import Bounded, CommaSeparated, count, number, seed
from npbrs.envs import free_running_mdp, make_domain
from npbrs.errors import InputError
from npbrs.executors import make_executor
from npbrs.experiments import compare, discover, hallway_options, protocol, reward_recovery
from npbrs.rl import LearnerConfig
from synth_demos import synth_demos

HUGE = "100000000000000000000"  # 10**20: an OverflowError, or hours, before the bounds

#: command -> the arguments it needs besides the bounded ones (OUT: the --out to check).
BASE = {
    "tasks": [],
    "hallway-options": ["--out", "OUT"],
    "reward-recovery": ["--out", "OUT"],
    "synth": ["--env", "four-rooms", "--out", "OUT/demos.npz"],
    "segment": ["demos.npz", "--env", "four-rooms", "--out", "OUT"],
    "discover": ["--out", "OUT"],
    "show-options": ["library", "--env", "four-rooms", "--out", "OUT/library.png"],
    "compare": ["demos.npz", "--env", "four-rooms", "--setting", "a", "--out", "OUT"],
    "protocol": ["--out", "OUT"],
}


def _subparsers():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def _numeric_options():
    """(command, flag, kind) of every numeric option of the commands of `BASE`."""
    found = []
    for name, command in _subparsers().items():
        if name not in BASE:
            continue
        for action in command._actions:
            if isinstance(action.type, Bounded | CommaSeparated):
                found.append((name, action.option_strings[-1], action.type))
    return found


NUMERIC = _numeric_options()


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("bounds") / "demos.npz"
    synth_demos(path, trajectories=4, length=6)
    return path


def test_every_numeric_option_is_bounded():
    """No ``type=int`` or ``type=float`` is left, so no number escapes the bounds."""
    for name, command in _subparsers().items():
        if name in BASE or name == "diagnose":
            for action in command._actions:
                assert action.type not in (int, float), (name, action.option_strings)
    assert len(NUMERIC) > 40


def _values(kind):
    if isinstance(kind, CommaSeparated):
        return [HUGE, "nan", ",".join(["0"] * (kind.most + 1))]
    if kind.integer:
        return [HUGE, "1e20", str(kind.low - 1)]
    return ["nan", "inf", "1e400"]


@pytest.mark.parametrize("command, flag, kind", NUMERIC, ids=[f"{c} {f}" for c, f, _ in NUMERIC])
def test_huge_values_fail_at_parsing(command, flag, kind, tmp_path, capsys):
    out = tmp_path / "out"
    base = [a.replace("OUT", str(out)) for a in BASE[command]]
    for value in _values(kind):
        assert main([command, *base, flag, value]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"npbrs {command}: error: argument {flag}: must be "), err
        assert err.count("\n") == 1 and "Traceback" not in err
        assert not out.exists()


@pytest.mark.parametrize("command, flag, kind", NUMERIC, ids=[f"{c} {f}" for c, f, _ in NUMERIC])
def test_help_states_the_bounds(command, flag, kind):
    action = next(a for a in _subparsers()[command]._actions if flag in a.option_strings)
    assert kind.bounds in action.help


def test_help_renders(capsys):
    for command in BASE:
        assert main([command, "--help"]) == 0
    text = capsys.readouterr().out
    assert "(default 4; 1-64)" in text and "0-4294967295" in text


def test_factories():
    assert count(1, 3)("3") == 3 and seed()(str(2**32 - 1)) == 2**32 - 1
    assert number(1.0, 2.0, low_open=True)("2") == 2.0
    for kind, text in (
        (count(1, 3), "4"),
        (count(1, 3), "2.0"),
        (seed(), str(2**32)),
        (number(1.0, 2.0, low_open=True), "1"),
        (number(0.0), "-inf"),
        (count(1, 3), "9" * 5000),
    ):
        with pytest.raises(argparse.ArgumentTypeError, match="must be"):
            kind(text)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["hallway-options", "--seed", "4294967295", "--seeds", "2"], "pass SEED_MAX"),
        (
            [
                "synth",
                "--env",
                "four-rooms",
                "--trajectories",
                "100000",
                "--length",
                "100000",
                "--out",
                "OUT/demos.npz",
            ],
            "at most 100,000,000 steps",
        ),
        (["protocol", "--seed", "4294967290", "--seeds", "10"], "pass SEED_MAX"),
        (["discover", "--seed", "4294967295", "--seeds", "1"], "pass SEED_MAX"),
    ],
)
def test_combined_bounds_fail_before_any_output(argv, message, tmp_path, capsys):
    out = tmp_path / "out"
    argv = [a.replace("OUT", str(out)) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not out.exists()


def test_compare_setting_values_are_bounded(demos, tmp_path, capsys):
    out = tmp_path / "out"
    for setting in (
        f"a:chains={HUGE}",
        f"a:max_skills={HUGE}",
        f"a:map_steps={HUGE}",
        f"a:max_skills_limit={HUGE}",
        f"a:split_merge_per_sweep={HUGE}",
    ):
        capsys.readouterr()
        assert (
            main(
                [
                    "compare",
                    str(demos),
                    "--env",
                    "four-rooms",
                    "--setting",
                    setting,
                    "--out",
                    str(out),
                ]
            )
            == 2
        )
        err = capsys.readouterr().err
        assert "--setting a:" in err and "must be an integer in" in err, err
        assert err.count("\n") == 1 and not out.exists()
    many = [arg for i in range(compare.MAX_SETTINGS + 1) for arg in ("--setting", f"s{i}")]
    assert main(["compare", str(demos), "--env", "four-rooms", *many, "--out", str(out)]) == 2
    assert f"at most {compare.MAX_SETTINGS} settings" in capsys.readouterr().err


@pytest.mark.parametrize(
    "make",
    [
        lambda: hallway_options.Config(seeds=10**20),
        lambda: hallway_options.Config(learner=LearnerConfig(episodes=10**20)),
        lambda: hallway_options.Config(max_steps=10**20),
        lambda: hallway_options.Config(seed=2**32),
        lambda: reward_recovery.Config(demonstrations=10**20),
        lambda: reward_recovery.Config(seed=10**20),
        lambda: discover.Config(
            demonstrations=dataclasses.replace(discover.Config().demonstrations, demos=10**20)
        ),
        lambda: dataclasses.replace(discover.Config().npbrs, warmup=10**20),
        lambda: protocol.Config(q_inits=(10**400,)),
        lambda: protocol.Config(q_inits=(0.0,) * (protocol.MAX_Q_INITS + 1)),
        lambda: protocol.Config(seeds=10**20),
        lambda: protocol.Config(episodes=10**20),
        lambda: NPBRSConfig(max_skills=10**20),
        lambda: NPBRSConfig(data_pool_size=10**20),
        lambda: compare.parse_setting(f"a:samples={HUGE}"),
        lambda: compare.check_run([compare.Setting("a")], 10**20, 0),
        lambda: make_executor("local", 10**20),
        lambda: synthetic_demonstrations(
            jax.random.key(0),
            free_running_mdp(make_domain("four-rooms")),
            np.zeros((1, 104)),
            10**20,
            1,
            0.1,
        ),
    ],
)
def test_the_api_refuses_the_same_values(make):
    with pytest.raises(InputError):
        make()


# ---------------------------------------------------------------------- memory guard


def test_segment_refuses_a_run_the_machine_cannot_hold(demos, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(footprint, "available_memory", lambda: 2**20)
    capsys.readouterr()
    out = tmp_path / "out"
    assert main(["segment", str(demos), "--env", "four-rooms", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "would need about" in err and "more than the 1.0 MB available" in err
    # the default runs until converged, holding up to --max-sweeps sweeps
    assert "reduce --chains, --max-sweeps, --max-skills-limit (K_max may grow to 40)" in err
    assert not out.exists()


def test_available_memory_falls_back_to_the_physical_memory(monkeypatch):
    assert footprint.available_memory() > 2**20
    monkeypatch.setattr(footprint, "MEMINFO", footprint.Path("/nonexistent/meminfo"))
    physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert footprint.available_memory() == physical


def test_footprint_grows_with_every_size():
    small = footprint.segment_footprint(100, 50, 10, 2, 20)
    for bigger in (
        (1000, 50, 10, 2, 20),
        (100, 500, 10, 2, 20),
        (100, 50, 40, 2, 20),
        (100, 50, 10, 8, 20),
        (100, 50, 10, 2, 200),
    ):
        assert footprint.segment_footprint(*bigger) > small
    # the probe of issue 18: 10**5 one-step trajectories, defaults (4 chains, K_max to 40)
    assert footprint.segment_footprint(10**5, 1, 40, 4, 200) > 24 * 2**30


#: (N, T, K_max, chains, draws) -> peak resident kB of `npbrs segment --warmup 0` on
#: four-rooms (``/usr/bin/time``, no compilation cache): the seven runs the coefficients of
#: `npbrs.bphmm.footprint` were fitted to, then three held out.
MEASURED = {
    (10_000, 1, 10, 1, 2): 1_401_352,
    (10_000, 1, 30, 1, 2): 2_232_832,
    (1000, 100, 10, 1, 2): 1_439_552,
    (1000, 100, 10, 4, 2): 1_685_032,
    (20, 1000, 10, 1, 100): 3_081_012,
    (1000, 1000, 10, 1, 200): 4_967_292,
    (100_000, 1, 10, 1, 2): 2_429_636,
    (3000, 1, 30, 1, 4): 1_623_636,
    (20, 600, 10, 1, 80): 1_890_072,
    (500, 200, 15, 3, 20): 1_552_036,
}


@pytest.mark.parametrize("size, kb", MEASURED.items(), ids=[str(k) for k in MEASURED])
def test_footprint_is_close_to_the_measured_runs(size, kb):
    assert 0.95 <= footprint.segment_footprint(*size) / (kb * 1024) <= 1.15


def _peak_rss(argv) -> int:
    """Peak resident bytes of ``python -m npbrs.cli ARGV`` (the only child of a wrapper)."""
    wrapper = (
        "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True); "
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    env = {**os.environ, "NPBRS_CACHE_DIR": "off"}  # the estimate includes a compilation
    done = subprocess.run(
        [sys.executable, "-c", wrapper, sys.executable, "-m", "npbrs.cli", *argv],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return int(done.stdout.split()[-1]) * 1024  # Linux: kB


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="ru_maxrss in kB")
def test_footprint_is_within_a_factor_of_a_measured_run(tmp_path):
    """20 trajectories of 600 steps, 80 draws: a third of the peak is the co-segmentation;
    the estimate is 0.9 to 1.5 times the peak (minutes, mostly compilation)."""
    demos = tmp_path / "demos.npz"
    assert (
        main(
            [
                "synth",
                "--env",
                "four-rooms",
                "--trajectories",
                "20",
                "--length",
                "600",
                "--out",
                str(demos),
            ]
        )
        == 0
    )
    measured = _peak_rss(
        [
            "segment",
            str(demos),
            "--env",
            "four-rooms",
            "--out",
            str(tmp_path / "out"),
            "--chains",
            "1",
            "--samples",
            "80",
            "--warmup",
            "0",
            "--max-skills-limit",
            "10",
        ]
    )
    estimate = footprint.segment_footprint(20, 600, 10, 1, 80)
    assert 0.9 <= estimate / measured <= 1.5, (estimate, measured)
