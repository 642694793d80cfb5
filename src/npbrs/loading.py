"""Reading the files a user hands to npbrs: JSON and ``.npz`` decoded strictly.

Every failure to decode becomes one `InputError` naming the file, never a traceback from
the decoder: `read_json` refuses NaN and infinities (Python's `json` reads them, JSON has
none) and `read_npz` refuses anything but a zip archive of plain arrays (never a pickle).
What a file must hold is checked by its loader (`npbrs.demos`,
`npbrs.bphmm.segment.SegmentationResult.load`, ...).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from npbrs.errors import InputError

__all__ = ["parse_json", "read_json", "read_npz"]

#: The first bytes of a zip archive with members, and of an empty one.
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # 1e999
        raise ValueError(f"{text} is too large for a float")
    return value


def parse_json(text: str):
    """`json.loads` without NaN and infinities (``NaN``, ``Infinity``, ``1e999``): a
    `ValueError` for any text that is not JSON."""
    return json.loads(text, parse_constant=_no_constant, parse_float=_finite)


def read_json(path: str | os.PathLike):
    """The JSON value in ``path``, or an `InputError` naming the file."""
    path = Path(path)
    try:
        return parse_json(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise InputError(f"{path}: not valid JSON (not UTF-8 text)") from None
    except ValueError as err:
        raise InputError(f"{path}: not valid JSON ({err})") from None
    except RecursionError:
        raise InputError(f"{path}: not valid JSON (nested too deeply)") from None
    except OSError as err:
        raise InputError(f"{path}: cannot read it ({err.strerror or err})") from None


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` archive ``path`` (loaded with ``allow_pickle=False``), or
    an `InputError` naming the file: a truncated, garbage or pickled file is no archive."""
    path = Path(path)
    invalid = f"{path}: not a valid .npz archive"
    try:
        # An open file of ours: np.load leaves the one it opens open when the zip is bad.
        with open(path, "rb") as f:
            # Checked first: NumPy reads any file that is neither a zip nor a .npy as a
            # pickle, and would call garbage "pickled data".
            if f.read(4) not in _ZIP_MAGIC:
                raise InputError(f"{invalid} (not a zip file)")
            f.seek(0)
            with np.load(f, allow_pickle=False) as npz:
                arrays = {name: npz[name] for name in npz.files}
    except InputError:
        raise
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as err:
        raise InputError(f"{invalid} ({err})") from None
    for name, value in arrays.items():
        if not isinstance(value, np.ndarray):  # a member that is not a .npy file
            raise InputError(f"{invalid}: member {name!r} is not a NumPy array")
    return arrays
