"""Ctrl-C and SIGTERM that are never lost.

Python turns SIGINT into a ``KeyboardInterrupt`` raised wherever the main thread happens to
be. When that is inside a callback whose exceptions are ignored (JAX's garbage-collection
hook is one: "Exception ignored in: _xla_gc_callback"), the interrupt vanishes and the run
goes on. `handle_signals` (installed by the ``npbrs`` command for the duration of a command)
therefore does two things on SIGINT or SIGTERM:

1. it *records* the signal, and raises ``KeyboardInterrupt`` as usual, so that a command
   stops at once wherever an exception can propagate;
2. it restores the operating system's default action, so a second Ctrl-C (or SIGTERM)
   ends the process at once, even in the middle of cleaning up.

Long loops call `raise_if_interrupted` between blocks and at phase boundaries: if a signal
was recorded but its ``KeyboardInterrupt`` was swallowed, the run stops there. Code that
deliberately turns an interrupt into a result (NPBRS keeps the draws of the finished blocks)
calls `acknowledge`, so the checks after it let the result be written; the signal stays in
`interrupted_by`, and the command's exit status reports it either way: 128 + the signal
number, i.e. 130 for Ctrl-C and 143 for SIGTERM.

Library use (``import npbrs`` without the command) installs nothing; `raise_if_interrupted`
is then a no-op unless the caller installed `handle_signals` itself.
"""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = [
    "handle_signals",
    "raise_if_interrupted",
    "acknowledge",
    "deferred",
    "interrupted_by",
    "exit_status",
]

HANDLED = (signal.SIGINT, signal.SIGTERM)

_received: int | None = None  # the signal that interrupted this command, if any
_pending = False  # recorded and not yet turned into a result by `acknowledge`


_installed: tuple = ()  # the signals handled here (not those the process was told to ignore)


def _on_signal(signum, frame):
    global _received, _pending
    _received, _pending = signum, True
    for handled in _installed:  # a second signal takes the default action: the process ends
        signal.signal(handled, signal.SIG_DFL)
    raise KeyboardInterrupt


@contextlib.contextmanager
def handle_signals():
    """Record SIGINT / SIGTERM while the block runs (main thread only; elsewhere a no-op).

    A signal the process was started to ignore (``nohup``, a background job's SIGINT) stays
    ignored, as Python itself leaves it."""
    global _received, _pending, _installed
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in HANDLED}
    _received, _pending = None, False
    _installed = tuple(s for s in HANDLED if previous[s] is not signal.SIG_IGN)
    for handled in _installed:
        signal.signal(handled, _on_signal)
    try:
        yield
    finally:
        for handled, handler in previous.items():
            signal.signal(handled, handler)
        _received, _pending, _installed = None, False, ()


def _record_only(signum, frame):
    global _received
    _received = signum


@contextlib.contextmanager
def deferred():
    """Record SIGINT / SIGTERM during the block without raising, for a step that must not
    be cut in two (swapping a result folder in). A signal recorded here is reported by
    `interrupted_by` and the exit status, and a later one takes the default action."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in _installed}
    before = _received
    for handled in _installed:
        signal.signal(handled, _record_only)
    try:
        yield
    finally:
        came = _received is not None and _received != before
        for handled, handler in previous.items():
            signal.signal(handled, signal.SIG_DFL if came else handler)


def interrupted_by() -> int | None:
    """The signal recorded since `handle_signals` began, or None."""
    return _received


def raise_if_interrupted() -> None:
    """Raise ``KeyboardInterrupt`` if a signal was recorded (its own may have been lost) and
    not acknowledged."""
    if _pending:
        raise KeyboardInterrupt


def acknowledge() -> None:
    """The interrupt has been turned into a result (e.g. the draws so far): stop raising."""
    global _pending
    _pending = False


def exit_status(signum: int | None = None) -> int:
    """The shell's exit status for a run ended by ``signum`` (default: the recorded one)."""
    signum = _received if signum is None else signum
    return 128 + int(signum if signum is not None else signal.SIGINT)
