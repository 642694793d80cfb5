"""Output folders as units: one writer at a time, and old results or new, never a mix.

A command that writes a folder of results (``npbrs segment --out DIR``, ``discover``,
``compare``, ...) writes them with `output_folder`::

    with output_folder("seg", command="segment") as staging:
        ...                    # write every file into ``staging``
    # here "seg" holds the complete new results; before, it held the complete old ones

1. **A lock.** ``DIR`` is claimed with an exclusive ``flock`` on ``.DIR.lock`` beside it,
   held for the whole block (a second process writing the same ``DIR`` is refused at once
   with one line, not interleaved). The operating system drops the lock when the process
   ends, however it ends, so a killed run never leaves ``DIR`` locked.
2. **A staging folder** ``.DIR.staging-XXXXXXXX`` beside ``DIR`` (same file system) receives
   every file. If the block raises (bad input, a full disk, Ctrl-C), the staging folder is
   deleted and ``DIR`` is untouched: an earlier run's results stay, and a new ``DIR`` is not
   created.
3. **One swap.** When the block ends normally, the staging folder takes ``DIR``'s place in
   one atomic step (``renameat2(RENAME_EXCHANGE)`` on Linux; elsewhere two renames, the gap
   between them repaired by the next run). A SIGKILL at any moment therefore leaves either
   the old result set or the new one; leftovers of killed runs (staging folders, the old
   results after a swap) are deleted by the next run that claims ``DIR``.

``DIR`` is replaced as a whole, so `output_folder` only replaces a folder that is empty or
that npbrs wrote with the same command (marked by ``.npbrs-output.json`` inside it); any
other folder is refused rather than deleted. `claim` takes the lock alone, for writers that
manage their own files inside ``DIR`` (the curriculum's checkpoints). Locks are re-entrant
within a process, so a command may claim ``DIR`` early and a library function write it later.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from npbrs.errors import InputError
from npbrs.signals import deferred, raise_if_interrupted

__all__ = ["output_folder", "claim", "committed", "MARKER"]

#: The file that marks a folder as one npbrs command's result set.
MARKER = ".npbrs-output.json"

_held: dict[Path, int] = {}  # folder -> depth of the claims this process holds on it
_committed: list[Path] = []  # the folders swapped in since `committed` was last reset


def committed(reset: bool = False) -> list[Path]:
    """The result folders this process has swapped in (``reset``: forget them first), so an
    interrupted command can say whether its results were written."""
    if reset:
        _committed.clear()
    return list(_committed)


def _target(path) -> Path:
    path = Path(path).expanduser()
    if path.is_symlink():  # the unit is the folder the link points to
        path = path.resolve()
    return Path(os.path.abspath(path))


def _lock_path(folder: Path) -> Path:
    return folder.parent / f".{folder.name}.lock"


def _acquire(folder: Path) -> int:
    """An exclusive flock on ``folder``'s lock file (refused at once if another holds it)."""
    lock = _lock_path(folder)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise InputError(
                f"--out {str(folder)!r} is being written by another npbrs process "
                f"(pid {holder}); wait for it to finish or choose another "
                "--out"
            ) from None
        # The previous holder unlinks the file when it lets go: if that happened between
        # our open and our flock, we hold a lock nobody else can see. Try again.
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.write(fd, str(os.getpid()).encode())
            return fd
        os.close(fd)


def _release(folder: Path, fd: int) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(_lock_path(folder))
    os.close(fd)


def _remove_leftovers(folder: Path) -> None:
    """Delete what killed runs left beside ``folder`` (safe: we hold its lock)."""
    leftovers = sorted(folder.parent.glob(f".{folder.name}.staging-*"))
    if not folder.exists() and leftovers:
        # A fallback swap was killed between its two renames: the newest complete leftover
        # (one with the marker) is the result set; put it back.
        marked = [p for p in leftovers if (p / MARKER).is_file()]
        if marked:
            newest = max(marked, key=lambda p: (p / MARKER).stat().st_mtime)
            newest.rename(folder)
            leftovers.remove(newest)
    for path in leftovers:
        shutil.rmtree(path, ignore_errors=True)


