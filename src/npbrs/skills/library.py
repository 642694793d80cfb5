"""`OptionLibrary`: ordered options with their provenance, and its file format.

A library is the `npbrs.rl.options.Options` arrays (``initiation`` bool[K, S], ``policy``
int32[K, S], ``termination`` float32[K, S]) plus, per option, a JSON record of where it came
from (the skill slots, the tasks, the segment counts). It goes straight into the learners::

    library = OptionLibrary.load("out/library", num_states=mdp.num_states)
    curves = train_seeds(seeds, mdp, library.options, LearnerConfig())

**File format** (schema version 1): a folder with

- ``library.npz``: the three arrays, written with `numpy.savez` and read with
  ``np.load(..., allow_pickle=False)`` (never a pickle, so loading never runs code);
- ``library.json``: ``format`` ("npbrs-option-library"), ``schema_version``, the sizes,
  the domain it was built on, the build settings, one provenance record per option, the
  SHA-256 of ``library.npz`` and a ``checksum`` (SHA-256 of the rest of the JSON, keys
  sorted). Both files are written atomically, the arrays first.

Loading checks, in this order, and rejects with an `InputError` naming the problem: the
JSON parses and has the format tag (else: a foreign file); the schema version is one this
npbrs reads; the JSON checksum and the arrays' SHA-256 match (else: altered or truncated);
the arrays are exactly the three named ones, with their dtypes and the recorded shapes;
policies are actions in [0, A); beta is finite and in [0, 1]; and, when the caller passes
them, the number of states and actions and the domain match.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from npbrs.errors import InputError
from npbrs.io import atomic_save_npz, atomic_write_json, package_version, to_jsonable
from npbrs.loading import parse_json
from npbrs.rl.options import Options

__all__ = ["OptionLibrary", "SCHEMA_VERSION", "FORMAT", "JSON_NAME", "NPZ_NAME"]

SCHEMA_VERSION = 1
FORMAT = "npbrs-option-library"
JSON_NAME = "library.json"
NPZ_NAME = "library.npz"
ARRAYS = ("initiation", "policy", "termination")


def _plain_json(value):
    """``value`` as it reads back from JSON (tuples become lists, keys strings)."""
    return json.loads(json.dumps(to_jsonable(value)))


def _checksum(meta: dict) -> str:
    body = {k: v for k, v in meta.items() if k != "checksum"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _check_arrays(initiation, policy, termination, num_actions: int) -> Options:
    initiation, policy, termination = (np.asarray(x) for x in (initiation, policy, termination))
    if initiation.ndim != 2:
        raise InputError(
            f"initiation must have shape (num_options, num_states), got {initiation.shape}"
        )
    shape = initiation.shape
    for name, arr in (("policy", policy), ("termination", termination)):
        if arr.shape != shape:
            raise InputError(
                f"{name} has shape {arr.shape}, initiation {shape}; all three "
                "arrays must be (num_options, num_states)"
            )
    if initiation.dtype != bool:
        raise InputError(f"initiation must be boolean, got dtype {initiation.dtype}")
    if not np.issubdtype(policy.dtype, np.integer):
        raise InputError(f"policy must hold integer actions, got dtype {policy.dtype}")
    if not np.issubdtype(termination.dtype, np.floating):
        raise InputError(f"termination must be floating point, got dtype {termination.dtype}")
    if policy.size and (policy.min() < 0 or policy.max() >= num_actions):
        raise InputError(
            f"policy must hold actions in [0, {num_actions}), got values in "
            f"[{policy.min()}, {policy.max()}]"
        )
    if not np.all(np.isfinite(termination)):
        raise InputError("termination (beta) must be finite; it holds NaN or infinity")
    if termination.size and (termination.min() < 0 or termination.max() > 1):
        raise InputError(
            f"termination (beta) must lie in [0, 1], got values in "
            f"[{termination.min()}, {termination.max()}]"
        )
    return Options(initiation.copy(), policy.astype(np.int32), termination.astype(np.float32))


@dataclass(frozen=True, eq=False)
class OptionLibrary:
    """Ordered options and where each came from.

    Attributes:
        options: `Options` with NumPy arrays: initiation bool[K, S], policy int32[K, S],
            termination float32[K, S].
        provenance: one JSON-able dict per option (at least a ``"name"``; options built from
            skills also carry ``"skills"``, ``"tasks"``, ``"num_segments"``, ...).
        num_actions: A, the primitive actions the policies choose from.
        domain: the domain the library was built on (``{"env": ..., "params": ...}``), or
            ``{}``.
        settings: how it was built (JSON-able).
    """

    options: Options
    provenance: tuple = ()
    num_actions: int = 4
    domain: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    def __post_init__(self):
        if int(self.num_actions) < 1:
            raise InputError(f"num_actions must be positive, got {self.num_actions}")
        options = _check_arrays(*self.options, int(self.num_actions))
        provenance = tuple(_plain_json(p) for p in self.provenance)
        if len(provenance) != options.initiation.shape[0]:
            raise InputError(
                f"{len(provenance)} provenance records for "
                f"{options.initiation.shape[0]} options; give one per option"
            )
        for k, record in enumerate(provenance):
            if not isinstance(record, dict):
                raise InputError(f"provenance of option {k} must be a dict, got {record!r}")
        for name in ("domain", "settings"):
            if not isinstance(getattr(self, name), dict):
                raise InputError(f"{name} must be a dict")
        object.__setattr__(self, "options", options)
        object.__setattr__(self, "provenance", provenance)
        object.__setattr__(self, "num_actions", int(self.num_actions))
        object.__setattr__(self, "domain", _plain_json(self.domain))
        object.__setattr__(self, "settings", _plain_json(self.settings))

    # ------------------------------------------------------------------ views

    @property
    def num_options(self) -> int:
        return int(self.options.initiation.shape[0])

    @property
    def num_states(self) -> int:
        return int(self.options.initiation.shape[1])

    def __len__(self) -> int:
        return self.num_options

    @property
    def names(self) -> list[str]:
        return [str(p.get("name", f"option {k}")) for k, p in enumerate(self.provenance)]

    @classmethod
    def empty(cls, num_states: int, num_actions: int, **kwargs: dict) -> OptionLibrary:
        """A library without options (learning over primitives only); ``kwargs`` are the
        ``domain`` and ``settings`` fields."""
        options = Options(
            np.zeros((0, num_states), bool),
            np.zeros((0, num_states), np.int32),
            np.zeros((0, num_states), np.float32),
        )
        return cls(options, (), num_actions, **kwargs)

    def select(self, indices: ArrayLike) -> OptionLibrary:
        """The options at ``indices`` (int[M]), in that order."""
        indices = np.asarray(indices, np.int64).reshape(-1)
        if indices.size and (indices.min() < 0 or indices.max() >= self.num_options):
            raise InputError(f"option indices must lie in [0, {self.num_options})")
        return OptionLibrary(
            Options(*(np.asarray(a)[indices] for a in self.options)),
            tuple(self.provenance[i] for i in indices),
            self.num_actions,
            self.domain,
            self.settings,
        )

    def check(
        self, num_states: int, num_actions: int | None = None, domain: dict | None = None
    ) -> OptionLibrary:
        """Raise `InputError` unless the library fits an MDP of these sizes (and domain)."""
        if int(num_states) != self.num_states:
            raise InputError(
                f"the library's arrays cover {self.num_states} states, the MDP has "
                f"{int(num_states)}; a library only fits the domain it was built on"
                + (f" ({self.domain.get('env')})" if self.domain.get("env") else "")
            )
        if num_actions is not None and int(num_actions) != self.num_actions:
            raise InputError(
                f"the library's policies choose among {self.num_actions} "
                f"actions, the MDP has {int(num_actions)}"
            )
        if domain and self.domain:
            domain = _plain_json(domain)
            if domain != self.domain:
                raise InputError(f"the library was built on {self.domain}, not on {domain}")
        return self

    def equals(self, other: OptionLibrary) -> bool:
        """Exact equality of arrays (values and dtypes), provenance, domain and settings."""
        return (
            isinstance(other, OptionLibrary)
            and all(
                np.asarray(a).dtype == np.asarray(b).dtype and np.array_equal(a, b)
                for a, b in zip(self.options, other.options, strict=True)
            )
            and self.provenance == other.provenance
            and self.num_actions == other.num_actions
            and self.domain == other.domain
            and self.settings == other.settings
        )

    # ------------------------------------------------------------------ files

    def save(self, directory: str | os.PathLike) -> Path:
        """Write ``library.npz`` then ``library.json`` into ``directory`` (created if needed)."""
        directory = Path(directory)
        if directory.exists() and not directory.is_dir():
            raise InputError(f"{str(directory)!r} exists and is not a directory")
        directory.mkdir(parents=True, exist_ok=True)
        npz_path = atomic_save_npz(
            directory / NPZ_NAME, **dict(zip(ARRAYS, self.options, strict=True))
        )
        meta = to_jsonable(
            {
                "format": FORMAT,
                "schema_version": SCHEMA_VERSION,
                "npbrs_version": package_version(),
                "num_options": self.num_options,
                "num_states": self.num_states,
                "num_actions": self.num_actions,
                "domain": self.domain,
                "settings": self.settings,
                "arrays": {
                    "file": NPZ_NAME,
                    "sha256": hashlib.sha256(npz_path.read_bytes()).hexdigest(),
                },
                "options": list(self.provenance),
            }
        )
        meta["checksum"] = _checksum(meta)
        atomic_write_json(directory / JSON_NAME, meta)
        return directory

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        *,
        num_states: int | None = None,
        num_actions: int | None = None,
        domain: dict | None = None,
    ) -> OptionLibrary:
        """Read a library folder (or its ``library.json``) written by `save`, validated.

        ``num_states``, ``num_actions`` and ``domain``, when given, must match the library's.
        """
        path = Path(path)
        json_path = path / JSON_NAME if path.is_dir() else path
        if not json_path.is_file():
            raise InputError(
                f"{str(path)!r}: no option library there ({JSON_NAME} missing); "
                "give the folder `npbrs discover` wrote as DIR/library"
            )
        meta = _read_meta(json_path)
        npz_path = json_path.parent / meta["arrays"]["file"]
        arrays = _read_arrays(npz_path, meta["arrays"]["sha256"])
        shape = (meta["num_options"], meta["num_states"])
        for name in ARRAYS:
            if arrays[name].shape != shape:
                raise InputError(
                    f"{npz_path}: {name} has shape {arrays[name].shape}, the "
                    f"JSON records (num_options, num_states) = {shape}"
                )
        try:
            library = cls(
                Options(*(arrays[name] for name in ARRAYS)),
                tuple(meta["options"]),
                meta["num_actions"],
                meta["domain"],
                meta["settings"],
            )
        except InputError as err:
            raise InputError(f"{npz_path}: {err}") from None
        if num_states is not None:
            library.check(num_states, num_actions, domain)
        elif num_actions is not None or domain:
            library.check(library.num_states, num_actions, domain)
        return library


_FIELDS = {
    "num_options": int,
    "num_states": int,
    "num_actions": int,
    "domain": dict,
    "settings": dict,
    "arrays": dict,
    "options": list,
    "checksum": str,
}


def _read_meta(json_path: Path) -> dict:
    foreign = f"{json_path}: not an npbrs option library"
    try:
        meta = parse_json(json_path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise InputError(f"{foreign} (not a text file)") from None
    except json.JSONDecodeError as err:
        raise InputError(f"{foreign} (not valid JSON, possibly truncated: {err})") from None
    except (ValueError, RecursionError) as err:  # NaN or infinity, or nested too deeply
        raise InputError(f"{json_path}: not valid JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise InputError(f'{foreign} (no "format": "{FORMAT}" field)')
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise InputError(
            f"{json_path}: unknown schema_version {version!r}; this npbrs reads "
            f"option libraries of schema version {SCHEMA_VERSION}"
        )
    for name, kind in _FIELDS.items():
        if not isinstance(meta.get(name), kind) or (kind is int and isinstance(meta[name], bool)):
            raise InputError(f"{json_path}: field {name!r} is missing or not a {kind.__name__}")
    if _checksum(meta) != meta["checksum"]:
        raise InputError(
            f"{json_path}: checksum mismatch; the file was altered after it "
            "was written (rebuild the library instead of editing it)"
        )
    file_name, digest = meta["arrays"].get("file"), meta["arrays"].get("sha256")
    if not (
        isinstance(file_name, str)
        and file_name == Path(file_name).name
        and file_name.endswith(".npz")
        and isinstance(digest, str)
    ):
        raise InputError(
            f'{json_path}: the "arrays" entry must name an .npz file beside it and its sha256'
        )
    if min(meta["num_options"], meta["num_states"], meta["num_actions"]) < 0:
        raise InputError(f"{json_path}: negative sizes")
    return meta


def _read_arrays(npz_path: Path, digest: str) -> dict:
    if not npz_path.is_file():
        raise InputError(
            f"{npz_path}: missing; a library needs both {JSON_NAME} and its {npz_path.name}"
        )
    data = npz_path.read_bytes()
    if hashlib.sha256(data).hexdigest() != digest:
        raise InputError(
            f"{npz_path}: contents do not match the SHA-256 recorded in "
            f"{JSON_NAME}; the arrays were altered, truncated or come from "
            "another library"
        )
    try:
        loaded = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise InputError(f"{npz_path}: not an .npz archive of named arrays")
        with loaded as npz:
            arrays = {name: npz[name] for name in npz.files}
    except InputError:
        raise
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as err:
        raise InputError(f"{npz_path}: unreadable as plain arrays ({err})") from None
    if sorted(arrays) != sorted(ARRAYS):
        raise InputError(
            f"{npz_path}: holds arrays {sorted(arrays)}, a library holds exactly {list(ARRAYS)}"
        )
    return arrays
