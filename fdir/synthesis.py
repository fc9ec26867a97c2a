"""Structure synthesis: the document's morphological analysis and our continuous optimisation.

Two parts (FDIR.md "Synthesis"):

1. :func:`enumerate_variants` makes the document's morphological analysis executable: every
   allocation of N sensors over the catalogue directions, the document's requirements applied
   (triple redundancy of every measuring direction, relations of at most three sensors,
   optionally a required number of isolable additive faults), the survivors ranked by the
   comparison criteria.
2. :func:`optimise_layout` goes past the catalogue: N - 3 free unit axes added to x, y, z,
   chosen to isolate as many additive faults as the sensor count allows (with a conditioning
   margin), then to maximise the smallest isolation angle, the precision index being the
   tie-break. Its results for N = 4..9 are recorded in ``fdir.presets.OPTIMISED_SKEW_AXES``.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize

from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray

log = logging.getLogger(__name__)

#: Smallest sensor count the toolkit synthesises (three primaries and one spare).
MIN_SENSORS = 4
#: Largest sensor count ``optimise_layout`` accepts (the subset surrogate grows as C(n, k)).
MAX_OPTIMISED_SENSORS = 12

# -- figures of merit -----------------------------------------------------------------------


def precision_bound(n: int) -> float:
    """Smallest ``trace((H^T H)^-1)`` of n unit axes of which three are x, y, z.

    With ``H^T H = I + M``, ``M`` the sum of the m = n - 3 free axes' outer products
    (trace m, rank <= min(m, 3)): for m >= 3 ``M = (m/3) I`` is reachable and the bound is the
    global optimum 9/n. For m < 3 the eigenvalues mu_1..mu_m of M sum to m and the trace is
    ``(3 - m) + sum 1/(1 + mu_k)``, smallest (convexity) at mu_k = 1: 2.5 for n = 4, 2.0 for
    n = 5 -- above 9/n (2.25, 1.8) for any layout that keeps the orthogonal primaries.
    """
    if n < MIN_SENSORS:
        raise ConfigurationError(f"n: {n} sensors, at least {MIN_SENSORS} are needed")
    m = n - 3
    if m >= 3:
        return 9.0 / n
    return (3 - m) + m / 2.0


def isolation_target(n: int) -> int:
    """The most additive faults n sensors can isolate: the largest f with n - 2f >= 3.

    Isolating f faults needs every subset of n - 2f sensors to span 3-D, which needs
    n - 2f >= 3; generic axes reach it.
    """
    if n < MIN_SENSORS:
        raise ConfigurationError(f"n: {n} sensors, at least {MIN_SENSORS} are needed")
    return (n - 3) // 2


@dataclass(frozen=True)
class LayoutFigures:
    """Invariants of a layout that the optimiser trades (independent of sign and order).

    Attributes
    ----------
    n : int
        Number of sensors.
    isolation_target : int
        f for which the subset margin is computed (subsets of n - 2f sensors).
    min_isolation_angle_deg : float
        Smallest angle between two fault directions in parity space (0 when n = 4).
    min_subset_singular_value : float
        Smallest singular value over every (n - 2f)-subset of rows of H (1.0 when f = 0).
    min_parity_weight : float
        ``min_j w_jj``: the weakest sensor's share of the parity space (detection sensitivity).
    precision_index : float
        ``trace((H^T H)^-1)``.
    """

    n: int
    isolation_target: int
    min_isolation_angle_deg: float
    min_subset_singular_value: float
    min_parity_weight: float
    precision_index: float


class _Evaluator:
    """Vectorised invariants of ``H = [I; free axes]`` for one n and isolation target."""

    def __init__(self, n: int, target: int) -> None:
        self.n = n
        self.target = target
        k = n - 2 * target
        self.subsets: npt.NDArray[np.intp] | None = (
            np.array(list(itertools.combinations(range(n), k)), dtype=np.intp)
            if target > 0
            else None
        )
        self.pairs = np.triu_indices(n, 1)

    def parts(self, h: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """(pair angles in rad, subset smallest singular values, diag W, precision index)."""
        g_inv = np.linalg.inv(h.T @ h)
        # W = I - H (H^T H)^-1 H^T, the parity-space projector
        w = np.eye(self.n) - h @ g_inv @ h.T
        d = np.clip(np.diag(w), 0.0, None)
        i, j = self.pairs
        denom = np.sqrt(d[i] * d[j])
        cos = np.where(denom > 1e-12, np.abs(w[i, j]) / np.maximum(denom, 1e-300), 1.0)
        # isolation angle of sensors i, j: acos(|w_ij| / sqrt(w_ii w_jj))
        angles = np.arccos(np.clip(cos, 0.0, 1.0))
        if self.subsets is None:
            sv = np.ones(1)
        else:
            # G_S = H_S^T H_S = sum over the subset of h_i h_i^T; sigma_min(H_S) = sqrt(lambda_min)
            outer = h[:, :, None] * h[:, None, :]
            sv = np.sqrt(
                np.clip(smallest_eigenvalues_3x3(outer[self.subsets].sum(axis=1)), 0, None)
            )
        return angles, sv, d, float(np.trace(g_inv))

    def figures(self, h: FloatArray) -> LayoutFigures:
        angles, sv, d, prec = self.parts(h)
        return LayoutFigures(
            n=self.n,
            isolation_target=self.target,
            min_isolation_angle_deg=float(np.degrees(angles.min())),
            min_subset_singular_value=float(sv.min()),
            min_parity_weight=float(d.min()),
            precision_index=prec,
        )


def smallest_eigenvalues_3x3(a: FloatArray) -> FloatArray:
    """Smallest eigenvalue of each symmetric 3 x 3 matrix, closed form (trigonometric).

    Parameters
    ----------
    a : ndarray, shape (k, 3, 3)
        Symmetric matrices.

    Returns
    -------
    ndarray, shape (k,)
    """
    # q = tr(A)/3, p = sqrt(tr((A - qI)^2)/6), B = (A - qI)/p, r = det(B)/2;
    # lambda_min = q + 2 p cos(acos(r)/3 + 2 pi/3)
    q = np.trace(a, axis1=1, axis2=2) / 3.0
    off = a[:, 0, 1] ** 2 + a[:, 0, 2] ** 2 + a[:, 1, 2] ** 2
    dev = (a[:, 0, 0] - q) ** 2 + (a[:, 1, 1] - q) ** 2 + (a[:, 2, 2] - q) ** 2 + 2.0 * off
    p = np.sqrt(dev / 6.0)
    safe = np.where(p > 1e-15, p, 1.0)
    b00, b11, b22 = (a[:, 0, 0] - q) / safe, (a[:, 1, 1] - q) / safe, (a[:, 2, 2] - q) / safe
    b01, b02, b12 = a[:, 0, 1] / safe, a[:, 0, 2] / safe, a[:, 1, 2] / safe
    det_b = (
        b00 * (b11 * b22 - b12 * b12)
        - b01 * (b01 * b22 - b12 * b02)
        + b02 * (b01 * b12 - b11 * b02)
    )
    r = np.clip(det_b / 2.0, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    lam: FloatArray = np.where(p > 1e-15, q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0), q)
    return lam


def layout_figures(h: npt.ArrayLike, target: int | None = None) -> LayoutFigures:
    """The optimiser's invariants of any layout H, shape (n, 3).

    ``target`` defaults to :func:`isolation_target` of n.
    """
    hm = np.asarray(h, dtype=np.float64)
    if hm.ndim != 2 or hm.shape[1] != 3:
        raise ConfigurationError(f"H: expected shape (n, 3), got {hm.shape}")
    n = hm.shape[0]
    f = isolation_target(n) if target is None else target
    if f < 0 or n - 2 * f < 3:
        raise ConfigurationError(f"target: {f} isolable faults need n - 2f >= 3, n is {n}")
    return _Evaluator(n, f).figures(hm)


# -- continuous optimisation ------------------------------------------------------------------


@dataclass(frozen=True)
class OptimisationSettings:
    """Knobs of :func:`optimise_layout` (defaults are the ones that made the recorded presets).

    Attributes
    ----------
    starts : int
        Number of random starting layouts (multi-start).
    seed : int
        Seed of ``numpy.random.default_rng`` for the starts.
    margin : float
        Every (n - 2f)-subset of rows of H must have its smallest singular value >= margin
        (f = the isolation target): isolation that survives axis errors and noise, not only
        a rank condition.
    precision_tolerance : float
        ``precision_index <= (1 + tolerance) * precision_bound(n)``.
    tie_weight : float
        Weight of ``precision_index / precision_bound`` against the angle in radians.
    max_iterations : int
        SLSQP iteration limit of a polishing run.
    screen_iterations : int
        SLSQP iteration limit of the short screening run every start gets.
    polish : int
        How many of the best screened starts are run to convergence.
    """

    starts: int = 32
    seed: int = 20261212
    margin: float = 0.1
    precision_tolerance: float = 0.04
    tie_weight: float = 1e-3
    max_iterations: int = 400
    screen_iterations: int = 30
    polish: int = 8

    def __post_init__(self) -> None:
        if self.starts < 1:
            raise ConfigurationError(f"starts: {self.starts}, at least 1 is needed")
        if not 0.0 <= self.margin < 1.0:
            raise ConfigurationError(f"margin: {self.margin}, expected 0 <= margin < 1")
        if not 0.0 <= self.precision_tolerance <= 1.0:
            raise ConfigurationError(
                f"precision_tolerance: {self.precision_tolerance}, expected within [0, 1]"
            )
        for field_name in ("max_iterations", "screen_iterations", "polish"):
            value = getattr(self, field_name)
            if value < 1:
                raise ConfigurationError(f"{field_name}: {value}, at least 1 is needed")


@dataclass(frozen=True)
class OptimisedLayout:
    """The result of :func:`optimise_layout`.

    Attributes
    ----------
    n : int
        Number of sensors.
    free_axes : ndarray, shape (n - 3, 3)
        The optimised unit axes added to x, y, z (rounded, renormalised, canonical sign/order).
    figures : LayoutFigures
        Invariants of the rounded layout.
    precision_bound : float
        :func:`precision_bound` of n.
    feasible_starts : int
        How many of the polished candidates ended feasible.
    starts : int
        How many starts were run.
    """

    n: int
    free_axes: FloatArray
    figures: LayoutFigures
    precision_bound: float
    feasible_starts: int
    starts: int

    @property
    def H(self) -> FloatArray:
        """Full measurement matrix, shape (n, 3): x, y, z then the (renormalised) free axes."""
        free = self.free_axes / np.linalg.norm(self.free_axes, axis=1, keepdims=True)
        h: FloatArray = np.vstack([np.eye(3), free])
        return h


def _axes_from_angles(p: FloatArray) -> FloatArray:
    """Unit vectors from (azimuth, elevation) pairs in radians, p shape (2m,) -> (m, 3)."""
    az, el = p[0::2], p[1::2]
    # h = (cos el cos az, cos el sin az, sin el)
    v: FloatArray = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return v


def canonical_axes(axes: npt.ArrayLike, decimals: int = 6) -> FloatArray:
    """Fix the sign (largest component positive), round and sort free axes.

    Parameters
    ----------
    axes : array_like, shape (m, 3)
    decimals : int
        Rounding of the recorded numbers.

    Returns
    -------
    ndarray, shape (m, 3)
        Rows of norm 1 within ``10**-decimals`` (renormalise before use, as
        ``SensorArray.from_vectors`` does); the sign of an axis changes no invariant.
    """
    a = np.array(axes, dtype=np.float64).reshape(-1, 3)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    for row in a:
        k = int(np.argmax(np.abs(row) + 1e-9 * np.arange(3)[::-1]))
        if row[k] < 0.0:
            row *= -1.0
    a = np.round(a, decimals)
    order = sorted(range(a.shape[0]), key=lambda i: tuple(-a[i]))
    out: FloatArray = a[order]
    return out


def optimise_layout(n: int, settings: OptimisationSettings | None = None) -> OptimisedLayout:
    """Optimise n - 3 free unit axes added to x, y, z.

    Lexicographic aims, as an epigraph problem solved by SLSQP from ``settings.starts``
    random starts (fixed seed), the best start polished by a second SLSQP run:

    1. isolate f = :func:`isolation_target` (n) additive faults with a margin: every subset of
       n - 2f rows has smallest singular value >= ``margin`` (constraint);
    2. precision ``trace((H^T H)^-1) <= (1 + tol) * precision_bound(n)`` (constraint);
    3. maximise t = the smallest isolation angle (for n = 4, where every isolation angle is
       0, the smallest parity weight ``min_j w_jj`` instead: the best worst-case detection);
    4. minus ``tie_weight * precision / bound`` in the objective as the tie-break.

    Parameters
    ----------
    n : int
        Number of sensors, 4 <= n <= MAX_OPTIMISED_SENSORS.
    settings : OptimisationSettings, optional

    Returns
    -------
    OptimisedLayout
    """
    s = settings or OptimisationSettings()
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise ConfigurationError(f"n: {n!r} is not an integer")
    if not MIN_SENSORS <= n <= MAX_OPTIMISED_SENSORS:
        raise ConfigurationError(
            f"n: {n} sensors, expected {MIN_SENSORS} <= n <= {MAX_OPTIMISED_SENSORS}"
        )
    n = int(n)
    m = n - 3
    target = isolation_target(n)
    ev = _Evaluator(n, target)
    bound = precision_bound(n)
    limit = (1.0 + s.precision_tolerance) * bound
    eye = np.eye(3)

    def layout(p: FloatArray) -> FloatArray:
        h: FloatArray = np.vstack([eye, _axes_from_angles(p)])
        return h

    def aim(p: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        angles, sv, d, prec = ev.parts(layout(p))
        merit = angles if target > 0 else d
        return merit, sv, prec

    def objective(z: FloatArray) -> float:
        h = layout(z[:-1])
        prec = float(np.trace(np.linalg.inv(h.T @ h)))
        return float(-z[-1] + s.tie_weight * prec / bound)

    def objective_gradient(z: FloatArray) -> FloatArray:
        # d trace(G^-1) / d h_i = -2 G^-2 h_i (G = H^T H); chain rule through (az, el)
        p = z[:-1]
        free = _axes_from_angles(p)
        h = np.vstack([eye, free])
        g_inv = np.linalg.inv(h.T @ h)
        d_h = -2.0 * free @ (g_inv @ g_inv)  # (m, 3), G^-2 symmetric
        az, el = p[0::2], p[1::2]
        d_az = np.column_stack([-np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.zeros(m)])
        d_el = np.column_stack([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), np.cos(el)])
        grad = np.empty(2 * m + 1)
        grad[0:-1:2] = np.sum(d_h * d_az, axis=1)
        grad[1:-1:2] = np.sum(d_h * d_el, axis=1)
        grad[:-1] *= s.tie_weight / bound
        grad[-1] = -1.0
        return grad

    def constraints(z: FloatArray) -> FloatArray:
        merit, sv, prec = aim(z[:-1])
        parts = [merit - z[-1], np.array([limit - prec])]
        if target > 0:
            parts.append(sv - s.margin)
        return np.concatenate(parts)

    def solve(z0: FloatArray, iterations: int) -> tuple[FloatArray, float, float]:
        """SLSQP from z0: (z, objective, worst constraint violation (<= 0 when feasible))."""
        res = minimize(
            objective,
            z0,
            jac=objective_gradient,
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": constraints}],
            options={"maxiter": iterations, "ftol": 1e-12},
        )
        z = np.asarray(res.x, dtype=np.float64)
        return z, float(objective(z)), float(max(0.0, -constraints(z).min()))

    # Screening: every start gets a short SLSQP run; the most promising ones are then run to
    # convergence (a violated constraint ranks a candidate behind every feasible one).
    rng = np.random.default_rng(s.seed)
    screened: list[tuple[float, float, FloatArray]] = []
    for _ in range(s.starts):
        v = rng.standard_normal((m, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        p0 = np.column_stack([np.arctan2(v[:, 1], v[:, 0]), np.arcsin(v[:, 2])]).ravel()
        z0 = np.append(p0, aim(p0)[0].min())
        z, value, violation = solve(z0, s.screen_iterations)
        screened.append((violation, value, z))
    screened.sort(key=lambda c: (c[0] > 1e-3, c[1]))
    best: tuple[FloatArray, float] | None = None
    feasible = 0
    for _violation, _value, z_start in screened[: s.polish]:
        z, value, violation = solve(z_start, s.max_iterations)
        if violation <= 1e-7:
            feasible += 1
            if best is None or value < best[1]:
                best = (z, value)
    if best is None:
        raise ConfigurationError(
            f"n: {n}, no feasible layout found from {s.starts} starts "
            f"(margin {s.margin}, precision tolerance {s.precision_tolerance})"
        )
    z = best[0]
    free = canonical_axes(_axes_from_angles(z[:-1]))
    figures = ev.figures(np.vstack([eye, free / np.linalg.norm(free, axis=1, keepdims=True)]))
    log.debug("optimised n=%d: %s (%d/%d feasible starts)", n, figures, feasible, s.starts)
    return OptimisedLayout(
        n=n,
        free_axes=free,
        figures=figures,
        precision_bound=bound,
        feasible_starts=feasible,
        starts=s.starts,
    )
