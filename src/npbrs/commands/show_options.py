"""``npbrs show-options``: draw a saved option library over its domain's map."""

from __future__ import annotations

import argparse
from pathlib import Path

from npbrs.commands.arguments import add_env_arguments, count, env_from_args, with_bounds
from npbrs.envs import make_domain
from npbrs.envs.registry import check_env_params
from npbrs.errors import InputError
from npbrs.limits import MAX_OPTION_STEPS
from npbrs.skills import OptionLibrary

HELP = (
    "draw a saved option library: initiation sets shaded, termination probability as "
    "rings, policy arrows"
)

FORMATS = (".png", ".pdf", ".svg")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "library",
        metavar="LIBRARY",
        help="an option library folder (e.g. DIR/library from `npbrs "
        "discover`) or its library.json; drawn on the domain of --env "
        "made with the parameters the library records (--env-kwargs, "
        "when given, must equal them)",
    )
    add_env_arguments(parser, what="the domain the library was built on")
    parser.add_argument("--out", required=True, help="figure file (.png, .pdf or .svg)")
    steps = count(1, MAX_OPTION_STEPS)
    parser.add_argument(
        "--max-option-steps",
        type=steps,
        default=100,
        help=with_bounds(
            "an option's arrows cover the states it acts in within "
            "this many steps (default %(default)s)",
            steps,
        ),
    )


def run(args: argparse.Namespace) -> int:
    from npbrs.skills.figures import plot_library

    out = Path(args.out)
    if out.suffix.lower() not in FORMATS:
        raise InputError(f"--out must end in {', '.join(FORMATS)}, got {args.out!r}")
    library = OptionLibrary.load(args.library)
    if library.domain and library.domain.get("env") != args.env:
        raise InputError(
            f"{args.library} was built on {library.domain.get('env')}, not on --env {args.env}"
        )
    recorded = library.domain.get("params", {}) if library.domain else None
    if recorded is not None:
        try:
            recorded = check_env_params(args.env, recorded)
        except InputError as err:
            raise InputError(
                f"{args.library}: its domain parameters do not fit {args.env} ({err})"
            ) from None
    env, params = env_from_args(args, recorded, where=f"{args.library} ")
    domain = make_domain(env, **params)
    library.check(domain.num_states, domain.num_actions)
    out.parent.mkdir(parents=True, exist_ok=True)  # the figure itself is written atomically
    count = f"{library.num_options} option{'' if library.num_options == 1 else 's'}"
    plot_library(library, domain, out, args.max_option_steps, title=f"{count} ({env})")
    print(f"wrote {out} ({count})")
    return 0
