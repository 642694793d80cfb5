"""The generated docs (docs/cli.md, docs/results.md) are what their sources give today, and
the results they render are the shipped runs'."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REGENERATE = "python3 scripts/gen_docs.py"


def _generator():
    spec = importlib.util.spec_from_file_location("gen_docs", ROOT / "scripts" / "gen_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


gen_docs = _generator()


def _models(relative):
    return json.loads((ROOT / "models" / relative).read_text())


@pytest.mark.parametrize("name", ["cli", "results"])
def test_generated_doc_is_current(name):
    path = gen_docs.DOCS[name]
    assert path.exists(), f"{path.relative_to(ROOT)} is missing: run {REGENERATE} {name}"
    assert path.read_text() == gen_docs.RENDER[name](), (
        f"{path.relative_to(ROOT)} is stale: run `{REGENERATE} {name}` (or `make docs`) "
        "and commit the result"
    )


def test_cli_reference_has_every_command():
    from npbrs.cli import COMMANDS

    text = (ROOT / "docs" / "cli.md").read_text()
    for name in COMMANDS:
        assert f"## npbrs {name}\n" in text and f"usage: npbrs {name} " in text, name


def test_cli_reference_does_not_depend_on_the_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    assert gen_docs.render_cli() == (ROOT / "docs" / "cli.md").read_text()


def test_results_npbrs_table_and_headline_are_the_shipped_quick_run():
    results = _models("curriculum-quick/results.json")
    text = (ROOT / "docs" / "results.md").read_text()
    expected = gen_docs.curriculum_table_rows(results)
    assert len(expected) == len(results["tasks"]) == 8
    for row in expected:
        assert row in text, row
    reduction = f"{100 * results['task8_reduction']['mean']:.2f}%"
    assert f"**{reduction} fewer samples than Q-learning**" in text, reduction


def test_results_split_merge_table_is_the_shipped_comparison():
    comparison = _models("split-merge/paper/comparison.json")
    text = (ROOT / "docs" / "results.md").read_text()
    rows = gen_docs.split_merge_table_rows(comparison)
    assert len(rows) == 4
    for row in rows:
        assert row in text, row


def test_results_taxi_numbers_are_the_shipped_run():
    results = _models("taxi/results.json")
    text = (ROOT / "docs" / "results.md").read_text()
    seg, sub, learning = results["segmentation"], results["subtasks"], results["learning"]
    switch = sub["switch_at_pickup"]
    expected = [
        f"{switch['within']} of {switch['demonstrations_with_pickup']} "
        f"({100 * switch['fraction_within']:.1f}%)",
        f"| {sub['purity_target']:.3f} | {sub['purity_phase_and_target']:.3f} |",
        f"| {seg['rhat_log_joint']:.3f} | {seg['rhat_num_skills']:.3f} |",
        f"| {seg['sweeps_per_chain']} |",
        f"{100 * learning['threshold_reduction']['mean']:.1f}%",
        f"jumpstart +{learning['options_vs_q_learning']['jumpstart']['mean']:.1f}",
        f"mean {results['demonstrations']['mean_length']:.2f} steps",
    ]
    for piece in expected:
        assert piece in text, piece
    assert seg["converged"] and results["options"]["num_options"] == 4


def test_results_taxi_side_runs_are_the_shipped_files():
    """The `variables` run and the one-hot `segment` runs, as `models/taxi/` holds them."""
    taxi = "taxi/"
    text = (ROOT / "docs" / "results.md").read_text()
    variables = _models(taxi + "variables/results.json")
    switch, seg = variables["subtasks"]["switch_at_pickup"], variables["segmentation"]
    assert variables["config"]["features"] == "variables"
    assert (
        f"{switch['within']} of {switch['demonstrations_with_pickup']}" in text
        and f"| {switch['without_any_switch']} |" in text
    )
    assert f"| {seg['rhat_log_joint']:.3f} | {seg['rhat_num_skills']:.3f} | no |" in text
    # issue 17's command at its defaults runs until converged; --until-rhat none does not
    default = _models(taxi + "segment_states_summary.json")
    fixed = _models(taxi + "segment_states_fixed_summary.json")
    assert default["config"]["args"]["until_rhat"] == 1.05 and default["converged"]
    assert default["rhat_log_joint"] <= 1.05 and default["num_skills"] >= 1
    assert fixed["config"]["args"]["until_rhat"] is None
    for s, converged in ((default, "yes"), (fixed, "yes" if fixed["converged"] else "no")):
        assert (
            f"| {s['num_skills']} | {s['num_warmup'] + s['num_samples']} | "
            f"{s['rhat_log_joint']:.3f} | {s['rhat_num_skills']:.3f} | {converged} | "
            f"{s['wall_seconds']:.0f} |"
        ) in text


def test_results_log_taxi_variables_numbers_are_the_shipped_run():
    """The results log's dated Taxi paragraph quotes `models/taxi/variables/`."""
    log = " ".join((ROOT / "docs" / "results-log.md").read_text().split())
    variables = _models("taxi/variables/results.json")
    switch, seg = variables["subtasks"]["switch_at_pickup"], variables["segmentation"]
    for piece in (
        f"in {switch['within']} of {switch['demonstrations_with_pickup']} demonstrations",
        f"({switch['without_any_switch']} have no switch at all)",
        f"purity against the target {variables['subtasks']['purity_target']:.2f}",
        f"{seg['sweeps_per_chain']} sweeps per chain: R-hat "
        f"{seg['rhat_log_joint']:.3f} (log joint), {seg['rhat_num_skills']:.3f} (K+)",
    ):
        assert piece in log, piece


def _anchors(markdown: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    import re

    anchors = set()
    for heading in re.findall(r"^#+ (.+)$", markdown, flags=re.M):
        anchors.add(re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-"))
    return anchors


def test_doc_links_resolve():
    """Relative links (and their #sections) in the README, docs/ and models/README.md point
    at files and headings that exist."""
    import re

    for doc in [
        ROOT / "README.md",
        *sorted((ROOT / "docs").glob("*.md")),
        ROOT / "models" / "README.md",
    ]:
        for target, anchor in re.findall(r"\]\(([^)#:]*)(?:#([^)]*))?\)", doc.read_text()):
            path = doc.parent / target if target else doc
            assert path.exists(), f"{doc.relative_to(ROOT)}: {target}"
            if anchor and path.suffix == ".md":
                assert anchor in _anchors(path.read_text()), (
                    f"{doc.relative_to(ROOT)}: no section #{anchor} in {target or doc.name}"
                )


def test_results_read_a_setting_of_either_config_layout():
    """models/taxi holds a flat config (an older npbrs's); a new run writes blocks."""
    flat = {"until_rhat": 1.05, "episodes": 1000}
    nested = {"npbrs": {"until_rhat": 1.1}, "learner": {"episodes": 30}}
    assert gen_docs._setting(flat, "npbrs.until_rhat") == 1.05
    assert gen_docs._setting(flat, "learner.episodes") == 1000
    assert gen_docs._setting(nested, "npbrs.until_rhat") == 1.1
    assert gen_docs._setting(nested, "learner.episodes") == 30
