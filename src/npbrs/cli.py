"""The ``npbrs`` command.

Each subcommand lives in its own module under `npbrs.commands` with ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. Bad input (an `InputError` or an
unwritable path) prints one line on stderr and exits 2; anything else is a bug and keeps its
traceback. SIGINT and SIGTERM are handled by `npbrs.signals` while a command runs: one line,
and exit status 128 + the signal (130, 143), never a lost interrupt.

Compiled JAX programs are cached on disk (``$NPBRS_CACHE_DIR``, default
``~/.cache/npbrs/jax``; ``NPBRS_CACHE_DIR=off`` disables it), so a second run of a command
with the same shapes skips most of its compilation (tens of seconds for NPBRS).

FutureWarning and DeprecationWarning raised from within the third-party packages in
`QUIET_PACKAGES` (e.g. ArviZ's daily notice of its coming refactor, at import) are kept off
the terminal while a command runs: they are addressed to whoever writes code against those
packages, not to a user of the command. Warnings from npbrs itself, every other category and
logging are untouched, and so is library use (``import npbrs``): the filters are installed
by `main`, before it imports the commands, and removed when it returns. An explicit choice
(``python -W ...`` or ``PYTHONWARNINGS``) turns the filters off.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
import warnings
from pathlib import Path

from npbrs.errors import InputError

__all__ = ["main", "console_main", "build_parser", "COMMANDS"]

#: subcommand -> module under npbrs.commands
COMMANDS = {
    "tasks": "tasks",
    "hallway-options": "hallway_options",
    "reward-recovery": "reward_recovery",
    "synth": "synth",
    "demonstrate": "demonstrate",
    "segment": "segment",
    "diagnose": "diagnose",
    "discover": "discover",
    "show-options": "show_options",
    "curriculum": "curriculum",
    "compare": "compare",
    "protocol": "protocol",
    "taxi": "taxi",
}

#: Third-party packages (top-level module names) whose FutureWarning / DeprecationWarning the
#: command line does not show.
QUIET_PACKAGES = (
    "arviz",
    "xarray",
    "xarray_einstats",
    "numpyro",
    "jax",
    "jaxlib",
    "matplotlib",
    "sklearn",
    "scipy",
    "pandas",
    "gymnasium",
    "h5netcdf",
    "netCDF4",
    "tqdm",
    "ray",
)


def _quiet_third_party_warnings() -> None:
    """Ignore FutureWarning and DeprecationWarning (and subclasses, e.g. matplotlib's)
    attributed to a module of `QUIET_PACKAGES`, unless the user chose filters with -W or
    PYTHONWARNINGS."""
    if sys.warnoptions:
        return
    modules = "|".join(re.escape(name) for name in QUIET_PACKAGES)
    for category in (FutureWarning, DeprecationWarning):
        warnings.filterwarnings("ignore", category=category, module=rf"(?:{modules})(?:\.|$)")


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _load(name: str):
    return importlib.import_module(f"npbrs.commands.{COMMANDS[name]}")


def build_parser() -> argparse.ArgumentParser:
    from npbrs.io import package_version

    parser = _Parser(
        prog="npbrs",
        description="Progressive skill extraction with a curriculum of tasks (NPBRS + options).",
    )
    parser.add_argument("--version", action="version", version=f"npbrs {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        module = _load(name)
        command = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        command.set_defaults(_run=module.run)
    return parser


def _use_compilation_cache() -> None:
    location = os.environ.get("NPBRS_CACHE_DIR", str(Path.home() / ".cache" / "npbrs" / "jax"))
    if location.lower() in ("", "0", "off", "none"):
        return
    import jax

    try:
        Path(location).mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # an unwritable cache is not the user's problem: compile as usual
    jax.config.update("jax_compilation_cache_dir", location)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def main(argv: list[str] | None = None) -> int:
    with warnings.catch_warnings():  # the filters end with the command (e.g. in a test)
        _quiet_third_party_warnings()
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # --help, --version, or a usage error (already printed)
        return int(done.code or 0)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    _use_compilation_cache()
    # The commands only write files: no screen needed. (A library import does not choose the
    # backend, so notebooks keep their inline figures.)
    import matplotlib

    matplotlib.use("Agg")
    from npbrs.folders import committed
    from npbrs.signals import exit_status, handle_signals, interrupted_by

    committed(reset=True)
    try:
        with handle_signals():
            try:
                code = int(args._run(args) or 0)
            except KeyboardInterrupt:
                written = ", ".join(str(path) for path in committed())
                print(
                    f"npbrs {args.command}: interrupted; "
                    + (f"after writing {written}" if written else "no results were written"),
                    file=sys.stderr,
                )
                return exit_status()
            # interrupted, but the command kept what it had (e.g. NPBRS's draws so far)
            return exit_status() if interrupted_by() is not None else code
    except InputError as err:
        print(f"npbrs {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        where = f" {err.filename!r}" if getattr(err, "filename", None) else ""
        print(f"npbrs {args.command}: error:{where} {err.strerror or err}", file=sys.stderr)
        return 2


def console_main() -> None:
    """The ``npbrs`` executable: `main`, then exit, a late Ctrl-C ending the process quietly
    (not with a traceback from an exit handler, e.g. JAX's)."""
    code = main()
    for handled in (signal.SIGINT, signal.SIGTERM):
        signal.signal(handled, signal.SIG_DFL)
    sys.exit(code)


if __name__ == "__main__":
    console_main()
