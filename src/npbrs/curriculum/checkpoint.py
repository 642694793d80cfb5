"""Checkpoints of a curriculum run: one folder per finished phase, verified on reading.

Layout under ``DIR/checkpoints/``::

    run.json                         format, schema version and the run's config
    task-01/q_learning/              one folder per finished phase
        curves.npz  done.json        done.json: the phase's JSON data, the SHA-256 of
    task-01/npbrs/ ...               every file beside it, the config digest and a digest
                                     over all of these

A phase is written into a staging folder, ``done.json`` last, and the folder is then
renamed into place (atomic on one file system): a phase folder exists only when the phase
finished. Files are JSON and ``.npz`` (read with ``allow_pickle=False``), never pickles.

Everything a phase hands on is verified when it is read: ``done.json`` carries a SHA-256
over the canonical JSON of its data record, its files' SHA-256 and the config digest, and
every file is checked against its hash, so an altered or truncated checkpoint is a clear
`InputError` rather than silently different results. The config digest is the SHA-256 of
the canonical JSON of the *whole* run config (not only the fields a phase reads: a phase
also depends, through the earlier phases it builds on, on theirs), and a phase computed
under another config is refused even when ``run.json`` was deleted or replaced; phase
folders without a ``run.json`` are refused outright. Staging folders left by a killed run
are removed when a run opens the checkpoints (one process writes an ``--out`` at a time).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from npbrs.curriculum.config import config_differences
from npbrs.errors import InputError
from npbrs.io import atomic_save_npz, atomic_write_json, package_version, to_jsonable
from npbrs.rl.trajectories import Trajectories
from npbrs.signals import raise_if_interrupted

if TYPE_CHECKING:
    from npbrs.rl import LearningCurves
    from npbrs.runner import Curves

__all__ = [
    "Checkpoints",
    "FORMAT",
    "SCHEMA_VERSION",
    "derive_seed",
    "digest",
    "load_arrays",
    "save_curves",
    "load_curves",
    "save_trajectories",
    "load_trajectories",
]

FORMAT = "npbrs-curriculum-checkpoints"
#: 2: done.json holds the config digest and a digest over its whole record.
SCHEMA_VERSION = 2
DONE = "done.json"


def derive_seed(seed: int, task_index: int, phase: str) -> int:
    """A 31-bit seed from (root seed, task index, phase name), independent of run order."""
    digest = hashlib.sha256(
        f"npbrs-curriculum/{int(seed)}/{int(task_index)}/{phase}".encode()
    ).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFF_FFFF


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def digest(record: object) -> str:
    """SHA-256 of the canonical JSON (sorted keys, no spaces) of ``record``'s JSON form."""
    text = json.dumps(to_jsonable(record), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class Checkpoints:
    """The checkpoint folder of one run.

    ``Checkpoints(root, config_json, resume)`` creates ``root`` for a new run (refusing one
    that already holds checkpoints unless ``resume``) or, with ``resume``, checks that the
    stored config equals ``config_json`` and names the fields that differ otherwise. Either
    way it then removes the staging folders of phases a killed run never committed.
    """

    def __init__(self, root: str | Path, config_json: dict, resume: bool):
        self.root = Path(root)
        run_file = self.root / "run.json"
        config_json = to_jsonable(config_json)
        self.config_digest = digest(config_json)
        if run_file.exists():
            if not resume:
                raise InputError(
                    f"{self.root} already holds the checkpoints of a curriculum run; continue "
                    "it with --resume, or choose another --out"
                )
            stored = self._read_json(run_file, "run.json")
            if stored.get("format") != FORMAT:
                raise InputError(
                    f"{run_file}: not the checkpoints of a curriculum run; choose another --out"
                )
            if stored.get("schema_version") != SCHEMA_VERSION:
                raise InputError(
                    f"{run_file}: checkpoints of schema version "
                    f"{stored.get('schema_version')!r}, from another npbrs version (this one "
                    f"reads {SCHEMA_VERSION}); delete {self.root} to start again, or choose "
                    "another --out"
                )
            if stored.get("config") != config_json:
                unknown = sorted(set(stored.get("config") or {}) - set(config_json))
                if unknown:  # e.g. an older npbrs's flat config (discount, not learner.discount)
                    raise InputError(
                        f"--resume: {self.root.parent} was made by another npbrs version, "
                        f"whose config has other settings ({', '.join(unknown[:6])}"
                        + (" ..." if len(unknown) > 6 else "")
                        + "); it cannot be resumed by "
                        "this one: start the run again in another --out"
                    )
                differ = config_differences(stored.get("config") or {}, config_json)
                raise InputError(
                    f"--resume: {self.root.parent} was made with another config ("
                    + "; ".join(differ[:6])
                    + (" ..." if len(differ) > 6 else "")
                    + "); resume with the same options, or choose another --out"
                )
        else:
            if self.root.is_dir() and self.finished():
                # The settings of these phases are unknown: never adopt them for this run.
                raise InputError(
                    f"{self.root} holds finished phases but no run.json, so the config they "
                    f"were computed under is unknown; delete {self.root} to start again, or "
                    "choose another --out"
                )
            if resume:
                raise InputError(
                    f"--resume: {self.root.parent} holds no curriculum "
                    f"checkpoints ({run_file.relative_to(self.root.parent)} is "
                    "missing); start the run without --resume"
                )
            self.root.mkdir(parents=True, exist_ok=True)
            atomic_write_json(
                run_file,
                {
                    "format": FORMAT,
                    "schema_version": SCHEMA_VERSION,
                    "npbrs_version": package_version(),
                    "config_digest": self.config_digest,
                    "config": config_json,
                },
            )
        self._remove_stale()

    def _remove_stale(self) -> None:
        """Delete what a killed run left half-written: phase staging folders
        (``task-NN/.PHASE.*.tmp``) and temporary files of run.json (``.run.json.*.tmp``)."""
        for stale in (*self.root.glob(".*.tmp"), *self.root.glob("*/.*.tmp")):
            if stale.is_dir() and not stale.is_symlink():
                shutil.rmtree(stale, ignore_errors=True)
            else:
                stale.unlink(missing_ok=True)

    # ------------------------------------------------------------------ paths

    def path(self, key: str) -> Path:
        return self.root / key

    def done(self, key: str) -> bool:
        """Has phase ``key`` (e.g. ``"task-02/npbrs"``) finished?"""
        return (self.path(key) / DONE).is_file()

    def finished(self) -> list[str]:
        """The finished phases (not staging folders, whose names start with a dot)."""
        return sorted(
            str(p.parent.relative_to(self.root))
            for p in self.root.glob(f"*/*/{DONE}")
            if not p.parent.name.startswith(".")
        )

    # ------------------------------------------------------------------ read / write

    def _read_json(self, path: Path, what: str) -> dict:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise InputError(
                f"corrupted checkpoint {path} ({what} unreadable: {err}); delete "
                f"{path.parent} to recompute it, or start a new run"
            ) from None
        if not isinstance(data, dict):
            raise InputError(f"corrupted checkpoint {path} ({what} is not a JSON object)")
        return data

    def read(self, key: str) -> tuple[Path, dict]:
        """(folder, data) of a finished phase, after checking its record's digest, its
        config digest and every file's SHA-256."""
        folder = self.path(key)
        meta = self._read_json(folder / DONE, DONE)
        recorded = meta.pop("digest", None)
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise InputError(
                f"{folder}: a phase checkpoint of schema version "
                f"{meta.get('schema_version', 1)!r}, from another npbrs version (this one "
                f"reads {SCHEMA_VERSION}); delete {folder} to recompute it, or choose another "
                "--out"
            )
        if recorded != digest(meta):
            raise InputError(
                f"corrupted checkpoint {folder / DONE}: its record does not match the "
                f"SHA-256 recorded when it was written; delete {folder} to recompute that "
                "phase, or start a new run"
            )
        if meta.get("phase") != key:
            raise InputError(
                f"corrupted checkpoint {folder / DONE}: it is the record of phase "
                f"{meta.get('phase')!r}, not {key!r}; delete {folder} to recompute "
                "that phase, or start a new run"
            )
        if meta.get("config_digest") != self.config_digest:
            raise InputError(
                f"{folder}: this phase was computed under another config than this run's; "
                f"delete {folder} to recompute it, or choose another --out"
            )
        files = meta.get("files")
        if not isinstance(files, dict) or not isinstance(meta.get("data"), dict):
            raise InputError(f"corrupted checkpoint {folder / DONE} (no files/data record)")
        for name, file_digest in files.items():
            target = folder / name
            if not target.is_file() or _sha256(target) != file_digest:
                raise InputError(
                    f"corrupted checkpoint {target}: "
                    + (
                        "missing"
                        if not target.is_file()
                        else "contents do not match the SHA-256 recorded when it was written"
                    )
                    + f"; delete {folder} to recompute that phase, or start a new run"
                )
        return folder, meta["data"]

    def write(self, key: str, writer: Callable[[Path], dict | None]) -> tuple[Path, dict]:
        """Run ``writer(staging_folder) -> data`` and commit its files as phase ``key``
        (not after a Ctrl-C or SIGTERM, even one whose ``KeyboardInterrupt`` was lost)."""
        final = self.path(key)
        final.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.", suffix=".tmp"))
        try:
            data = writer(staging) or {}
            files = {
                str(p.relative_to(staging)): _sha256(p)
                for p in sorted(staging.rglob("*"))
                if p.is_file()
            }
            record = to_jsonable(
                {
                    "phase": key,
                    "schema_version": SCHEMA_VERSION,
                    "config_digest": self.config_digest,
                    "files": files,
                    "data": data,
                }
            )
            atomic_write_json(staging / DONE, {**record, "digest": digest(record)})
            raise_if_interrupted()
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


def save_curves(folder: Path, curves: Curves | LearningCurves) -> None:
    """A learning phase's curves: int32 ``steps`` and float32 ``returns`` [seed, episode]."""
    atomic_save_npz(
        folder / "curves.npz",
        steps=np.asarray(curves.steps, np.int32),
        returns=np.asarray(curves.returns, np.float32),
    )


def load_curves(folder: Path) -> dict[str, np.ndarray]:
    """The ``steps`` and ``returns`` `save_curves` wrote into ``folder``."""
    arrays = load_arrays(folder / "curves.npz")
    if set(arrays) != {"steps", "returns"} or arrays["steps"].shape != arrays["returns"].shape:
        raise InputError(
            f"corrupted checkpoint {folder / 'curves.npz'}: expected steps and returns of one shape"
        )
    return arrays


def save_trajectories(path: Path, trajectories: Trajectories) -> None:
    """Every field of ``trajectories`` as an array of an ``.npz``."""
    atomic_save_npz(
        path, **{name: np.asarray(getattr(trajectories, name)) for name in Trajectories._fields}
    )


def load_trajectories(path: Path) -> Trajectories:
    """The trajectories `save_trajectories` wrote to ``path``."""
    arrays = load_arrays(path)
    if set(arrays) != set(Trajectories._fields):
        raise InputError(
            f"corrupted checkpoint {path}: expected arrays {', '.join(Trajectories._fields)}"
        )
    return Trajectories(*(jnp.asarray(arrays[name]) for name in Trajectories._fields))
