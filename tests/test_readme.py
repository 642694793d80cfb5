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


def curriculum_table_rows(results: dict) -> list[str]:
    """The README's per-task NPBRS table, as `models/curriculum-quick/results.json` gives it."""
    rows = []
    for number, task in enumerate(results["tasks"], start=1):
        seg = task["segmentation"]
        seconds = f"{seg['seconds']:.0f}"
        if seg["compile_seconds"]:
            seconds += f" ({seg['compile_seconds']:.0f} compiling)"
        rows.append(
            f"| task {number} | {seg['num_skills']} | {seg['chains']} x {seg['samples']} "
            f"({seg['warmup']}) | {seg['rhat_log_joint']:.3f} | {seg['rhat_num_skills']:.3f} "
            f"| {seg['ess_log_joint']:.0f} | {seg['ess_num_skills']:.0f} | "
            f"{'yes' if seg['converged'] else '**no**'} | {seconds} |")
    return rows


def test_readme_npbrs_table_and_headline_are_the_shipped_quick_run():
    import json

    results = json.loads((ROOT / "models" / "curriculum-quick" / "results.json").read_text())
    readme = (ROOT / "README.md").read_text().splitlines()
    expected = curriculum_table_rows(results)
    shown = [line for line in readme if re.match(r"\| task \d \| \d", line)]
    assert shown == expected, "README table should read:\n" + "\n".join(expected)
    reduction = f"{100 * results['task8_reduction']['mean']:.2f}%"
    assert any(reduction in line for line in readme), reduction


def test_readme_taxi_numbers_are_the_shipped_run():
    import json

    results = json.loads((ROOT / "models" / "taxi" / "results.json").read_text())
    readme = (ROOT / "README.md").read_text()
    seg, sub, learning = results["segmentation"], results["subtasks"], results["learning"]
    switch = sub["switch_at_pickup"]
    expected = [
        f"{switch['within']} of {switch['demonstrations_with_pickup']}",
        f"({100 * switch['fraction_within']:.1f}%)",
        f"purity against the target landmark **{sub['purity_target']:.3f}**",
        f"the purity is {sub['purity_phase_and_target']:.3f}",
        f"R-hat {seg['rhat_log_joint']:.3f} (log joint) and {seg['rhat_num_skills']:.3f} (K+)",
        f"after {seg['sweeps_per_chain']} sweeps per chain",
        f"**{100 * learning['threshold_reduction']['mean']:.1f}% fewer samples than Q-learning**",
        f"jumpstart +{learning['options_vs_q_learning']['jumpstart']['mean']:.1f}",
        f"mean {results['demonstrations']['mean_length']:.2f} steps",
    ]
    for text in expected:
        assert text in readme, text
    assert seg["converged"] and results["options"]["num_options"] == 4


def test_readme_and_decisions_taxi_side_runs_are_the_shipped_files():
    """The `variables` run and the one-hot `segment` runs, as `models/taxi/` holds them."""
    import json

    taxi = ROOT / "models" / "taxi"
    readme = (ROOT / "README.md").read_text()
    decisions = " ".join((ROOT / "docs" / "decisions.md").read_text().split())
    variables = json.loads((taxi / "variables" / "results.json").read_text())
    switch, seg = variables["subtasks"]["switch_at_pickup"], variables["segmentation"]
    assert variables["config"]["features"] == "variables"
    assert f"no switch at the pickup in {switch['without_any_switch']} of " \
           f"{switch['demonstrations_with_pickup']}" in " ".join(readme.split())
    for text in (f"in {switch['within']} of {switch['demonstrations_with_pickup']} "
                 "demonstrations", f"({switch['without_any_switch']} have no switch at all)",
                 f"purity against the target {variables['subtasks']['purity_target']:.2f}",
                 f"{seg['sweeps_per_chain']} sweeps per chain: R-hat "
                 f"{seg['rhat_log_joint']:.3f} (log joint), {seg['rhat_num_skills']:.3f} (K+)",
                 f"{100 * variables['learning']['threshold_reduction']['mean']:.1f}% fewer",
                 "threshold after "
                 f"{variables['learning']['options_vs_q_learning']['time_to_threshold']['mean']:.0f}"
                 " samples"):
        assert text in decisions, text
    default = json.loads((taxi / "segment_states_summary.json").read_text())
    until = json.loads((taxi / "segment_states_until_summary.json").read_text())
    text = " ".join(readme.split())
    assert default["config"]["args"]["until_rhat"] is None and default["num_skills"] == 1
    assert (f"R-hat {default['rhat_log_joint']:.3f} on the log joint, "
            f"{default['rhat_num_skills']:.3f} on K+") in text
    assert until["converged"] and until["num_skills"] == 1
    assert (f"converges after {until['num_warmup'] + until['num_samples']} sweeps per chain, "
            f"{until['wall_seconds']:.0f} s (R-hat {until['rhat_log_joint']:.3f} and "
            f"{until['rhat_num_skills']:.3f}") in text


def split_merge_table_rows(comparison: dict) -> list[str]:
    """The README's split-merge table, as `models/split-merge/paper/comparison.json` gives
    it: runs converged (R-hat <= 1.05, bulk ESS >= 100, both), R-hat range, mean ESS/s,
    elpd_loo mean (range)."""
    rows = []
    for setting in comparison["settings"]:
        name = setting["name"]
        runs = [r for r in comparison["rows"] if r["setting"] == name]
        converged = sum(max(r["rhat_log_joint"], r["rhat_num_skills"]) <= 1.05
                        and min(r["ess_log_joint"], r["ess_num_skills"]) >= 100 for r in runs)
        rhat = [r["rhat_log_joint"] for r in runs]
        elpd = [r["elpd_loo"] for r in runs]
        mean = sum(elpd) / len(elpd)
        spread = f"{mean:.0f}" if max(elpd) - min(elpd) < 5 else (
            f"{mean:.0f} ({min(elpd):.0f} to {max(elpd):.0f})")
        count = f"**{converged} / {len(runs)}**" if converged == len(runs) else (
            f"{converged} / {len(runs)}")
        summary = comparison["summary"][name]
        rows.append(f"| {name} | {count} | {min(rhat):.2f}-{max(rhat):.2f} | "
                    f"{summary['ess_per_second_num_skills']['mean']:.1f} | "
                    f"{summary['ess_per_second_log_joint']['mean']:.1f} | "
                    f"{spread} |")
    return rows


def test_readme_split_merge_table_is_the_shipped_comparison():
    import json

    comparison = json.loads((ROOT / "models" / "split-merge" / "paper" /
                             "comparison.json").read_text())
    readme = (ROOT / "README.md").read_text()
    for row in split_merge_table_rows(comparison):
        assert row in readme, row
