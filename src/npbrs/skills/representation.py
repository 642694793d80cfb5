"""What the one-class SVMs see of a state: its cell in grid units, and its flags set apart.

    x(s) = (row, col, flag_scale * flag_1, ..., flag_scale * flag_m)

(row, col) are the state's cell in the map (``Domain.state_table``'s first two columns),
*unscaled*: one unit is one cell, so the RBF kernel exp(-gamma |x - x'|^2) at Cockcroft et
al.'s gamma = 0.5 has a length scale of one cell (neighbours 0.61, two cells 0.14). Flags
(code-game-world's in-game, password and completed bits) are 0/1; multiplied by
``flag_scale`` = 3 two states that differ in one flag are as far apart as cells three steps
away (kernel 0.011), so a start or end region learned with some flags does not leak into
states with others. Walls are not part of the representation: a region can in principle
reach across a one-cell wall, where its kernel is exp(-2) = 0.14 of a training point's.
"""

from __future__ import annotations

import numpy as np

from npbrs.envs.tabular import Domain
from npbrs.errors import InputError

__all__ = ["DEFAULT_FLAG_SCALE", "svm_inputs", "describe_inputs"]

DEFAULT_FLAG_SCALE = 3.0


def svm_inputs(domain: Domain, flag_scale: float = DEFAULT_FLAG_SCALE) -> np.ndarray:
    """float64[num_states, 2 + num_flags]: the SVM input x(s) of every state of ``domain``."""
    flag_scale = float(flag_scale)
    if not (flag_scale > 0 and np.isfinite(flag_scale)):
        raise InputError(f"flag_scale must be positive and finite, got {flag_scale}")
    table = np.asarray(domain.state_table, np.float64)
    scale = np.ones(table.shape[1])
    scale[2:] = flag_scale
    return table * scale


def describe_inputs(domain: Domain, flag_scale: float = DEFAULT_FLAG_SCALE) -> dict:
    """The representation as stored with a library (JSON)."""
    return {
        "kind": "state_table",
        "fields": list(domain.state_fields),
        "cell_units": 1.0,
        "flag_scale": float(flag_scale) if len(domain.state_fields) > 2 else None,
    }
