"""The tests' tiny demonstrations files, written by ``npbrs synth`` itself."""

from pathlib import Path

from npbrs.cli import main


def synth_demos(
    path: Path,
    *,
    env: str = "four-rooms",
    trajectories: int,
    length: int,
    skills: int | None = None,
    seed: int | None = None,
) -> Path:
    """``npbrs synth`` of ``trajectories`` x ``length`` steps (``skills`` and ``seed`` when
    given, else synth's defaults) into ``path``; fails the test if the command does."""
    argv = ["synth", "--env", env, "--trajectories", str(trajectories), "--length", str(length)]
    if skills is not None:
        argv += ["--skills", str(skills)]
    if seed is not None:
        argv += ["--seed", str(seed)]
    assert main([*argv, "--out", str(path)]) == 0
    return path
