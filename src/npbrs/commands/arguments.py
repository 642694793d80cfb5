"""Bounded numeric options: argparse ``type=`` factories that state their bounds.

    seeds = count(1, MAX_SEEDS)
    parser.add_argument("--seeds", type=seeds, default=10, help=with_bounds("seeds", seeds))

A value that is not a number, not a whole number where an integer is due, NaN, infinite or
out of range is refused while the arguments are parsed -- before any work and before
``--out`` exists -- as one line, ``npbrs CMD: error: argument --seeds: must be an integer
in [1, 100], got 100000000000000000000``, and exit 2 (argparse reports an
``ArgumentTypeError`` so). The bounds themselves are `npbrs.limits`', so the command line
and the Python API refuse the same values.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, TypeVar

from npbrs.envs.registry import ENV_CHOICES, check_env_name, check_env_params
from npbrs.errors import InputError
from npbrs.limits import SEED_MAX
from npbrs.loading import parse_json

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = [
    "Bounded",
    "CommaSeparated",
    "NONE",
    "OrNone",
    "count",
    "seed",
    "number",
    "probability",
    "rhat_or_none",
    "with_bounds",
    "add_bounded",
    "add_env_arguments",
    "env_from_args",
    "add_set_argument",
    "apply_set",
    "add_config_flags",
    "config_from_flags",
]

_Config = TypeVar("_Config", bound="DataclassInstance")


def _shown(text: str) -> str:
    return text if len(text) <= 40 else f"{text[:37]}..."


class Bounded:
    """An argparse ``type``: the text of an option -> an int or a finite float within the
    bounds; ``bounds`` says which, for ``--help``."""

    def __init__(self, low: float, high: float, *, integer: bool, low_open: bool = False) -> None:
        self.low, self.high, self.integer, self.low_open = low, high, integer, low_open
        if integer:
            self.bounds = f"{low}-{high}"
        elif math.isinf(high):
            self.bounds = f"{'>' if low_open else '>='} {low:g}"
        else:
            self.bounds = f"in {'(' if low_open else '['}{low:g}, {high:g}]"
        self.__name__ = "integer" if integer else "number"  # what argparse's usage names

    @property
    def what(self) -> str:
        """What a valid value is, as an error says it."""
        if self.integer:
            return f"an integer in [{self.low}, {self.high}]"
        return f"a finite number {self.bounds}"

    def __call__(self, text: str) -> int | float:
        what = self.what
        try:
            value = int(text) if self.integer else float(text)
        except ValueError:  # int("1e20"), int("2.5"), float("x"); also > 4300 digits
            raise argparse.ArgumentTypeError(f"must be {what}, got {_shown(text)!r}") from None
        above = value > self.low if self.low_open else value >= self.low
        finite = self.integer or math.isfinite(value)  # (isfinite(10**400) would overflow)
        if not (finite and above and value <= self.high):  # NaN compares False
            raise argparse.ArgumentTypeError(f"must be {what}, got {_shown(text)}")
        return value


class CommaSeparated:
    """An argparse ``type``: ``"a,b,c"`` -> a tuple of 1 to ``most`` values of ``kind``."""

    def __init__(self, kind: Bounded, most: int):
        self.kind, self.most = kind, int(most)
        self.bounds = f"1-{most} values, each {kind.bounds}"
        self.__name__ = "list"

    def __call__(self, text: str) -> tuple:
        parts = [part for part in text.split(",") if part.strip()]
        if 1 <= len(parts) <= self.most:
            try:
                return tuple(self.kind(part) for part in parts)
            except argparse.ArgumentTypeError:
                pass  # reported below, with the whole list
        noun = "integers" if self.kind.integer else "numbers"
        raise argparse.ArgumentTypeError(
            f"must be 1 to {self.most} comma-separated {noun}, "
            f"each {self.kind.bounds}, got {_shown(text)!r}"
        )


#: What an `OrNone` option returns for ``none``: the word, kept until the config is made,
#: because None is argparse's "not given".
NONE = "none"


class OrNone:
    """An argparse ``type``: ``none`` (any case) -> `NONE`, anything else -> ``kind``'s value."""

    def __init__(self, kind: Bounded):
        self.kind = kind
        self.bounds = f"{kind.bounds}, or none"
        self.__name__ = kind.__name__

    def __call__(self, text: str) -> int | float | str:
        if text.strip().lower() == NONE:
            return NONE
        try:
            return self.kind(text)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"must be {self.kind.what} or none, got {_shown(text)!r}"
            ) from None


