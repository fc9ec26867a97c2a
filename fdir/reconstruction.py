"""Reconstruction (document eq. 5) and the matrices of every healthy set, precomputed.

With healthy set G and failed set F, the weighted least-squares estimate of the specific force is
``a_hat = (H_G^T R_G^-1 H_G)^-1 H_G^T R_G^-1 m_G`` (``R = diag(sigma^2)``), and the failed
sensors' raw outputs are rebuilt as ``f_F = Kh_F * (H_F a_hat)``, i.e. the document's

    C_B = diag(Kh_F) H_F (H_G^T R_G^-1 H_G)^-1 H_G^T R_G^-1 diag(Kh_G)^-1,   f_F = C_B f_G.

The sample loop never inverts a matrix: `GeometryTable` computes, once per subset G of the
sensors, on the first sample that uses G, the estimator, the reconstruction in acceleration
units, the whitened parity matrix and the projections the tests need, stacked so that one
matrix-vector product per sample gives all of them. Only the sets a flight meets are built (the
full set, then one per change of the sensors in use): building all 2^n subsets up front took
most of the first `Pipeline` of nine sensors. The matrices work
on measurements in acceleration units ``m = f / Kh``, so a new scale factor changes only the
division, never a matrix.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray, SensorArray, matrix_rank

IntArray = npt.NDArray[np.intp]

#: A 2 x 2 Gram matrix of parity columns with a relative determinant below this is singular.
PAIR_TOLERANCE = 1e-9
#: A sensor with w_jj below this is not covered by any relation (no parity, no isolation).
COVER_TOLERANCE = 1e-10


def mask_of(indices: Iterable[int]) -> int:
    """Bit mask of a set of sensor indices."""
    mask = 0
    for i in indices:
        mask |= 1 << int(i)
    return mask


def members_of(mask: int, n: int) -> tuple[int, ...]:
    """Sensor indices in a bit mask, ascending."""
    return tuple(i for i in range(n) if mask >> i & 1)


def estimator_matrix(
    h: npt.ArrayLike, healthy: Sequence[int], sigma: npt.ArrayLike | None = None
) -> FloatArray:
    """Weighted least-squares estimator P (3 x n) on the healthy sensors, zero elsewhere.

    ``a_hat = P m`` with ``P_G = (H_G^T R^-1 H_G)^-1 H_G^T R^-1``. Raises ConfigurationError
    when the healthy sensors do not span 3-D.
    """
    hm = np.asarray(h, dtype=np.float64)
    n = hm.shape[0]
    s = np.ones(n) if sigma is None else np.broadcast_to(np.asarray(sigma, float), (n,))
    g = list(healthy)
    hg = hm[g]
    if len(g) < 3 or matrix_rank(hg) < 3:
        raise ConfigurationError(f"healthy: sensors {g} do not span 3-D")
    rinv = 1.0 / s[g] ** 2
    normal = hg.T @ (rinv[:, None] * hg)
    p = np.zeros((3, n))
    p[:, g] = np.linalg.solve(normal, hg.T * rinv[None, :])
    return p


def reconstruction_matrix(
    h: npt.ArrayLike,
    healthy: Sequence[int],
    failed: Sequence[int],
    scale_factors: npt.ArrayLike | None = None,
    sigma: npt.ArrayLike | None = None,
) -> FloatArray:
    """The document's C_B (eq. 5), shape (len(failed), len(healthy)), raw units.

    ``f_F = C_B f_G`` with ``C_B = diag(Kh_F) H_F P_G diag(Kh_G)^-1``; with unit scale factors
    it is the same matrix in acceleration units.
    """
    hm = np.asarray(h, dtype=np.float64)
    n = hm.shape[0]
    kh = np.ones(n) if scale_factors is None else np.asarray(scale_factors, float).reshape(n)
    g, f = list(healthy), list(failed)
    if set(g) & set(f):
        raise ConfigurationError(f"failed: sensors {sorted(set(g) & set(f))} are also healthy")
    p = estimator_matrix(hm, g, sigma)[:, g]
    c: FloatArray = (kh[f, None] * hm[f]) @ p / kh[None, g]
    return c


@dataclass(frozen=True, eq=False)
class SubsetGeometry:
    """Everything the sample loop needs for one set G of sensors in use.

    Attributes (n sensors, r = |G| - 3 parity dimensions)
    ----------
    mask : int
        Bit mask of G.
    members : tuple of int
        Indices in G.
    spans : bool
        G spans 3-D (otherwise every matrix below is empty / NaN and the module is LOST).
    dof : int
        r, the degrees of freedom of the parity test.
    stack : ndarray, shape (3 + n + r + n, n)
        ``[P; H P; V_s; V_w^T V_s]``: one product with m gives ``a_hat`` (3), ``u = H a_hat``
        (n, every sensor's axis reading rebuilt), the whitened parity vector ``p`` (r) and its
        projections ``z_j = v_j . p`` (n). Columns outside G are zero.
    w : ndarray, shape (n,)
        ``w_jj`` of the whitened projector ``W = V_w^T V_w``; zero outside G.
    inv_w : ndarray, shape (n,)
        ``1 / w_jj`` where the sensor is covered by a relation, else zero.
    W : ndarray, shape (n, n)
        Whitened projector (zero rows/columns outside G).
    pair_i, pair_j : ndarray of int, shape (q,)
        Sensor pairs of G whose parity columns are independent (the two-fault test).
    pair_g : ndarray, shape (q, 3)
        ``(g11, g12, g22)``: the inverse of the 2 x 2 Gram ``[[w_ii, w_ij], [w_ij, w_jj]]``.
    cov : ndarray, shape (3, 3)
        Covariance of ``a_hat`` (m^2/s^4).
    u_var : ndarray, shape (n,)
        Variance of ``u_i = h_i . a_hat``, ``diag(H cov H^T)``: sensor i's rebuilt reading.
    bases, detectable, isolable : int
        Measurement bases (independent triples) in G, and the additive faults G can still
        detect / isolate.
    """

    mask: int
    members: tuple[int, ...]
    spans: bool
    dof: int
    stack: FloatArray
    w: FloatArray
    inv_w: FloatArray
    W: FloatArray
    pair_i: IntArray
    pair_j: IntArray
    pair_g: FloatArray
    cov: FloatArray
    u_var: FloatArray
    bases: int
    detectable: int
    isolable: int

    @property
    def P(self) -> FloatArray:
        """Estimator, shape (3, n)."""
        return self.stack[:3]

    @property
    def HP(self) -> FloatArray:
        """``H P``, shape (n, n): every sensor's reading rebuilt from G (acceleration units)."""
        n = self.stack.shape[1]
        return self.stack[3 : 3 + n]

    @property
    def Vs(self) -> FloatArray:
        """Whitened parity matrix applied to m, shape (r, n): ``p = V_s m``."""
        n = self.stack.shape[1]
        return self.stack[3 + n : 3 + n + self.dof]


def _build(
    h: FloatArray, sigma: FloatArray, mask: int, spans: bool, counts: tuple[int, int, int]
) -> SubsetGeometry:
    n = h.shape[0]
    g = list(members_of(mask, n))
    bases, detectable, isolable = counts
    empty_i = np.zeros(0, dtype=np.intp)
    if not spans:
        nan = np.full((3 + 2 * n, n), np.nan)
        return SubsetGeometry(
            mask,
            tuple(g),
            False,
            0,
            nan,
            np.zeros(n),
            np.zeros(n),
            np.zeros((n, n)),
            empty_i,
            empty_i,
            np.zeros((0, 3)),
            np.full((3, 3), np.nan),
            np.full(n, np.nan),
            bases,
            0,
            0,
        )
    hw = h[g] / sigma[g, None]  # whitened H_G
    p = estimator_matrix(h, g, sigma)
    u_svd, _s, _vt = np.linalg.svd(hw, full_matrices=True)
    vw_g = u_svd[:, 3:].T  # (r, |G|), V_w H_w = 0, V_w V_w^T = I
    r = vw_g.shape[0]
    vw = np.zeros((r, n))
    vw[:, g] = vw_g
    vs = vw / sigma[None, :]  # p = V_w (m / sigma)
    w_full = vw.T @ vw
    w = np.diag(w_full).copy()
    inv_w = np.where(w > COVER_TOLERANCE, 1.0 / np.where(w > COVER_TOLERANCE, w, 1.0), 0.0)
    stack = np.vstack([p, h @ p, vs, vw.T @ vs])
    cov = np.asarray(np.linalg.inv(hw.T @ hw), dtype=np.float64)
    pi, pj, pg = [], [], []
    for i, j in itertools.combinations(g, 2):
        a, b, c = w_full[i, i], w_full[i, j], w_full[j, j]
        det = a * c - b * b
        if det > PAIR_TOLERANCE * max(a * c, 1e-300):
            pi.append(i)
            pj.append(j)
            pg.append((c / det, -b / det, a / det))
    return SubsetGeometry(
        mask,
        tuple(g),
        True,
        r,
        np.ascontiguousarray(stack),
        w,
        inv_w,
        w_full,
        np.array(pi, dtype=np.intp),
        np.array(pj, dtype=np.intp),
        np.array(pg, dtype=np.float64).reshape(-1, 3),
        cov,
        np.einsum("ij,jk,ik->i", h, cov, h),
        bases,
        detectable,
        isolable,
    )


_TABLES: dict[tuple[bytes, bytes], GeometryTable] = {}
_TABLES_LIMIT = 16


class GeometryTable:
    """`SubsetGeometry` for every subset of an array's sensors, looked up by bit mask.

    Each subset is built on its first `get` and kept: the table only grows, and a subset's
    geometry is one object for the table's life (the pipeline compares them with ``is``).

    Parameters
    ----------
    array : SensorArray
        The layout (its H is used; scale factors are not needed: matrices act on m = f / Kh).
    sigma : array_like, shape (n,)
        Noise standard deviation of each sensor's m (m/s^2).
    """

    def __init__(self, array: SensorArray, sigma: npt.ArrayLike) -> None:
        self.H: FloatArray = np.array(array.H, dtype=np.float64)
        n = self.H.shape[0]
        self.n = n
        s = np.asarray(sigma, dtype=np.float64).reshape(-1)
        if s.shape != (n,):
            raise ConfigurationError(f"noise_sigma: expected {n} values, got {s.shape[0]}")
        self.sigma: FloatArray = s
        triples = [
            c
            for c in itertools.combinations(range(n), 3)
            if abs(np.linalg.det(self.H[list(c)])) > 1e-9
        ]
        self._triples = [mask_of(c) for c in triples]
        self._cache: dict[int, SubsetGeometry] = {}
        self._max_nonspanning: dict[int, int] = {}
        self.full_mask = (1 << n) - 1

    @classmethod
    def shared(cls, array: SensorArray, sigma: npt.ArrayLike) -> GeometryTable:
        """A table for (array axes, sigma), built once and shared (it is never modified)."""
        s = np.asarray(sigma, dtype=np.float64).reshape(-1)
        key = (np.asarray(array.H).tobytes(), s.tobytes())
        table = _TABLES.get(key)
        if table is None:
            table = cls(array, s)
            _TABLES[key] = table
            if len(_TABLES) > _TABLES_LIMIT:
                _TABLES.pop(next(iter(_TABLES)))
        return table

    def spans(self, mask: int) -> bool:
        """True when the sensors of ``mask`` span 3-D (contain an independent triple)."""
        return any(t & mask == t for t in self._triples)

    def bases(self, mask: int) -> int:
        """Independent sensor triples inside ``mask``."""
        return sum(1 for t in self._triples if t & mask == t)

    def _largest_nonspanning(self, mask: int) -> int:
        # m(G): size of the largest subset of G that does not span 3-D.
        # m(G) = |G| when G does not span, else max_i m(G \ {i}).
        if mask in self._max_nonspanning:
            return self._max_nonspanning[mask]
        if not self.spans(mask):
            value = bin(mask).count("1")
        else:
            value = max(
                self._largest_nonspanning(mask & ~(1 << i)) for i in range(self.n) if mask >> i & 1
            )
        self._max_nonspanning[mask] = value
        return value

    def fault_capacity(self, mask: int) -> tuple[int, int]:
        """(detectable, isolable) additive faults for the sensors of ``mask``.

        Detectable f: every subset of |G| - f sensors spans; isolable f: every subset of
        |G| - 2f spans (docs/analysis.md, "Why these criteria"). Both are 0 when G does not span.
        """
        if not self.spans(mask):
            return 0, 0
        size = bin(mask).count("1")
        free = size - self._largest_nonspanning(mask) - 1
        return free, free // 2

    def get(self, mask: int) -> SubsetGeometry:
        """The geometry of the sensor set ``mask`` (computed on first use, then cached)."""
        geo = self._cache.get(mask)
        if geo is None:
            if not 0 <= mask <= self.full_mask:
                raise ConfigurationError(f"mask: {mask!r} outside 0..{self.full_mask}")
            spans = self.spans(mask)
            detectable, isolable = self.fault_capacity(mask)
            built = _build(
                self.H, self.sigma, mask, spans, (self.bases(mask), detectable, isolable)
            )
            # a table shared by pipelines in two threads may build a set twice: keep the first
            geo = self._cache.setdefault(mask, built)
        return geo

    def __getitem__(self, mask: int) -> SubsetGeometry:
        return self.get(mask)
