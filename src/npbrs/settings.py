"""Config fields that declare their own bounds, checked by one validator.

    @dataclass(frozen=True)
    class Config(Validated):
        seeds: int = setting(10, low=1, high=MAX_SEEDS)
        discount: float = setting(0.9, low=0.0, high=1.0, high_open=True)
        learner: str = setting("smdp", choices=LEARNERS)
        until_rhat: float | None = setting(1.05, low=1.0, high=2.0, low_open=True)

        def check(self):            # what involves more than one field
            ...

`Validated.__post_init__` checks every field against its declaration (`validate`), then
calls ``check``. By a field's type: an ``int`` is an integer (never a bool) in
[``low``, ``high``] (`npbrs.limits.check_int`), a ``float`` a finite number (an int is
one too) in its interval, a ``bool`` a bool, a dataclass an instance of it; ``choices``
restricts a value to them (`npbrs.errors.check_choice`); a field typed ``X | None`` may
be None. Every failure is an `InputError` naming the field and what is valid. The
declarations are also what `npbrs.overrides` describes in ``--help``.

A field typed as a dataclass is a block of settings: `declared_fields` lists every field by
its dotted key (``learner.discount``), and `from_json` rebuilds a config, blocks and all,
from its JSON form (`dataclasses.asdict`, `npbrs.io.to_jsonable`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import typing
from collections.abc import Callable, Iterable, Mapping

from npbrs.errors import InputError, check_choice
from npbrs.limits import check_int

if typing.TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = ["setting", "interval", "validate", "Validated", "declared_fields", "from_json"]


def setting(
    default: object = dataclasses.MISSING,
    *,
    default_factory: Callable[[], object] = dataclasses.MISSING,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    choices: Iterable | None = None,
) -> dataclasses.Field:
    """A dataclass field with its bounds or choices (read by `validate`)."""
    metadata = {
        "low": low,
        "high": high,
        "low_open": low_open,
        "high_open": high_open,
        "choices": None if choices is None else tuple(choices),
    }
    return dataclasses.field(default=default, default_factory=default_factory, metadata=metadata)


@functools.cache
def _types(cls) -> dict[str, tuple[object, bool]]:
    """Per field: (its type without None, whether None is allowed)."""
    out = {}
    for name, kind in typing.get_type_hints(cls).items():
        args = typing.get_args(kind)
        optional = type(None) in args
        base = next(k for k in args if k is not type(None)) if optional else kind
        out[name] = (base, optional)
    return out


def interval(meta: Mapping, integer: bool = False) -> str:
    """A field's declared bounds as an interval, ``[1, 64]`` or ``(1, 2]`` (the ``low``,
    ``high``, ``low_open``, ``high_open`` of `setting`; an absent bound is infinite)."""
    shown = str if integer else "{:g}".format
    low = "-inf" if meta["low"] is None else shown(meta["low"])
    high = "inf" if meta["high"] is None else shown(meta["high"])
    return (
        f"{'(' if meta['low_open'] or meta['low'] is None else '['}{low}, {high}"
        f"{')' if meta['high_open'] or meta['high'] is None else ']'}"
    )


def _check_number(name: str, value, meta: dict) -> None:
    low, high = meta.get("low"), meta.get("high")
    ok = (
        not isinstance(value, bool)
        and isinstance(value, numbers.Real)
        and math.isfinite(value)
        and (low is None or (value > low if meta["low_open"] else value >= low))
        and (high is None or (value < high if meta["high_open"] else value <= high))
    )
    if not ok:
        raise InputError(f"{name} must be a finite number in {interval(meta)}, got {value!r}")


def validate(config: DataclassInstance) -> None:
    """Check every field of the dataclass instance ``config`` against its declaration."""
    types = _types(type(config))
    for field in dataclasses.fields(config):
        name, meta, value = field.name, field.metadata, getattr(config, field.name)
        base, optional = types[name]
        if value is None and optional:
            continue
        if meta.get("choices") is not None:
            check_choice(name, value, meta["choices"])
        elif base is bool:
            if not isinstance(value, bool):
                raise InputError(f"{name} must be true or false, got {value!r}")
        elif base is int and "low" in meta:
            low = -(2**63) if meta["low"] is None else meta["low"]
            high = 2**63 - 1 if meta["high"] is None else meta["high"]
            check_int(name, value, low, high)
        elif base is float and "low" in meta:
            _check_number(name, value, meta)
        elif dataclasses.is_dataclass(base) and not isinstance(value, base):
            raise InputError(f"{name} must be a {base.__name__}, got {type(value).__name__}")


class Validated:
    """A dataclass mixin: `validate` on construction, then the cross-field ``check``."""

    def __post_init__(self):
        validate(self)
        self.check()

    def check(self) -> None:
        """Rules that involve more than one field (none by default)."""


def declared_fields(cls, prefix: str = "") -> dict[str, dataclasses.Field]:
    """Every field of the dataclass ``cls`` by dotted key, into the fields of its blocks
    (the fields typed as a dataclass, which are not listed themselves)."""
    out = {}
    for field in dataclasses.fields(cls):
        base, _ = _types(cls)[field.name]
        if dataclasses.is_dataclass(base):
            out.update(declared_fields(base, f"{prefix}{field.name}."))
        else:
            out[prefix + field.name] = field
    return out


def from_json(cls, data: dict, prefix: str = ""):
    """The ``cls`` instance of its JSON form, blocks rebuilt from their objects and lists
    made tuples; a key ``cls`` has not, or a block that is not an object, is an
    `InputError` naming it by its dotted key."""
    what = f"{prefix.rstrip('.') or cls.__name__}"
    if not isinstance(data, dict):
        raise InputError(f"{what} must be a JSON object, got {type(data).__name__}")
    names = {field.name for field in dataclasses.fields(cls)}
    unknown = [prefix + key for key in data if key not in names]
    if unknown:
        raise InputError(
            f"{what}: unknown setting(s) {', '.join(unknown)} (a config of "
            f"another layout?); valid: {', '.join(sorted(names))}"
        )
    values = {}
    for key, value in data.items():
        base, _ = _types(cls)[key]
        if dataclasses.is_dataclass(base) and value is not None:
            value = from_json(base, value, f"{prefix}{key}.")
        elif isinstance(value, list):
            value = tuple(value)
        values[key] = value
    return cls(**values)
