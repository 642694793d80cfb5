"""``npbrs diagnose``: the ArviZ summary of an `npbrs segment` run, with plain-language flags.

Exit status: 0; with ``--strict``, 1 when a reported quantity fails the thresholds of
`npbrs.bphmm.convergence` (R-hat above `RHAT_MAX`, bulk ESS below `ESS_MIN`); 2 on bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import arviz as az

from npbrs.diagnostics import (
    ESS_MIN,
    PARETO_K_MAX,
    RHAT_MAX,
    convergence_report,
    loo_summary,
    scalar_variables,
    summary_table,
)
from npbrs.errors import InputError

HELP = "print the ArviZ summary of a segment run and explain any R-hat / ESS problems"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="DIR", help="an `npbrs segment` output folder")
    parser.add_argument(
        "--strict", action="store_true",
        help=f"exit with status 1 (instead of 0) when any reported quantity has R-hat > "
             f"{RHAT_MAX} or bulk ESS < {ESS_MIN}, naming each one on a line (an undefined "
             "R-hat, e.g. with one chain, fails too); bad input exits 2 either way",
    )  # fmt: skip


def strict_failures(numbers: dict) -> list[str]:
    """One line per quantity of ``numbers`` (``rhat_<name>``, ``ess_<name>``, as
    `convergence_report` returns them) whose R-hat is not <= `RHAT_MAX` or whose bulk ESS
    is not >= `ESS_MIN`; NaN (undefined) fails."""
    lines = []
    for key in numbers:
        if not key.startswith("rhat_"):
            continue
        name = key.removeprefix("rhat_")
        rhat, ess = numbers[key], numbers[f"ess_{name}"]
        problems = []
        if not rhat <= RHAT_MAX:
            problems.append(f"R-hat {rhat:.3f} > {RHAT_MAX}" if rhat == rhat else "R-hat undefined")
        if not ess >= ESS_MIN:
            problems.append(
                f"bulk ESS {ess:.0f} < {ESS_MIN}" if ess == ess else "bulk ESS undefined"
            )
        if problems:
            lines.append(f"{name}: {'; '.join(problems)}")
    return lines


def _open_posterior(path: Path):
    """The `arviz.InferenceData` of an `npbrs segment` posterior, or an `InputError` naming
    the file: it must hold the groups ``posterior`` and ``sample_stats``, and every quantity
    diagnose reports must be numeric with dims (chain, draw)."""
    try:
        idata = az.from_netcdf(str(path))
    except (OSError, ValueError, KeyError, RuntimeError) as err:
        raise InputError(f"{path}: unreadable ({err})") from None
    for group in ("posterior", "sample_stats"):
        if group not in idata.groups():
            raise InputError(f"{path}: no {group} group (is it an `npbrs segment` posterior?)")
    if not scalar_variables(idata):
        raise InputError(
            f"{path}: no log_joint, num_skills or other quantity diagnose "
            "reports (is it an `npbrs segment` posterior?)"
        )
    reported = [("posterior", name) for name in scalar_variables(idata)] + [
        ("sample_stats", name)
        for name in idata.sample_stats.data_vars
        if name.startswith("accept_rate_")
    ]
    for group, name in reported:
        variable = idata[group][name]
        if variable.dims != ("chain", "draw") or variable.dtype.kind not in "biuf":
            raise InputError(
                f"{path}: {group}.{name} must be numbers with dims (chain, draw), "
                f"got dtype {variable.dtype} with dims {variable.dims}"
            )
    return idata


def run(args: argparse.Namespace) -> int:
    path = Path(args.run_dir) / "posterior.nc"
    if not path.is_file():
        raise InputError(f"{args.run_dir}: no posterior.nc (is it an `npbrs segment` output?)")
    idata = _open_posterior(path)
    table = summary_table(idata)
    print(table.to_string())
    messages, numbers = convergence_report(idata)
    print()
    if messages:
        print("Problems:")
        for message in messages:
            print(f"- {message}")
    else:
        print(f"All checks pass: every R-hat <= {RHAT_MAX} and every bulk ESS >= {ESS_MIN}.")
    rates = {
        k.removeprefix("accept_rate_"): float(idata.sample_stats[k].mean())
        for k in idata.sample_stats.data_vars
        if k.startswith("accept_rate_")
    }
    print("\nAcceptance rates per move: " + ", ".join(f"{k} {v:.3f}" for k, v in rates.items()))
    try:
        loo = loo_summary(idata, str(path))
    except InputError as err:  # an older run: the rest of the report still holds
        print(f"\nPredictive fit: n/a ({err})")
    else:
        print(
            f"\nPredictive fit (PSIS-LOO over {loo['num_trajectories']} trajectories): "
            f"elpd_loo {loo['elpd_loo']:.2f} +- {loo['se']:.2f}, p_loo {loo['p_loo']:.2f}; "
            f"Pareto k > {PARETO_K_MAX}: {loo['pareto_k_bad']} trajectories"
        )
    if not args.strict:
        return 0
    failures = strict_failures(numbers)
    checked = len(numbers) // 2
    if not failures:
        print(
            f"\n--strict: passed ({checked} quantities: R-hat <= {RHAT_MAX}, bulk ESS >= {ESS_MIN})"
        )
        return 0
    print(
        f"\n--strict: FAILED for {len(failures)} of {checked} quantities "
        f"(R-hat <= {RHAT_MAX}, bulk ESS >= {ESS_MIN}):"
    )
    for line in failures:
        print(f"FAIL {line}")
    return 1
