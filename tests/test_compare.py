"""`npbrs compare`: its outputs, and the same table through a process pool and a local Ray
instance (`-m slow`; the default run compares in this process).

The acceptance test of issue #8: 3 settings x 2 seeds of NPBRS on tiny synthetic
demonstrations, through ``--executor local --workers 2`` and ``--executor ray --workers
2``; every column but the timing ones must be equal.

Every new process compiles NPBRS for each distinct config (a minute on two busy cores),
so the three settings share one config and differ in their warmup and kept sweeps, which
compile nothing new; the pool's workers and then Ray's load the compiled programs from the
CLI's compilation cache. The demonstrations and the config are those of
tests/test_cli.py's `npbrs segment` run, whose programs the cache then already holds in a
full test session. Settings that differ in the model (prior vs data-driven births) are the
slow test at the bottom.
"""

import csv
import io
import json

import pytest

from npbrs.cli import main
from npbrs.envs.features import FEATURE_MAPS
from npbrs.experiments.compare import (
    COLUMNS,
    TIMING_COLUMNS,
    ComparisonResult,
    parse_setting,
    setting_keys,
)
from synth_demos import synth_demos

RUN = [
    "--env",
    "four-rooms",
    "--seeds",
    "2",
    "--chains",
    "2",
    "--warmup",
    "2",
    "--samples",
    "5",
    "--setting",
    "base",
    "--setting",
    "more-samples:samples=10",
    "--setting",
    "more-warmup:warmup=4",
]
NAMES = ("base", "more-samples", "more-warmup")


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "demos.npz"  # as in tests/test_cli.py
    synth_demos(path, skills=2, trajectories=4, length=30)
    return path


def _compare(demos, out, *executor) -> None:
    assert main(["compare", str(demos), *RUN, "--out", str(out), *executor]) == 0


