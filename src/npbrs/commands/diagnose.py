"""``npbrs diagnose``: the ArviZ summary of an `npbrs segment` run, with plain-language flags."""

from __future__ import annotations

from pathlib import Path

import arviz as az

from npbrs.diagnostics import ESS_MIN, RHAT_MAX, convergence_report, summary_table
from npbrs.errors import InputError

HELP = "print the ArviZ summary of a segment run and explain any R-hat / ESS problems"


def add_arguments(parser):
    parser.add_argument("run_dir", metavar="DIR", help="an `npbrs segment` output folder")


def run(args) -> int:
    path = Path(args.run_dir) / "posterior.nc"
    if not path.is_file():
        raise InputError(f"{args.run_dir}: no posterior.nc (is it an `npbrs segment` output?)")
    try:
        idata = az.from_netcdf(str(path))
    except (OSError, ValueError) as err:
        raise InputError(f"{path}: unreadable ({err})") from None
    table = summary_table(idata)
    print(table.to_string())
    messages, _ = convergence_report(idata)
    print()
    if messages:
        print("Problems:")
        for message in messages:
            print(f"- {message}")
    else:
        print(f"All checks pass: every R-hat <= {RHAT_MAX} and every bulk ESS >= {ESS_MIN}.")
    rates = {k.removeprefix("accept_rate_"): float(idata.sample_stats[k].mean())
             for k in idata.sample_stats.data_vars if k.startswith("accept_rate_")}
    print("\nAcceptance rates per move: "
          + ", ".join(f"{k} {v:.3f}" for k, v in rates.items()))
    return 0