def count(low: int, high: int) -> Bounded:
    """Integers in [low, high]."""
    return Bounded(int(low), int(high), integer=True)


def seed() -> Bounded:
    """A seed: 0 .. 2**32 - 1, what `jax.random.key` and NumPy take without wrapping."""
    return count(0, SEED_MAX)


def number(low: float, high: float = math.inf, *, low_open: bool = False) -> Bounded:
    """Finite floats in [low, high], or (low, high] with ``low_open`` (NaN and inf never)."""
    return Bounded(float(low), float(high), integer=False, low_open=low_open)


def probability(*, low_open: bool = False) -> Bounded:
    """A probability in [0, 1], or (0, 1] with ``low_open``."""
    return number(0.0, 1.0, low_open=low_open)


def rhat_or_none() -> OrNone:
    """``--until-rhat``: an R-hat threshold in (1, 2], or ``none`` (a fixed number of sweeps)."""
    return OrNone(number(1.0, 2.0, low_open=True))


def add_bounded(
    parser: argparse.ArgumentParser,
    flag: str,
    kind: Bounded | CommaSeparated | OrNone,
    default: object,
    text: str,
    **kwargs: object,
) -> None:
    """``parser.add_argument(flag, type=kind, ...)`` with help ``text`` ending in the bounds."""
    parser.add_argument(flag, type=kind, default=default, help=with_bounds(text, kind), **kwargs)


def with_bounds(text: str, kind: Bounded | CommaSeparated | OrNone) -> str:
    """``text`` ending with the bounds: ``"seeds (default 2)"`` -> ``"seeds (default 2;
    1-100)"``, ``"seeds"`` -> ``"seeds (1-100)"``."""
    if text.endswith(")"):
        return f"{text[:-1]}; {kind.bounds})"
    return f"{text} ({kind.bounds})"


def _env_name(text: str) -> str:
    try:
        return check_env_name(text)
    except InputError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix("unknown env ")) from None


def _env_kwargs(text: str) -> dict:
    try:
        value = parse_json(text)
    except (ValueError, RecursionError) as err:
        raise argparse.ArgumentTypeError(
            f"must be a JSON object, got {_shown(text)!r} ({err})"
        ) from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {_shown(text)!r}")
    return value


_env_name.__name__, _env_kwargs.__name__ = "env", "JSON object"  # what argparse's usage names


def add_env_arguments(
    parser: argparse.ArgumentParser, required: bool = True, what: str = "the environment"
) -> None:
    """``--env NAME`` and ``--env-kwargs JSON``, read back with `env_from_args`."""
    parser.add_argument(
        "--env",
        required=required,
        type=_env_name,
        metavar="ENV",
        help=f"{what}: {ENV_CHOICES}, e.g. gymnasium:Taxi-v4",
    )
    parser.add_argument(
        "--env-kwargs",
        type=_env_kwargs,
        default=None,
        metavar="JSON",
        help="the env's parameters as a JSON object: gymnasium.make's keyword "
        "arguments for gymnasium:ID (e.g. '{\"is_slippery\": false}'), "
        "slip or password for the built-in worlds",
    )


def env_from_args(
    args: argparse.Namespace, recorded: dict | None = None, where: str = ""
) -> tuple[str, dict]:
    """(name, params) of ``--env`` and ``--env-kwargs``, checked (`InputError`).

    ``recorded``: the parameters a file was written with (its ``env_params``); they are used
    when ``--env-kwargs`` is not given, and must equal it when it is."""
    params = args.env_kwargs
    if recorded is not None:
        if params is not None and check_env_params(args.env, params) != recorded:
            raise InputError(
                f"{where}was made with env parameters "
                f"{json.dumps(recorded, sort_keys=True)}, not --env-kwargs "
                f"{json.dumps(params, sort_keys=True)}"
            )
        params = recorded
    return args.env, check_env_params(args.env, params or {})


