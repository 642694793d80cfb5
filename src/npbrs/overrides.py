"""One ``key=value`` grammar for changing a config, nested dataclasses by dotted keys.

    keys = config_keys(CurriculumConfig)          # {"seeds": "an integer", ...,
                                                  #  "learner.discount": "a number", ...}
    values = parse_assignments(["learner.discount=0.95", "options.nu=0.2"], keys, "--set")
    config = apply_overrides(CurriculumConfig(), values)

Keys are a config's field names, and ``outer.inner`` for the fields of a field that is
itself a dataclass (`LearnerConfig`, `OptionsConfig`, ...). Values: integers, numbers,
words, ``true``/``false``, ``none`` where a field may be None, and comma-separated lists
for tuple fields. `npbrs compare --setting NAME:key=value,...` and every command's
``--set KEY=VALUE`` read it; a bad key or value is an `InputError` of one line naming the
key and what is valid. A key of an older, flat layout names its new key: a field moved
into a block is found by its name (``discount`` -> ``learner.discount``), a renamed one by
the ``renamed`` table a config gives (``features`` -> ``npbrs.reward_features``).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, TypeVar

from npbrs.errors import InputError
from npbrs.settings import interval

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = [
    "field_types",
    "config_keys",
    "key_defaults",
    "parse_value",
    "parse_assignments",
    "apply_overrides",
    "describe_keys",
]

_Config = TypeVar("_Config", bound="DataclassInstance")

_NONE = " or none"


def field_types(cls) -> dict[str, object]:
    """A dataclass's field names -> their resolved types."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _base(kind):
    """``kind`` without ``None`` (``int | None`` -> int), and whether None was allowed."""
    args = typing.get_args(kind)
    if type(None) in args:
        return next(k for k in args if k is not type(None)), True
    return kind, False


def _bounds(base, metadata: Mapping) -> str:
    """`` in [1, 64]``: the bounds a number field declares (`npbrs.settings.setting`), or
    ``""``."""
    if base not in (int, float) or (metadata.get("low") is None and metadata.get("high") is None):
        return ""
    return " in " + interval(metadata, integer=base is int)


def _describe(kind, choices, metadata: Mapping | None = None) -> str:
    base, optional = _base(kind)
    if choices:
        text = "one of " + ", ".join(map(str, choices))
    elif typing.get_origin(base) is tuple:
        item = typing.get_args(base)[0]
        text = {int: "integers", float: "numbers", str: "words"}[item] + ", comma-separated"
    else:
        text = {bool: "true or false", int: "an integer", float: "a number", str: "a word"}[base]
        text += _bounds(base, metadata or {})
    return text + (_NONE if optional else "")


def config_keys(
    cls, choices: Mapping[str, Iterable] | None = None, prefix: str = ""
) -> dict[str, str]:
    """Every valid key of ``cls`` (dotted into dataclass fields) -> what its value must be.

    ``choices`` (by key) adds to the choices a field declares in its metadata
    (`npbrs.settings`)."""
    choices = choices or {}
    keys = {}
    for field in dataclasses.fields(cls):
        kind = field_types(cls)[field.name]
        key = prefix + field.name
        base, _ = _base(kind)
        if dataclasses.is_dataclass(base):
            keys.update(config_keys(base, choices, key + "."))
        else:
            keys[key] = _describe(
                kind, choices.get(key) or field.metadata.get("choices"), field.metadata
            )
    return keys


def key_defaults(config: DataclassInstance, prefix: str = "") -> dict[str, object]:
    """Every key of ``config`` (a dataclass instance) -> its value there."""
    out = {}
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            out.update(key_defaults(value, prefix + field.name + "."))
        else:
            out[prefix + field.name] = value
    return out


def parse_value(text: str, what: str):
    """``text`` as the value `config_keys` describes as ``what``; ValueError if it is not."""
    if what.endswith(_NONE):
        if text.lower() in ("none", "null"):
            return None
        what = what[: -len(_NONE)]
    if what.endswith(", comma-separated"):
        item = {"integers": "an integer", "numbers": "a number", "words": "a word"}[
            what.split(",")[0]
        ]
        return tuple(parse_value(part.strip(), item) for part in text.split(","))
    if what == "true or false":
        if text.lower() not in ("true", "false"):
            raise ValueError(text)
        return text.lower() == "true"
    # (the bounds after the kind, e.g. "an integer in [1, 64]", are the config's to check)
    if what.startswith("an integer"):
        return int(text)  # ValueError on "2.5" or "x"
    if what.startswith("a number"):
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(text)
        return value
    return text  # a word, or one of some choices: the config checks which


def parse_assignments(
    items: Iterable[str],
    keys: Mapping[str, str],
    where: str,
    renamed: Mapping[str, str] | None = None,
) -> dict[str, object]:
    """``key=value`` items as {key: value}; ``where`` (e.g. ``"--set"``) heads the errors.

    An unknown key that is a block's field undotted, or an old key of ``renamed`` (old key
    -> its key now), is refused with a hint naming the key now."""
    values: dict[str, object] = {}
    for item in items:
        key, sep, raw = str(item).partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or not raw:
            raise InputError(f"{where}: {item!r} is not key=value")
        if key not in keys:
            moved = [k for k in keys if k.endswith("." + key)]  # a block's field, undotted
            if renamed and renamed.get(key) in keys:
                moved = [renamed[key]]
            hint = f" (now {' or '.join(map(repr, moved))})" if moved else ""
            raise InputError(f"{where}: unknown key {key!r}{hint}; valid keys: " + ", ".join(keys))
        if key in values:
            raise InputError(f"{where}: key {key!r} is given twice")
        try:
            values[key] = parse_value(raw, keys[key])
        except ValueError:
            raise InputError(
                f"{where}: {key}={raw!r} is not valid; {key} must be {keys[key]}"
            ) from None
    return values


def apply_overrides(config: _Config, values: Mapping[str, object], where: str = "--set") -> _Config:
    """``config`` (a dataclass instance) with the dotted ``values`` replaced; an error of the
    new config's validation is headed by ``where``."""
    direct, nested = {}, {}
    for key, value in values.items():
        outer, dot, inner = key.partition(".")
        if dot:
            nested.setdefault(outer, {})[inner] = value
        else:
            direct[key] = value
    for outer, changes in nested.items():
        try:
            direct[outer] = apply_overrides(getattr(config, outer), changes, "")
        except InputError as err:  # name the key in full: options.nu, not nu
            text, block = str(err), getattr(config, outer)
            named = text.split(" ", 1)[0] in {f.name for f in dataclasses.fields(block)}
            text = f"{outer}.{text}" if named else f"{outer}: {text}"  # a rule of the block
            raise InputError(f"{where}: " * bool(where) + text) from None
    try:
        return dataclasses.replace(config, **direct)
    except InputError as err:
        raise InputError(f"{where}: {err}" if where else str(err)) from None


def describe_keys(config: DataclassInstance) -> str:
    """``key=default`` of every key of ``config``, one per line (for ``--help``)."""
    return "\n".join(f"  {key}={_text(value)}" for key, value in key_defaults(config).items())


def _text(value) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return str(value)
