"""Writing results safely: atomic files, and the metadata every result carries (output
folders as units: `npbrs.folders`)."""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import platform
import sys
import tempfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from numpy.typing import ArrayLike

__all__ = [
    "package_version",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_savefig",
    "atomic_save_npz",
    "run_metadata",
    "to_jsonable",
]


def package_version() -> str:
    try:
        return version("npbrs")
    except PackageNotFoundError:  # running from a source tree without installing
        return "0+unknown"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _atomic(path: Path, write) -> Path:
    """Write through a temporary file in the same folder, then rename over ``path``.

    The file gets the permissions a plain ``open(path, "w")`` would give (0666 less the
    umask), not mkstemp's private 0600.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a directory, not a file", str(path))
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
    except OSError as err:
        raise type(err)(err.errno, err.strerror, str(path)) from None
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(err, OSError) and err.errno is not None:
            # name the file the caller asked for, not our temporary (e.g. on a full disk)
            raise type(err)(err.errno, err.strerror, str(path)) from None
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)

    return _atomic(Path(path), write)


def to_jsonable(obj: object):
    """Convert dataclasses, NumPy/JAX arrays and scalars, tuples and paths to JSON types."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "__array__") and not isinstance(obj, str | bytes):
        arr = np.asarray(obj)
        return to_jsonable(arr.tolist()) if arr.ndim else to_jsonable(arr.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None if np.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    return obj


def atomic_write_json(path: str | os.PathLike, data: object) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(data), indent=2) + "\n")


def atomic_savefig(fig: Figure, path: str | os.PathLike, **kwargs: object) -> Path:
    """Save a matplotlib figure atomically (the format follows the final suffix)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".") or "png"
    return _atomic(path, lambda tmp: fig.savefig(tmp, format=fmt, **kwargs))


def atomic_save_npz(path: str | os.PathLike, **arrays: ArrayLike) -> Path:
    """Save arrays with `numpy.savez` atomically (no object arrays: never a pickle)."""

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})

    return _atomic(Path(path), write)


def run_metadata(config: object, seed: int, wall_seconds: float) -> dict:
    """The fields every results file carries: config, seed, package version, wall time."""
    import jax

    return {
        "config": to_jsonable(config),
        "seed": seed,
        "npbrs_version": package_version(),
        "jax_version": jax.__version__,
        "python": platform.python_version(),
        "wall_seconds": round(float(wall_seconds), 3),
    }


def say(progress: bool, message: str) -> None:
    """A progress line on stderr, when ``progress`` is on (results go to stdout and files)."""
    if progress:
        print(message, file=sys.stderr, flush=True)
