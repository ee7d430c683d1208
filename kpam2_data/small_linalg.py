"""numpy.linalg's ``norm`` and ``solve`` for one small vector or matrix, without their per-call wrappers.

The trial loop calls these every agent tick (keypoint speeds and forces, eq. 1 and eq. 2 on 6x6 systems),
where numpy's Python wrappers cost 4 and 13 us against 0.6 and 1.8 us for the work. Each gives the same
bits as numpy's own: ``norm`` is what ``np.linalg.norm`` computes for a vector (sqrt of the dot product),
``solve`` calls the same LAPACK gufunc.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.linalg import _umath_linalg


def norm(v: np.ndarray) -> np.float64:
    """``np.linalg.norm(v)`` of a float64 vector (raveled as numpy does, so a strided view sums in the same order)."""
    v = v.ravel(order="K")
    return np.float64(math.sqrt(v.dot(v)))


def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(A, b)`` of a float64 square ``A`` and vector ``b``; a singular ``A`` raises
    ``LinAlgError`` as there (after numpy's invalid-value warning)."""
    x = _umath_linalg.solve1(A, b, signature="dd->d")  # NaN (and numpy's "invalid value" warning) if singular
    if not np.isfinite(x).all():
        return np.linalg.solve(A, b)  # raises LinAlgError where A is singular
    return x
