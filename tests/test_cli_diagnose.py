"""``npbrs diagnose --strict``, the trace figure's title and ticks, and a command line free of
third-party FutureWarning / DeprecationWarning noise.

The runs are tiny posterior.nc files written here (what `SegmentationResult.save` writes and
`diagnose` reads): iid draws pass the thresholds, chains at different levels do not.
"""

import os
import subprocess
import sys
import warnings

import arviz as az
import matplotlib
import numpy as np

from npbrs.bphmm.convergence import ESS_MIN, RHAT_MAX
from npbrs.cli import _quiet_third_party_warnings, main
from npbrs.diagnostics import plot_traces
from npbrs.diagnostics.plots import default_title

MOVES = ("flip", "birth", "death", "modes")


def write_run(directory, chains=4, draws=200, seed=0, level=0.0, wave=False):
    """A segment-like run folder with posterior.nc: log joint, K+ and the hyperparameters
    iid normal (K+ iid in 2..4), chain c shifted by ``c * level`` (K+ by ``c`` when
    ``level``); with ``wave``, every quantity is instead two slow periods of a sine, chain c
    a quarter period on: the chains agree (R-hat < 1) but the draws carry an ESS near 30."""
    rng = np.random.default_rng(seed)
    t = np.arange(draws)
    sine = np.stack([np.sin(4 * np.pi * t / draws + c * np.pi / 2) for c in range(chains)])

    def draws_of():
        if wave:
            return sine
        return rng.normal(size=(chains, draws)) + level * np.arange(chains)[:, None]

    num_skills = rng.integers(2, 5, size=(chains, draws)).astype(float)
    if level:
        num_skills = np.repeat(2.0 + np.arange(chains)[:, None], draws, axis=1)
    if wave:
        num_skills = np.round(3 + 1.2 * sine)
    posterior = {
        "log_joint": -300 + 5 * draws_of(),
        "num_skills": num_skills,
        "mass": 1 + 0.1 * draws_of(),
        "alpha": 2 + 0.1 * draws_of(),
        "kappa": 40 + draws_of(),
    }
    stats = {f"accept_rate_{m}": rng.uniform(size=(chains, draws)) for m in MOVES}
    directory.mkdir(parents=True, exist_ok=True)
    az.from_dict(posterior=posterior, sample_stats=stats).to_netcdf(str(directory / "posterior.nc"))
    return directory


def fail_lines(out: str) -> dict:
    """``{quantity: reason}`` of the FAIL lines of ``--strict``."""
    lines = [line.removeprefix("FAIL ") for line in out.splitlines() if line.startswith("FAIL ")]
    return dict(line.split(": ", 1) for line in lines)


def test_strict_exits_0_on_a_run_that_passes(tmp_path, capsys):
    run = write_run(tmp_path / "good")
    assert main(["diagnose", str(run), "--strict"]) == 0
    out = capsys.readouterr().out
    assert "All checks pass" in out and "--strict: passed (5 quantities" in out
    assert not fail_lines(out)
    # a run saved without the per-trajectory log-likelihood: said so on one line, not a crash
    assert "Predictive fit: n/a (" in out and "no per-trajectory log-likelihood" in out


def test_strict_exits_1_naming_each_quantity_that_fails(tmp_path, capsys):
    run = write_run(tmp_path / "apart", level=3.0)
    assert main(["diagnose", str(run)]) == 0  # without --strict: unchanged
    plain = capsys.readouterr().out
    assert "--strict" not in plain and "FAIL" not in plain
    assert main(["diagnose", str(run), "--strict"]) == 1
    out = capsys.readouterr().out
    assert out.startswith(plain)  # the same report, then the verdict
    failed = fail_lines(out)
    assert set(failed) == {"log_joint", "num_skills", "mass", "alpha", "kappa"}
    assert failed["num_skills"].startswith(f"R-hat inf > {RHAT_MAX}")
    assert f"--strict: FAILED for 5 of 5 quantities (R-hat <= {RHAT_MAX}" in out


def test_strict_fails_on_the_ess_alone(tmp_path, capsys):
    # chains that agree (R-hat < 1.05) but whose draws are strongly autocorrelated
    run = write_run(tmp_path / "slow", wave=True)
    assert main(["diagnose", str(run), "--strict"]) == 1
    failed = fail_lines(capsys.readouterr().out)
    assert set(failed) == {"log_joint", "num_skills", "mass", "alpha", "kappa"}
    for reason in failed.values():
        assert reason.startswith("bulk ESS") and reason.endswith(f"< {ESS_MIN}"), reason