@pytest.fixture(scope="module")
def local_run(demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "local"
    _compare(demos, out)  # in this process: the executors have their own tests
    return out


def _without_timing_columns(markdown: str) -> list[str]:
    """The Markdown with the timing cells of every table row removed."""
    headings = dict(COLUMNS)
    timing = {headings[key] for key in TIMING_COLUMNS}
    lines, drop = [], set()
    for line in markdown.splitlines():
        if not line.startswith("|"):
            lines.append(line)
            drop = set()
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        if not drop and any(c in timing for c in cells):
            drop = {i for i, c in enumerate(cells) if c in timing}
        lines.append("|".join(c for i, c in enumerate(cells) if i not in drop))
    return lines


# Slow (two comparisons, compiling NPBRS in fresh workers); the default run keeps
# tests/test_executors.py's check that both executors give the serial results.
@pytest.mark.slow
def test_local_pool_and_ray_give_identical_tables(demos, tmp_path):
    local, ray = tmp_path / "local", tmp_path / "ray"
    _compare(demos, local, "--workers", "2")
    _compare(demos, ray, "--executor", "ray", "--workers", "2")
    a, b = (json.loads((d / "comparison.json").read_text()) for d in (local, ray))
    assert [(r["setting"], r["seed"]) for r in a["rows"]] == [
        (s, seed) for s in NAMES for seed in (0, 1)
    ]

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]

    assert strip(a["rows"]) == strip(b["rows"])
    for name in a["summary"]:
        for key, cell in a["summary"][name].items():
            if key not in TIMING_COLUMNS:
                assert cell == b["summary"][name][key], (name, key)
    assert a["config"] == b["config"] and a["settings"] == b["settings"]
    assert (a["executor"], b["executor"]) == (
        {"kind": "local", "workers": 2},
        {"kind": "ray", "workers": 2},
    )
    tables = []
    for d in (local, ray):
        rows = list(csv.DictReader(io.StringIO((d / "comparison.csv").read_text())))
        tables.append([{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows])
    assert tables[0] == tables[1] and len(tables[0]) == 6
    assert _without_timing_columns((local / "comparison.md").read_text()) == (
        _without_timing_columns((ray / "comparison.md").read_text())
    )


def test_outputs_carry_every_column_metadata_and_a_figure(local_run):
    out = local_run
    results = json.loads((out / "comparison.json").read_text())
    for field in ("config", "seed", "npbrs_version", "wall_seconds"):
        assert field in results
    assert results["seeds"] == [0, 1] and results["seed"] == 0
    for row in results["rows"]:
        assert set(row) == {key for key, _ in COLUMNS}
        assert 0.0 <= row["hamming"] <= 1.0  # the synthetic demonstrations carry true_z
        assert row["max_skills"] >= 10 and row["sweeps_per_second"] > 0
        assert row["rhat_log_joint"] is None or row["rhat_log_joint"] > 0.5
        for what in ("log_joint", "num_skills"):  # ESS per second of sampling, or n/a with it
            ess, rate = row[f"ess_{what}"], row[f"ess_per_second_{what}"]
            assert (rate is None) == (ess is None) and (rate is None or rate > 0)
    settings = {s["name"]: s for s in results["settings"]}
    assert (settings["more-samples"]["samples"], settings["more-warmup"]["warmup"]) == (10, 4)
    assert settings["base"]["config"] == settings["more-warmup"]["config"]
    markdown = (out / "comparison.md").read_text()
    assert "## Per setting: mean (min–max) over 2 seeds" in markdown
    assert "| more-samples | samples=10 | 2 x (2 + 10) |" in markdown
    assert "| base | defaults | 2 x (2 + 5) |" in markdown
    # predictive fit: PSIS-LOO per run, and the settings ranked by arviz.compare per seed
    for row in results["rows"]:
        assert row["elpd_loo"] < 0 and row["elpd_loo_se"] > 0 and 0 <= row["pareto_k_bad"] <= 4
    for seed in ("0", "1"):
        ranking = results["rankings"][seed]
        assert sorted(r["setting"] for r in ranking) == sorted(NAMES)
        assert [r["rank"] for r in ranking] == [0, 1, 2]
        elpd = [r["elpd_loo"] for r in ranking]
        assert elpd == sorted(elpd, reverse=True) and ranking[0]["elpd_diff"] == 0.0
        by_name = {r["setting"]: r for r in results["rows"] if r["seed"] == int(seed)}
        for r in ranking:  # the same PSIS-LOO as the row's
            assert r["elpd_loo"] == pytest.approx(by_name[r["setting"]]["elpd_loo"], abs=1e-3)
    assert "## Predictive fit: settings ranked by arviz.compare, per seed" in markdown
    assert (out / "comparison.png").stat().st_size > 5_000
    assert not list(out.glob(".*.tmp"))


def test_without_ground_truth_hamming_is_n_a(local_run):
    """Rows of demonstrations without true_z: n/a in Markdown and CSV, null in JSON."""
    saved = json.loads((local_run / "comparison.json").read_text())
    settings = [parse_setting("base", chains=2, samples=5, warmup=2)]
    rows = [{**r, "hamming": None} for r in saved["rows"] if r["setting"] == "base"]
    result = ComparisonResult(settings, [0, 1], rows, {"seed": 0}, "demos.json", has_truth=False)
    assert "Hamming: n/a, the demonstrations carry no true segmentation" in result.to_markdown()
    per_run = result.to_markdown().split("## Per run")[1]
    hamming = [key for key, _ in COLUMNS].index("hamming")
    assert all(
        line.strip("|").split("|")[hamming].strip() == "n/a"
        for line in per_run.splitlines()
        if line.startswith("| base")
    )
    assert [r["hamming"] for r in csv.DictReader(io.StringIO(result.to_csv()))] == ["n/a"] * 2
    assert result.to_json()["summary"]["base"]["hamming"] is None
    assert all(r["hamming"] is None for r in result.to_json()["rows"])


def test_loo_needs_a_log_likelihood_group():
    import arviz as az
    import numpy as np

    from npbrs.diagnostics import loo_summary
    from npbrs.errors import InputError

    old = az.from_dict(posterior={"log_joint": np.zeros((2, 5))})  # as saved before
    with pytest.raises(InputError, match="no per-trajectory log-likelihood"):
        loo_summary(old, "seg/posterior.nc")


def test_loo_of_float32_log_likelihoods_spanning_hundreds_of_nats():
    # ArviZ's PSIS returns NaN on this array in float32 (an unconverged run's values)
    import arviz as az
    import numpy as np

    from npbrs.diagnostics import loo_summary

    rng = np.random.default_rng(0)
    values = rng.normal(-1000, 5, size=(4, 200, 3))
    values[..., 0] = -1000 - 700 * rng.random((4, 200)) ** 4
    idata = az.from_dict(
        posterior={"log_joint": values.sum(-1)},
        log_likelihood={"actions": values.astype(np.float32)},
    )
    assert np.isfinite(loo_summary(idata)["elpd_loo"])


def test_setting_keys_cover_npbrs_config_and_the_run():
    keys = setting_keys()
    for key in (
        "birth_proposal",
        "reward_update",
        "max_skills",
        "fixed_kappa",
        "kappa_prior.shape",
        "soft_vi.discount",
        "chains",
        "samples",
        "warmup",
    ):
        assert key in keys
    setting = parse_setting(
        "k:kappa_prior.shape=10,fixed_alpha=none,reward_update=mala,chains=3",
        chains=2,
        samples=5,
        warmup=1,
    )
    assert setting.config.kappa_prior.shape == 10.0 and setting.config.fixed_alpha is None
    assert (setting.config.reward_update, setting.chains, setting.samples) == ("mala", 3, 5)
    assert parse_setting("t:reward_features=tiles2").reward_features == "tiles2"
    assert parse_setting("o:start=per-trajectory,max_skills=16").start == "per-trajectory"
    assert parse_setting("g").start == "global" and "start" in keys
    assert parse_setting("plain").describe() == "defaults"


@pytest.mark.parametrize(
    "settings, message",
    [
        (["a:kapa=3"], "--setting a: unknown key 'kapa'; valid keys: max_skills, concentration,"),
        (
            ["a:max_skills=many"],
            "--setting a: max_skills='many' is not valid; max_skills must be an integer",
        ),
        (["a:reward_update=gibbs"], "reward_update must be one of map, mala, fixed, got 'gibbs'"),
        (["a:fixed_kappa=-1"], "--setting a: fixed_kappa must be positive and finite"),
        (["a:chains=0"], "--setting a: chains must be an integer in [1, 64], got 0"),
        (["a:max_skills=3,max_skills=4"], "key 'max_skills' is given twice"),
        (["a:max_skills"], "'max_skills' is not key=value"),
        (["a", "a:max_skills=3"], "setting names must be distinct; a is given more than once"),
        ([":max_skills=3"], "give it a name"),
        (["a b"], "--setting name 'a b'"),
        (
            ["a:reward_features=pixels"],
            f"--setting a: reward_features must be one of {', '.join(FEATURE_MAPS)}, got 'pixels'",
        ),
        (
            ["a:start=random"],
            "--setting a: start must be one of global, per-trajectory, got 'random'",
        ),
        (
            ["a:start=per-trajectory,max_skills=3"],
            "--setting a: start=per-trajectory needs max_skills >= the 4 trajectories, got 3",
        ),
    ],
)
def test_cli_bad_settings_print_one_line_and_exit_2(settings, message, demos, tmp_path, capsys):
    argv = ["compare", str(demos), "--env", "four-rooms", "--out", str(tmp_path / "out")]
    for text in settings:
        argv += ["--setting", text]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and err.startswith("npbrs compare:")
    assert not (tmp_path / "out").exists()  # nothing written


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--seeds", "0"], "argument --seeds: must be an integer in [1, 100], got 0"),
        (["--env", "grid-world"], "the demonstrations are for 'four-rooms', not 'grid-world'"),
        (["--executor", "local", "--address", "127.0.0.1:6379"], "--address is for --executor ray"),
    ],
)
def test_cli_bad_run_options_print_one_line_and_exit_2(extra, message, demos, tmp_path, capsys):
    argv = [
        "compare",
        str(demos),
        "--env",
        "four-rooms",
        "--out",
        str(tmp_path / "out"),
        "--setting",
        "a",
        *extra,
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_model_settings_and_demos_without_truth_through_pool_and_ray(demos, tmp_path):
    """prior vs data-driven births vs MALA, on demonstrations without true_z."""
    import numpy as np

    with np.load(demos) as npz:
        arrays = {k: npz[k] for k in npz.files if k != "true_z"}
    plain = tmp_path / "plain.npz"
    np.savez(plain, **arrays)
    settings = [
        "--setting",
        "prior:birth_proposal=prior",
        "--setting",
        "data",
        "--setting",
        "mala:reward_update=mala",
    ]
    tables = []
    for name, executor in (
        ("local", ["--workers", "2"]),
        ("ray", ["--executor", "ray", "--workers", "2"]),
    ):
        assert (
            main(
                [
                    "compare",
                    str(plain),
                    "--env",
                    "four-rooms",
                    "--seeds",
                    "2",
                    "--chains",
                    "2",
                    "--warmup",
                    "2",
                    "--samples",
                    "5",
                    *settings,
                    "--out",
                    str(tmp_path / name),
                    *executor,
                ]
            )
            == 0
        )
        results = json.loads((tmp_path / name / "comparison.json").read_text())
        assert all(r["hamming"] is None for r in results["rows"])
        assert results["summary"]["mala"]["hamming"] is None
        assert "| n/a |" in (tmp_path / name / "comparison.md").read_text()
        tables.append(
            [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in results["rows"]]
        )
    assert tables[0] == tables[1]
