"""Checkpoints of a curriculum run: one folder per finished phase, verified on reading.

Layout under ``DIR/checkpoints/``::

    run.json                         format, schema version and the run's config
    task-01/q_learning/              one folder per finished phase
        curves.npz  done.json        done.json: the phase's JSON data and the SHA-256 of
    task-01/npbrs/ ...               every file beside it

A phase is written into a staging folder, ``done.json`` last, and the folder is then
renamed into place (atomic on one file system): a phase folder exists only when the phase
finished. Files are JSON and ``.npz`` (read with ``allow_pickle=False``), never pickles.
Reading a phase checks every file's hash, so a truncated or altered checkpoint is a clear
`InputError` rather than silently different results.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from npbrs.curriculum.config import config_differences
from npbrs.errors import InputError
from npbrs.io import atomic_write_json, package_version, to_jsonable

__all__ = ["Checkpoints", "FORMAT", "SCHEMA_VERSION", "derive_seed"]

FORMAT = "npbrs-curriculum-checkpoints"
SCHEMA_VERSION = 1
DONE = "done.json"


def derive_seed(seed: int, task_index: int, phase: str) -> int:
    """A 31-bit seed from (root seed, task index, phase name), independent of run order."""
    digest = hashlib.sha256(f"npbrs-curriculum/{int(seed)}/{int(task_index)}/{phase}"
                            .encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFF_FFFF


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class Checkpoints:
    """The checkpoint folder of one run.

    ``Checkpoints(root, config_json, resume)`` creates ``root`` for a new run (refusing one
    that already holds checkpoints unless ``resume``) or, with ``resume``, checks that the
    stored config equals ``config_json`` and names the fields that differ otherwise.
    """

    def __init__(self, root, config_json: dict, resume: bool):
        self.root = Path(root)
        run_file = self.root / "run.json"
        config_json = to_jsonable(config_json)
        if run_file.exists():
            if not resume:
                raise InputError(
                    f"{self.root} already holds the checkpoints of a curriculum run; continue "
                    "it with --resume, or choose another --out")
            stored = self._read_json(run_file, "run.json")
            if stored.get("format") != FORMAT or stored.get("schema_version") != SCHEMA_VERSION:
                raise InputError(f"{run_file}: not a curriculum checkpoint of schema version "
                                 f"{SCHEMA_VERSION}")
            if stored.get("config") != config_json:
                differ = config_differences(stored.get("config") or {}, config_json)
                raise InputError(
                    f"--resume: {self.root.parent} was made with another config ("
                    + "; ".join(differ[:6]) + (" ..." if len(differ) > 6 else "")
                    + "); resume with the same options, or choose another --out")
        else:
            if resume:
                raise InputError(f"--resume: {self.root.parent} holds no curriculum "
                                 f"checkpoints ({run_file.relative_to(self.root.parent)} is "
                                 "missing); start the run without --resume")
            self.root.mkdir(parents=True, exist_ok=True)
            atomic_write_json(run_file, {"format": FORMAT, "schema_version": SCHEMA_VERSION,
                                         "npbrs_version": package_version(),
                                         "config": config_json})

    # ------------------------------------------------------------------ paths

    def path(self, key: str) -> Path:
        return self.root / key

    def done(self, key: str) -> bool:
        """Has phase ``key`` (e.g. ``"task-02/npbrs"``) finished?"""
        return (self.path(key) / DONE).is_file()

    def finished(self) -> list[str]:
        return sorted(str(p.parent.relative_to(self.root)) for p in self.root.glob(f"*/*/{DONE}"))

    # ------------------------------------------------------------------ read / write

    def _read_json(self, path: Path, what: str) -> dict:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise InputError(f"corrupted checkpoint {path} ({what} unreadable: {err}); delete "
                             f"{path.parent} to recompute it, or start a new run") from None
        if not isinstance(data, dict):
            raise InputError(f"corrupted checkpoint {path} ({what} is not a JSON object)")
        return data

    def read(self, key: str) -> tuple[Path, dict]:
        """(folder, data) of a finished phase, after checking every file's SHA-256."""
        folder = self.path(key)
        meta = self._read_json(folder / DONE, DONE)
        files = meta.get("files")
        if not isinstance(files, dict) or not isinstance(meta.get("data"), dict):
            raise InputError(f"corrupted checkpoint {folder / DONE} (no files/data record)")
        for name, digest in files.items():
            target = folder / name
            if not target.is_file() or _sha256(target) != digest:
                raise InputError(
                    f"corrupted checkpoint {target}: "
                    + ("missing" if not target.is_file() else "contents do not match the "
                       "SHA-256 recorded when it was written")
                    + f"; delete {folder} to recompute that phase, or start a new run")
        return folder, meta["data"]

    def write(self, key: str, writer: Callable[[Path], dict | None]) -> tuple[Path, dict]:
        """Run ``writer(staging_folder) -> data`` and commit its files as phase ``key``."""
        final = self.path(key)
        final.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.",
                                        suffix=".tmp"))
        try:
            data = writer(staging) or {}
            files = {str(p.relative_to(staging)): _sha256(p)
                     for p in sorted(staging.rglob("*")) if p.is_file()}
            atomic_write_json(staging / DONE, {"phase": key, "files": files, "data": data})
            if final.exists():  # a stale folder without done.json: never a finished phase
                shutil.rmtree(final)
            staging.rename(final)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        return self.read(key)


def load_arrays(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except Exception as err:  # any unreadable archive is a corrupted file
        raise InputError(f"corrupted checkpoint {path}: unreadable ({err})") from None
