"""The README's two set-up commands: CI must run the same test command."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    start = lines.index("```bash") + 1
    return lines[start : start + 2]


def test_readme_begins_with_an_install_and_run_command_and_a_test_command():
    main_job, tests = readme_commands()
    assert main_job.startswith("python3 -m pip install") and "npbrs " in main_job
    assert tests.startswith("python3 -m pip install") and "pytest" in tests


def test_ci_runs_the_readme_test_command():
    _, tests = readme_commands()
    assert tests in (ROOT / ".ci" / "run").read_text().splitlines()