def add_set_argument(parser: argparse.ArgumentParser, defaults: DataclassInstance) -> None:
    """A repeatable ``--set KEY=VALUE`` changing any field of the command's config
    (``defaults``, a dataclass instance; dotted keys reach its nested settings, grammar:
    `npbrs.overrides`). ``--help`` lists every key with its default, generated from
    ``defaults``, after the parser's epilog."""
    from npbrs.overrides import describe_keys

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        dest="set",
        metavar="KEY=VALUE",
        help="change a setting (repeatable; the keys and their defaults are "
        "listed below); applied after the other options",
    )
    listing = "settings (--set KEY=VALUE), with their defaults:\n" + describe_keys(defaults)
    parser.epilog = f"{parser.epilog.rstrip()}\n\n{listing}" if parser.epilog else listing


def apply_set(
    config: _Config, assignments: Sequence[str], renamed: Mapping[str, str] | None = None
) -> _Config:
    """``config`` with the ``--set`` ``assignments`` (``KEY=VALUE`` texts) applied; an
    unknown key or a bad value is an `InputError` naming the key and what is valid, a key
    of an older layout the key now (``renamed``: old key -> new, for renamed fields; see
    `npbrs.overrides.parse_assignments`)."""
    from npbrs.overrides import apply_overrides, config_keys, parse_assignments

    if not assignments:
        return config
    return apply_overrides(
        config, parse_assignments(assignments, config_keys(type(config)), "--set", renamed)
    )


def _declared(config, key: str):
    """(value, field) of a dotted ``key`` of the dataclass instance ``config``."""
    import dataclasses

    outer, dot, inner = key.partition(".")
    if dot:
        return _declared(getattr(config, outer), inner)
    return getattr(config, key), next(f for f in dataclasses.fields(config) if f.name == key)


def _flag_type(value, field) -> Bounded | None:
    """The argparse type of a field that declares bounds (`npbrs.settings`), else None."""
    meta = field.metadata
    if meta.get("low") is None and meta.get("high") is None:
        return None
    if field.type in ("int", "int | None"):
        return count(meta["low"], meta["high"])
    high = math.inf if meta["high"] is None else meta["high"]
    return number(meta["low"], high, low_open=meta["low_open"])


def add_config_flags(
    parser: argparse.ArgumentParser,
    defaults: DataclassInstance,
    flags: dict[str, tuple],
    presets: dict | None = None,
) -> None:
    """Options that set config fields: ``flags`` maps ``--flag`` to (the field's dotted key
    in ``defaults``, help text[, an argparse type]). A flag's bounds are those its field
    declares (`npbrs.settings`), refused while parsing, and its default the field's in
    ``defaults``, both shown in ``--help``. With ``presets`` (name -> config) a flag
    defaults to None (the chosen preset's value, listed per preset in the help) and its
    bounds are checked with the config. Read them back with `config_from_flags`."""
    for flag, (key, text, *kind) in flags.items():
        value, field = _declared(defaults, key)
        bounded = _flag_type(value, field)
        dest = flag.lstrip("-").replace("-", "_")
        if presets is None:
            kind = kind[0] if kind else bounded
            text += " (default %(default)s)"
        else:
            kind = (
                kind[0] if kind else {"int": int, "int | None": int, "float": float}.get(field.type)
            )
            shown = {name: _declared(config, key)[0] for name, config in presets.items()}
            value = None
            limits = (
                ""  # none declared, or the flag's own type shows them (`add_bounded`)
                if bounded is None or isinstance(kind, (Bounded, OrNone))
                else (f"{field.metadata['low']} to {field.metadata['high']:,}; ")
            )
            if len(set(map(repr, shown.values()))) == 1:
                text += f" ({limits}default {next(iter(shown.values()))})"
            else:
                text += (
                    f" ({limits}default "
                    + ", ".join(f"{v} in {name}" for name, v in shown.items())
                    + ")"
                )
        if isinstance(kind, (Bounded, OrNone)):
            add_bounded(parser, flag, kind, value, text, dest=dest)
        else:
            parser.add_argument(flag, dest=dest, type=kind, default=value, help=text)


def config_from_flags(
    defaults: _Config, args: argparse.Namespace, flags: dict[str, tuple]
) -> _Config:
    """``defaults`` with the field of every flag of ``flags`` (as `add_config_flags`) that
    ``args`` gives (not None) set from it."""
    from npbrs.overrides import apply_overrides

    values = {
        key: getattr(args, flag.lstrip("-").replace("-", "_")) for flag, (key, *_) in flags.items()
    }
    return apply_overrides(defaults, {k: v for k, v in values.items() if v is not None}, "")