def _make_parents(folder: Path) -> list[Path]:
    """Create ``folder``'s missing parents; return them, deepest first, for cleanup."""
    created = []
    parent = folder.parent
    while not parent.exists():
        created.append(parent)
        parent = parent.parent
    for path in reversed(created):
        try:
            path.mkdir()
        except OSError as err:
            raise InputError(
                f"cannot create {str(path)!r} for --out: {err.strerror or err}"
            ) from None
    return created


def _remove_if_empty(paths: list[Path]) -> None:
    for path in paths:  # deepest first
        with contextlib.suppress(OSError):
            path.rmdir()


@contextlib.contextmanager
def claim(path: str | os.PathLike) -> Iterator[Path]:
    """Hold the lock on output folder ``path`` for the block (re-entrant in one process).

    Creates missing parent folders (removed again if still empty at the end) but not
    ``path`` itself; deletes what killed runs left beside it.
    """
    folder = _target(path)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"--out {str(path)!r} exists and is not a directory")
    if folder in _held:
        _held[folder] += 1
        try:
            yield folder
        finally:
            _held[folder] -= 1
        return
    created = _make_parents(folder)
    try:
        fd = _acquire(folder)
    except OSError as err:
        _remove_if_empty(created)
        raise InputError(f"cannot write to --out {str(path)!r}: {err.strerror or err}") from None
    _held[folder] = 1
    try:
        _remove_leftovers(folder)
        yield folder
    finally:
        del _held[folder]
        _release(folder, fd)
        _remove_if_empty(created)


def _check_replaceable(folder: Path, command: str) -> None:
    if not folder.exists() or not any(folder.iterdir()):
        return
    marker = folder / MARKER
    written_by = None
    if marker.is_file():
        with contextlib.suppress(OSError, ValueError, AttributeError):
            written_by = json.loads(marker.read_text(encoding="utf-8")).get("command")
    if written_by == command:
        return
    if written_by:
        raise InputError(
            f"--out {str(folder)!r} holds the results of `npbrs {written_by}`; "
            f"`npbrs {command}` replaces its --out as a whole: choose another "
            "folder"
        )
    raise InputError(
        f"--out {str(folder)!r} is not empty and is not an `npbrs {command}` "
        "result folder; npbrs replaces its --out as a whole, so choose a new or "
        "empty folder"
    )


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2); False where the call is unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL):  # an old kernel or a file system without it
        return False
    raise OSError(code, os.strerror(code), str(b))


def _commit(staging: Path, folder: Path) -> None:
    if not folder.exists():
        staging.rename(folder)
    elif _exchange(staging, folder):
        shutil.rmtree(staging, ignore_errors=True)  # it now holds the old results
    else:
        old = folder.parent / f"{staging.name}-old"
        folder.rename(old)  # a kill here is repaired by the next claim
        staging.rename(folder)
        shutil.rmtree(old, ignore_errors=True)
    with contextlib.suppress(OSError):  # make the rename durable
        fd = os.open(folder.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def output_folder(path: str | os.PathLike, command: str) -> Iterator[Path]:
    """Write the result set of ``npbrs command`` into a staging folder, then swap it in.

    Yields the staging folder. On normal exit it replaces ``path`` as a whole; on an
    exception (or a recorded Ctrl-C / SIGTERM, `npbrs.signals`) nothing changes. A failed
    write (e.g. a full disk) is an `InputError` that names ``path``, not the staging folder.
    """
    with claim(path) as folder:
        _check_replaceable(folder, command)
        try:
            staging = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.staging-"))
            os.chmod(staging, 0o777 & ~_umask())
        except OSError as err:
            raise InputError(
                f"cannot write to --out {str(path)!r}: {err.strerror or err}"
            ) from None
        try:
            yield staging
            marker = {"command": command, "written": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            (staging / MARKER).write_text(json.dumps(marker) + "\n", encoding="utf-8")
            raise_if_interrupted()  # a signal came after the work: keep the old results
            with deferred():  # a signal now must not cut the swap and its cleanup in two
                _commit(staging, folder)
                _committed.append(folder)
        except OSError as err:
            shutil.rmtree(staging, ignore_errors=True)
            name = str(err.filename or "")
            if not name.startswith(str(staging)) and name != str(folder):
                raise  # not a write of ours (e.g. an input that cannot be read)
            where = name.replace(str(staging), str(folder))
            raise InputError(
                f"cannot write {where}: {err.strerror or err}; {str(path)!r} is unchanged"
            ) from None
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
