"""The one exception type for bad user input.

Raised with a message that names the problem and says what is valid; the CLI turns it into
a single line on stderr and exit code 2. Anything else that escapes is a bug and keeps its
traceback.
"""

from __future__ import annotations

from collections.abc import Collection

__all__ = ["InputError", "check_choice"]


class InputError(ValueError):
    """Invalid input from a user: a bad argument, file or configuration value."""


def check_choice(name: str, value: object, choices: Collection[str]) -> None:
    """Raise an `InputError` naming ``name`` and the valid ``choices`` unless ``value`` is
    one of them."""
    if value not in choices:
        raise InputError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
