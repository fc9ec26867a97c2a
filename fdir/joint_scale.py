"""Which sets of sensors can explain a window's parity as scale-factor faults.

The sequential test estimates each sensor's scale error from its own leave-one-out residual.
Two faulty sensors leak into every other sensor's residual, and the sensor whose estimate then
lies farthest outside the healthy band can be a third, healthy one (a pair on one axis of the
three-per-axis layout makes the third sensor of that axis look like the culprit). The joint
fit below estimates all scale errors at once and asks, for a candidate fault set F, whether
every sensor outside F can be healthy.

The window's normal equations: with ``x_t = u_t / sigma`` (each sensor's axis reading,
whitened) and W the parity projector of the sensor set, a scale-error vector e moves the
projected parity by ``z_t = W diag(x_t) e``, so over the window (weights ``lambda^k c``)

    G e = g,   G = sum lambda^k c diag(x) W diag(x),   g = sum lambda^k c diag(x) z.

G is singular along the errors no parity sees: the common scale error of every sensor, and on
layouts with parallel sensors the common error of each group (and along any direction the
window did not excite). Those directions are free: an explanation may add any combination of
them. Hypothesis F is *consistent* when some such combination brings every sensor outside F
inside its healthy band, ``|e_i| <= e0 + z se_i`` (e0 the largest healthy scale error, se_i
the standard error of the joint estimate of e_i).

The culprit rule built on it (`explains`): a candidate j may be named when the single fault
{j} is consistent and no other single fault is (while the window leaves much undetermined,
during a coast or early in a burn along one axis, many are, and naming one would be a guess),
or when no single fault is consistent, some pair containing j is, and no pair without j is
(two faults, j surely one of them); otherwise the faults are not isolated and the answer is
UNISOLATED.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fdir.analysis import ambiguity_dimension
from fdir.geometry import FloatArray

#: Normalised eigenvalues of G below this fraction of the largest are free directions.
FREE_EIGENVALUE = 1e-9


@dataclass(frozen=True)
class JointFit:
    """The joint least-squares scale errors of one window.

    Attributes
    ----------
    active : ndarray of bool, shape (n,)
        Sensors the window measured (``G_ii > 0``).
    estimate : ndarray, shape (n,)
        Minimum-norm joint estimate (zero outside ``active``).
    tolerance : ndarray, shape (n,)
        ``e0 + z se_i``: how far from zero sensor i's error may be and the sensor be healthy.
    free : ndarray, shape (n, m)
        Directions the window leaves undetermined (columns; m may be 0).
    """

    active: npt.NDArray[np.bool_]
    estimate: FloatArray
    tolerance: FloatArray
    free: FloatArray


def joint_fit(
    gram: FloatArray, g: FloatArray, kappa: FloatArray, e0: float, z: float, precision: float
) -> JointFit:
    """Solve ``G e = g`` over the measured sensors; directions G does not fix are free.

    Parameters
    ----------
    gram : ndarray, shape (n, n)
        The window's Gram matrix G.
    g : ndarray, shape (n,)
        The window's right-hand side.
    kappa : ndarray, shape (n,)
        Variance factor of the forgetting window per sensor (``B2 / B``): the estimate's
        covariance is ``kappa G^-1``.
    e0 : float
        Largest healthy scale error.
    z : float
        Standard errors allowed beyond e0.
    precision : float
        Directions of e whose standard error exceeds this are free (undetermined).
    """
    n = gram.shape[0]
    diag = np.diag(gram).copy()
    active = diag > 0.0
    idx = np.flatnonzero(active)
    estimate = np.zeros(n)
    tolerance = np.full(n, math.inf)
    if idx.size == 0:
        return JointFit(active, estimate, tolerance, np.zeros((n, 0)))
    d = np.sqrt(diag[idx])
    c = gram[np.ix_(idx, idx)] / np.outer(d, d)
    lam, q = np.linalg.eigh(0.5 * (c + c.T))
    # a direction is free when the window measures it worse than ``precision``: the common
    # scale error is not exactly null here (the readings u are rebuilt from noisy sensors),
    # and its least-squares value would be noise of tens of percent
    k_med = float(np.median(kappa[idx]))
    spread = np.abs(q / d[:, None]).max(axis=0)
    with np.errstate(divide="ignore"):
        sd = np.sqrt(k_med / np.maximum(lam, 0.0)) * spread
    keep = (lam > FREE_EIGENVALUE * float(lam.max())) & (sd <= precision)
    inv = (q[:, keep] / lam[keep]) @ q[:, keep].T  # pseudo-inverse, normalised coordinates
    estimate[idx] = (inv @ (g[idx] / d)) / d
    var = np.diag(inv) / (d * d) * kappa[idx]
    tolerance[idx] = e0 + z * np.sqrt(np.maximum(var, 0.0))
    free = np.zeros((n, int((~keep).sum())))
    free[idx] = q[:, ~keep] / d[:, None]
    return JointFit(active, estimate, tolerance, free)


def _free_interval(
    col: FloatArray, e: FloatArray, tol: FloatArray, scale: float
) -> tuple[float, float] | None:
    """The values of c with ``|e_i + col_i c| <= tol_i`` for every row: an interval, or None.

    Rows whose ``col_i`` is below ``1e-12 scale`` do not move with c and must hold as they
    are; when no row moves, every c does (the interval is unbounded).
    """
    fixed = np.abs(col) < 1e-12 * scale
    if np.any(np.abs(e[fixed]) > tol[fixed]):
        return None
    a, ev, tv = col[~fixed], e[~fixed], tol[~fixed]
    if a.size == 0:
        return (-math.inf, math.inf)
    lo = float(np.minimum((-tv - ev) / a, (tv - ev) / a).max())
    hi = float(np.maximum((-tv - ev) / a, (tv - ev) / a).min())
    return (lo, hi) if lo <= hi else None


def consistent(fit: JointFit, faulty: tuple[int, ...]) -> bool:
    """Can every measured sensor outside ``faulty`` be healthy, given the free directions?

    A feasibility problem: find c with ``|e_i + (N c)_i| <= tol_i`` for every measured i not
    in ``faulty`` (N the free directions). With no free direction it is a comparison; with one
    an intersection of intervals; otherwise a small linear programme.
    """
    rows = fit.active.copy()
    rows[list(faulty)] = False
    e = fit.estimate[rows]
    tol = fit.tolerance[rows]
    free = fit.free[rows]
    if e.size == 0:
        return True
    if free.shape[1] == 0 or not np.any(free):
        return bool(np.all(np.abs(e) <= tol))
    if free.shape[1] == 1:
        col = free[:, 0]
        return _free_interval(col, e, tol, float(np.abs(col).max())) is not None
    from scipy.optimize import linprog

    # minimise s subject to -tol - s <= e + N c <= tol + s, s >= 0: feasible iff s = 0
    m = free.shape[1]
    k = e.size
    a_ub = np.vstack(
        [
            np.hstack([free, -np.ones((k, 1))]),
            np.hstack([-free, -np.ones((k, 1))]),
        ]
    )
    b_ub = np.concatenate([tol - e, tol + e])
    cost = np.zeros(m + 1)
    cost[-1] = 1.0
    bounds = [(None, None)] * m + [(0.0, None)]
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0:
        return False
    return bool(float(res.x[-1]) <= 1e-9 * float(np.max(tol)))


def error_range(fit: JointFit, sensor: int, out: Sequence[int] = ()) -> tuple[float, float] | None:
    """The range of ``sensor``'s scale error over every explanation in which it alone is faulty.

    The free directions let an explanation add ``N c`` to the joint estimate; those that keep
    every other measured sensor (but the ones in ``out``) inside its healthy band move
    ``sensor``'s own error over an interval, returned as ``(low, high)``. None when no such
    explanation exists (the single fault of ``sensor`` is not consistent). Without free
    directions the interval is the estimate itself. The minimum-norm estimate is one point
    of it, and where the common error of every sensor is free (four sensors: a uniform scale
    error moves no parity) it is not the faulty sensor's error: it spreads the fault over
    all of them.
    """
    rows = fit.active.copy()
    rows[[sensor, *out]] = False
    e, tol, free = fit.estimate[rows], fit.tolerance[rows], fit.free[rows]
    own_e = float(fit.estimate[sensor])
    own = fit.free[sensor]
    m = free.shape[1]
    if m == 0 or not np.any(fit.free):
        return (own_e, own_e) if bool(np.all(np.abs(e) <= tol)) else None
    if m == 1:
        scale = float(np.abs(fit.free[:, 0]).max())
        interval = _free_interval(free[:, 0], e, tol, scale)
        if interval is None:
            return None
        lo, hi = interval
        step = float(own[0])
        if math.isinf(lo) and abs(step) < 1e-12 * scale:
            return (own_e, own_e)  # nothing bounds c, and c does not move this sensor
        ends = (own_e + step * lo, own_e + step * hi)
        return (min(ends), max(ends))
    from scipy.optimize import linprog

    # the extremes of own . c over the polytope |e_i + N_i c| <= tol_i
    a_ub = np.vstack([free, -free])
    b_ub = np.concatenate([tol - e, tol + e])
    bounds = [(None, None)] * m
    extremes: list[float] = []
    for sign in (1.0, -1.0):
        res = linprog(sign * own, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
        if res.status == 2:
            return None
        extremes.append(own_e + sign * float(res.fun) if res.status == 0 else -sign * math.inf)
    return (min(extremes), max(extremes))


def explains(fit: JointFit, candidate: int, out: Sequence[int] = ()) -> bool:
    """May ``candidate`` be named the culprit? (the rule of the module docstring).

    ``out``: sensors already out of service; every explanation may take them as faulty.
    """
    return candidate in culprits(fit, [i for i in out if i != candidate])


def culprits(fit: JointFit, out: Sequence[int] = ()) -> list[int]:
    """Every sensor `explains` would let be named (the same rule, for all sensors at once).

    The one sensor that alone explains the window; or, when none does, the sensors common to
    every pair that does; otherwise none.
    """
    known = tuple(int(i) for i in out)
    sensors = [int(i) for i in np.flatnonzero(fit.active) if int(i) not in known]
    singles = [k for k in sensors if consistent(fit, (k, *known))]
    if singles:
        return singles if len(singles) == 1 else []
    pairs = [p for p in itertools.combinations(sensors, 2) if consistent(fit, (*p, *known))]
    if not pairs:
        return []
    common = set(pairs[0]).intersection(*pairs[1:])
    return sorted(common)


def certain_culprits(fit: JointFit, out: Sequence[int] = ()) -> list[int]:
    """The sensors that belong to every fault set of one or two sensors that explains the window.

    `culprits` prefers one fault to two: a single consistent sensor is named even when a pair
    without it explains the window as well. Where double faults must not be guessed (a burn
    along one axis sees each scale error in one direction only, and on a five-sensor layout
    any pair then fits the parity exactly), a culprit must be common to every explanation.
    """
    known = tuple(int(i) for i in out)
    sensors = [int(i) for i in np.flatnonzero(fit.active) if int(i) not in known]
    singles = {k for k in sensors if consistent(fit, (k, *known))}
    if len(singles) > 1:
        return []
    common: set[int] | None = set(singles) if singles else None
    for pair in itertools.combinations(sensors, 2):
        # a pair holding the consistent single is consistent and keeps it in common
        if singles & set(pair) or not consistent(fit, (*pair, *known)):
            continue
        common = set(pair) if common is None else common & set(pair)
        if not common:
            return []  # two explanations share no sensor: no more feasibility problems
    return sorted(common or ())


def named_culprits(fit: JointFit, structural: int, out: Sequence[int] = ()) -> list[int]:
    """The culprits a window may name, by how much its excitation has measured.

    ``structural`` is the number of scale-error combinations no excitation reveals on the
    window's sensors (`fdir.analysis.ambiguity_dimension`: the common error, and one per axis
    of parallel sensors). When the window leaves no other direction free, a single fault that
    explains it is preferred to a pair (`culprits`): a pair can then mimic it only by a
    coincidence of its sizes. When the excitation left more free (a burn along one axis),
    pairs fit for want of data, not by coincidence, and only `certain_culprits` may be named.
    """
    if fit.free.shape[1] > structural:
        return certain_culprits(fit, out)
    return culprits(fit, out)


class StructuralAmbiguity:
    """``ambiguity_dimension`` of a layout's sensor sets, computed once per set."""

    def __init__(self, h: npt.ArrayLike) -> None:
        self._h = np.asarray(h, dtype=np.float64)
        self._known: dict[tuple[int, ...], int] = {}

    def of(self, sensors: npt.NDArray[np.bool_]) -> int:
        """The dimension for the sensors flagged in ``sensors``."""
        key = tuple(int(i) for i in np.flatnonzero(sensors))
        value = self._known.get(key)
        if value is None:
            rows = self._h[list(key)]
            value = self._known[key] = ambiguity_dimension(rows, range(len(key)))
        return value