def test_strict_fails_with_one_chain(tmp_path, capsys):
    run = write_run(tmp_path / "one", chains=1, draws=400)
    assert main(["diagnose", str(run)]) == 0
    assert main(["diagnose", str(run), "--strict"]) == 1
    failed = fail_lines(capsys.readouterr().out)
    assert failed["log_joint"] == "R-hat undefined"


def test_strict_bad_input_still_exits_2_with_one_line(tmp_path, capsys):
    az.from_dict(posterior={"other": np.zeros((2, 10))}).to_netcdf(str(tmp_path / "posterior.nc"))
    (tmp_path / "garbage").mkdir()
    (tmp_path / "garbage" / "posterior.nc").write_text("not netcdf")
    for folder in (tmp_path, tmp_path / "garbage", tmp_path / "missing"):
        capsys.readouterr()
        assert main(["diagnose", str(folder), "--strict"]) == 2
        captured = capsys.readouterr()
        assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
        assert captured.out == ""


def test_diagnose_help_documents_strict(capsys):
    assert main(["diagnose", "--help"]) == 0
    help_text = " ".join(capsys.readouterr().out.split())
    assert (
        f"--strict exit with status 1 (instead of 0) when any reported quantity has R-hat > "
        f"{RHAT_MAX} or bulk ESS < {ESS_MIN}" in help_text
    )


def test_the_command_line_shows_no_third_party_future_or_deprecation_warning(tmp_path):
    """In a fresh user cache ArviZ warns (FutureWarning) on its first import of the day:
    an `import npbrs.diagnostics` shows it, the command line does not."""
    run = write_run(tmp_path / "apart", level=3.0)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    env.update(JAX_PLATFORMS="cpu", NPBRS_CACHE_DIR="off")
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache-library")
    library = subprocess.run(
        [sys.executable, "-c", "import npbrs.diagnostics"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert library.returncode == 0, library.stderr
    assert "FutureWarning" in library.stderr  # the library keeps its warnings
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache-cli")
    cli = subprocess.run(
        [sys.executable, "-m", "npbrs.cli", "diagnose", str(run), "--strict"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert cli.returncode == 1, cli.stderr
    assert set(fail_lines(cli.stdout)) == {"log_joint", "num_skills", "mass", "alpha", "kappa"}
    assert "FutureWarning" not in cli.stderr and "DeprecationWarning" not in cli.stderr
    assert cli.stderr == ""


def test_the_filters_are_narrow_and_end_with_the_command(capsys):
    before = list(warnings.filters)
    assert main(["diagnose", "--help"]) == 0
    assert warnings.filters == before
    with warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")
        _quiet_third_party_warnings()
        for module, category in [
            ("arviz", FutureWarning),
            ("xarray.core", FutureWarning),
            ("matplotlib._api", DeprecationWarning),
            ("jax._src.numpy", DeprecationWarning),
            ("npbrs.diagnostics", FutureWarning),
            ("npbrs.cli", DeprecationWarning),
            ("arviz", UserWarning),
            ("arvizlike", FutureWarning),
        ]:
            warnings.warn_explicit(
                f"{module} {category.__name__}", category, "x.py", 1, module=module
            )
    assert sorted(str(w.message) for w in shown) == [
        "arviz UserWarning",
        "arvizlike FutureWarning",
        "npbrs.cli DeprecationWarning",
        "npbrs.diagnostics FutureWarning",
    ]


def idata_of(chains=2, draws=50):
    rng = np.random.default_rng(0)
    return az.from_dict(
        posterior={
            "log_joint": rng.normal(size=(chains, draws)),
            "num_skills": rng.integers(2, 5, size=(chains, draws)).astype(float),
        }
    )


def test_the_trace_figure_names_its_run_and_counts_skills_in_integers(tmp_path):
    idata = idata_of()
    assert default_title(idata, tmp_path / "seg-7" / "traces.png") == "seg-7: 2 chains x 50 draws"
    assert default_title(idata_of(chains=1)) == "1 chain x 50 draws"
    fig = plot_traces(idata)
    try:
        assert fig._suptitle.get_text() == "2 chains x 50 draws"
        fig.canvas.draw()
        density, trace = fig.axes[2], fig.axes[3]  # the K+ row
        for ticks in (density.get_xticks(), trace.get_yticks()):
            assert len(ticks) >= 2 and np.all(ticks == np.round(ticks)), ticks
    finally:
        matplotlib.pyplot.close(fig)
    fig = plot_traces(idata, title="")
    assert fig._suptitle is None
    matplotlib.pyplot.close(fig)


def test_an_explicit_title_wins():
    fig = plot_traces(idata_of(), title="task 3: NPBRS")
    assert fig._suptitle.get_text() == "task 3: NPBRS"
    matplotlib.pyplot.close(fig)
