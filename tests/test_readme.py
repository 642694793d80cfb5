"""The README's two set-up commands: CI must run the same test command."""

import re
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


def test_readme_headline_is_rendered_from_the_shipped_quick_run():
    """The README's one results sentence is `scripts/gen_docs.py`'s, from
    models/curriculum-quick/results.json (the tables are in docs/results.md, checked by
    tests/test_docs.py)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("gen_docs", ROOT / "scripts" / "gen_docs.py")
    gen_docs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen_docs)
    readme = (ROOT / "README.md").read_text()
    assert gen_docs.headline() in readme.splitlines(), (
        "README's headline should read:\n" + gen_docs.headline()
    )


def test_readme_links_the_generated_docs_and_shows_a_shipped_figure():
    readme = (ROOT / "README.md").read_text()
    for target in ("docs/cli.md", "docs/results.md", "docs/design.md", "docs/decisions.md"):
        assert f"]({target}" in readme, target
    figures = re.findall(r"!\[[^]]*\]\((models/[^)]+\.png)\)", readme)
    assert figures and all((ROOT / figure).exists() for figure in figures), figures


def test_readme_taxi_numbers_are_the_shipped_run():
    """The Taxi section quotes models/taxi/results.json (`npbrs taxi` at its defaults)."""
    import json

    readme = " ".join((ROOT / "README.md").read_text().split())
    run = json.loads((ROOT / "models" / "taxi" / "results.json").read_text())
    sub, switch = run["subtasks"], run["subtasks"]["switch_at_pickup"]
    reduction = run["learning"]["threshold_reduction"]
    low, high = reduction["ci95"]
    for piece in (
        f"NPBRS finds {run['segmentation']['num_skills']} skills",
        f"purity {sub['purity_target']:.3f} against the target, "
        f"{sub['purity_phase_and_target']:.3f} against phase and target "
        f"(converse {sub['converse_purity_phase_and_target']:.3f}",
        f"in {switch['within']} of {switch['demonstrations_with_pickup']} demonstrations",
        f"{100 * reduction['mean']:.1f}% fewer samples than Q-learning "
        f"(95% CI {100 * low:.1f}% to {100 * high:.1f}%, {len(run['learning']['seeds'])} seeds)",
    ):
        assert piece in readme, piece
