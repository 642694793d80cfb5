"""The one exception type for bad user input.

Raised with a message that names the problem and says what is valid; the CLI turns it into
a single line on stderr and exit code 2. Anything else that escapes is a bug and keeps its
traceback.
"""

__all__ = ["InputError"]


class InputError(ValueError):
    """Invalid input from a user: a bad argument, file or configuration value."""
