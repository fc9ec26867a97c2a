"""Parity space of a sensor array: the matrices every test and report is built on.

With ``m = H a + noise`` (n x 3 H of rank 3), the parity matrix V ((n-3) x n) has orthonormal
rows with ``V H = 0``; ``p = V m`` is free of the specific force. ``W = V^T V`` is the projector
onto the parity space, ``W = I - H (H^T H)^-1 H^T``.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence

import numpy as np
import numpy.typing as npt

from fdir.geometry import FloatArray, matrix_rank


def parity_matrix(h: npt.ArrayLike) -> FloatArray:
    """Orthonormal parity matrix V, shape (n-3, n), from the SVD of H.

    ``V H = 0`` and ``V V^T = I``. The rows span the left null space of H.
    """
    hm = np.asarray(h, dtype=np.float64)
    u, _s, _vt = np.linalg.svd(hm, full_matrices=True)
    # H = U S Vt: the last n - 3 columns of U are orthogonal to the column space of H.
    v: FloatArray = np.ascontiguousarray(u[:, 3:].T)
    return v


def projector(h: npt.ArrayLike) -> FloatArray:
    """``W = I - H (H^T H)^-1 H^T``, the parity-space projector, shape (n, n)."""
    hm = np.asarray(h, dtype=np.float64)
    w: FloatArray = np.eye(hm.shape[0]) - hm @ np.linalg.solve(hm.T @ hm, hm.T)
    return w


def precision_index(h: npt.ArrayLike) -> float:
    """``trace((H^T H)^-1)``: the estimate's variance in units of sigma^2 (optimum 9/n)."""
    hm = np.asarray(h, dtype=np.float64)
    return float(np.trace(np.linalg.inv(hm.T @ hm)))


def min_isolation_angle_deg(h: npt.ArrayLike) -> float:
    """Smallest angle between two sensors' fault directions in parity space, degrees.

    Sensor j's fault direction is the column ``W e_j``; the angle between the lines of two
    columns is ``acos(|w_ij| / sqrt(w_ii w_jj))``. It is computed as
    ``2 atan2(|u - v|, |u + v|)`` of the unit columns (``v`` turned to make ``u . v >= 0``),
    which keeps full precision near 0 and 90 degrees, where ``acos`` of a rounded cosine is
    off by about 1e-6 degrees. Zero means two sensors whose faults look the same; 90 is perfect
    separation. A sensor with ``w_jj = 0`` (not covered by any relation) gives 0.
    """
    w = projector(h)
    n = w.shape[0]
    norms = np.sqrt(np.clip(np.diag(w), 0.0, None))
    if n < 2:
        return 90.0
    if float(norms.min()) < 1e-6:  # w_jj below 1e-12: a sensor no relation sees
        return 0.0
    unit = w / norms  # column j is the unit fault direction of sensor j
    best = 90.0
    for i, j in itertools.combinations(range(n), 2):
        u = unit[:, i]
        v = unit[:, j] if float(u @ unit[:, j]) >= 0.0 else -unit[:, j]
        angle = 2.0 * np.arctan2(np.linalg.norm(u - v), np.linalg.norm(u + v))
        best = min(best, float(np.degrees(angle)))
    return best


def spans_3d(h: npt.ArrayLike, rows: Iterable[int] | None = None) -> bool:
    """True when the chosen rows of H (all rows by default) have rank 3."""
    hm = np.asarray(h, dtype=np.float64)
    sub = hm if rows is None else hm[list(rows)]
    return sub.shape[0] >= 3 and matrix_rank(sub) >= 3


def all_subsets_span(h: npt.ArrayLike, size: int) -> bool:
    """True when every subset of ``size`` rows spans 3-D (brute force over subsets)."""
    hm = np.asarray(h, dtype=np.float64)
    n = hm.shape[0]
    if size < 3:
        return False
    if size >= n:
        return spans_3d(hm)
    return all(spans_3d(hm, c) for c in itertools.combinations(range(n), size))


def detectable_faults(h: npt.ArrayLike) -> int:
    """Largest f such that every subset of n - f sensors spans 3-D (additive model)."""
    hm = np.asarray(h, dtype=np.float64)
    n = hm.shape[0]
    f = 0
    while n - (f + 1) >= 3 and all_subsets_span(hm, n - (f + 1)):
        f += 1
    return f


def isolable_faults(h: npt.ArrayLike) -> int:
    """Largest f such that every subset of n - 2f sensors spans 3-D (additive model)."""
    hm = np.asarray(h, dtype=np.float64)
    n = hm.shape[0]
    f = 0
    while n - 2 * (f + 1) >= 3 and all_subsets_span(hm, n - 2 * (f + 1)):
        f += 1
    return f


def count_bases(h: npt.ArrayLike, healthy: Sequence[int] | None = None) -> int:
    """Number of sensor triples (among ``healthy``, default all) with independent axes."""
    hm = np.asarray(h, dtype=np.float64)
    idx = list(range(hm.shape[0])) if healthy is None else list(healthy)
    return sum(1 for c in itertools.combinations(idx, 3) if abs(np.linalg.det(hm[list(c)])) > 1e-9)
