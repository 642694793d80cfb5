"""One-class SVMs on a skill's start or end states: a region and a graded membership.

Schölkopf et al.'s one-class SVM (``sklearn.svm.OneClassSVM``, RBF kernel; Cockcroft et
al. 2020 use nu = 0.1, gamma = 0.5) has the decision function

    d(x) = sum_i alpha_i k(x_i, x) - rho,      k(x, x') = exp(-gamma |x - x'|^2),

with alpha_i >= 0 and rho > 0; at most a fraction nu of the training points lies outside
{d >= 0}. Here

- the **region** (an initiation set) is {s : d(x(s)) >= -tolerance * rho}. The tolerance
  (1e-3) keeps the training points on the boundary, whose d is 0 only up to the solver's
  accuracy, inside. The solver runs to ``SOLVER_TOLERANCE`` = 1e-6 (scikit-learn's default,
  1e-3, left boundary points at d = -1e-3 rho, outside, on 20 start states);
- the **membership** (a termination probability) is

      beta(s) = exp(sharpness * min(0, d(x(s)) / rho))  in [exp(-sharpness), 1]:

  1 on the region (the SVM's "termination states", dissertation §3.4.3), decaying with the
  kernel score outside it, monotone (non-decreasing) in d. With the default sharpness 10 a
  cell next to a single end state gets beta = exp(-10 * 0.39) = 0.02: an option stops at
  its end states, not a step short of them. The cells with beta >= 0.5 are those with
  d >= -0.069 rho, essentially the SVM's own region.

The SVM is deterministic (libsvm's one-class solver draws no random numbers); duplicate
training points (identical demonstrations) are kept as they are.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from sklearn.svm import OneClassSVM

from npbrs.errors import InputError

__all__ = ["OneClassRegion", "fit_region", "SOLVER_TOLERANCE"]

#: libsvm's stopping tolerance for the one-class fits.
SOLVER_TOLERANCE = 1e-6


class OneClassRegion(NamedTuple):
    """A fitted one-class SVM evaluated on every state.

    Attributes:
        decision: float[S], d(x(s)) / rho (0 on the boundary, -1 far from every point).
        num_support: number of support vectors.
    """

    decision: np.ndarray
    num_support: int

    def region(self, tolerance: float) -> np.ndarray:
        """bool[S]: {s : d(s) >= -tolerance rho}."""
        return self.decision >= -float(tolerance)

    def membership(self, sharpness: float) -> np.ndarray:
        """float32[S]: exp(sharpness * min(0, d / rho)), in [0, 1]."""
        beta = np.exp(float(sharpness) * np.minimum(0.0, self.decision))
        return np.clip(beta, 0.0, 1.0).astype(np.float32)


def fit_region(
    points: ArrayLike, inputs: ArrayLike, nu: float, gamma: float, weights: ArrayLike | None = None
) -> OneClassRegion:
    """Fit a one-class RBF SVM on ``points`` float[M, D]; evaluate it on ``inputs`` float[S, D].

    ``weights`` (float[M], optional) are per-point weights (scikit-learn's
    ``sample_weight``), e.g. how often a distinct point occurs.

    Raises `InputError` for an empty training set or a degenerate fit (rho <= 0).
    """
    points = np.asarray(points, np.float64)
    inputs = np.asarray(inputs, np.float64)
    if points.ndim != 2 or points.shape[0] == 0:
        raise InputError("a one-class SVM needs at least one training point")
    if inputs.ndim != 2 or inputs.shape[1] != points.shape[1]:
        raise InputError(
            f"SVM inputs must have shape (num_states, {points.shape[1]}), got {inputs.shape}"
        )
    svm = OneClassSVM(kernel="rbf", nu=float(nu), gamma=float(gamma), tol=SOLVER_TOLERANCE)
    svm.fit(points, sample_weight=None if weights is None else np.asarray(weights, np.float64))
    rho = float(np.ravel(svm.offset_)[0])
    if not (rho > 0 and np.isfinite(rho)):
        raise InputError(f"the one-class SVM fit is degenerate (rho = {rho}); try another nu")
    decision = np.asarray(svm.decision_function(inputs), np.float64) / rho
    return OneClassRegion(decision, int(len(svm.support_)))
