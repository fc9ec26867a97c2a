"""Structure synthesis, the continuous part: unit axes optimised past the catalogue.

:func:`optimise_layout` chooses unit axes to isolate as many additive faults as the sensor
count allows (with a conditioning margin), then to maximise the smallest isolation angle, the
precision index being a constraint and the tie-break. Two axis modes: ``"free"`` (all N axes
free, the overall rotation fixed by A1 = +x and A2 in the xy plane) and ``"primaries"`` (x, y,
z kept, N - 3 free axes added). Its results for N = 4..9 are recorded in
``fdir.presets.OPTIMISED_AXES`` (mode per N in ``fdir.presets.OPTIMISED_MODES``); the
document's S4, S5 are the primaries-mode axes for N = 5 (``fdir.presets.SEED5_SKEW_AXES``).
The figures of merit both parts of the synthesis rank layouts by (:func:`layout_figures`)
live here too; the document's morphological analysis over the catalogue is
`fdir.morphology` (docs/synthesis.md).
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

# scipy is imported inside the functions that use it: loading it takes longer than most
# commands' own work (accelgw --help, accelgw analyze), and not every caller needs it
from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray
from fdir.presets import OPTIMISED_MODES

log = logging.getLogger(__name__)

#: Smallest sensor count the toolkit synthesises (three primaries and one spare).
MIN_SENSORS = 4
#: Largest sensor count ``optimise_layout`` accepts (the subset surrogate grows as C(n, k)).
MAX_OPTIMISED_SENSORS = 12

#: Axis mode: every one of the n axes is free (the overall rotation is fixed by putting A1
#: on +x and A2 in the xy plane, which leaves 2n - 3 parameters).
MODE_FREE = "free"
#: Axis mode: x, y, z are kept (the document's orthogonal primaries), n - 3 axes are free.
MODE_PRIMARIES = "primaries"
AXIS_MODES: tuple[str, ...] = (MODE_FREE, MODE_PRIMARIES)

#: Half-angle of the cone on which n equally spaced axes give H^T H = (n/3) I:
#: cos^2 = 1/3, i.e. acos(1/sqrt 3) = 54.7356 deg.
CONE_HALF_ANGLE_RAD = float(np.arccos(1.0 / np.sqrt(3.0)))


def check_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`AXIS_MODES`, else ConfigurationError naming it."""
    if mode not in AXIS_MODES:
        raise ConfigurationError(f"mode: {mode!r}, expected one of {', '.join(AXIS_MODES)}")
    return mode


def default_mode(n: int) -> str:
    """The axis mode of the recorded ``opt-N`` preset (``fdir.presets.OPTIMISED_MODES``);
    :data:`MODE_FREE` for an n without a recorded preset."""
    return OPTIMISED_MODES.get(f"opt-{int(n)}", MODE_FREE)


# -- figures of merit -----------------------------------------------------------------------


def precision_bound(n: int, mode: str) -> float:
    """Smallest ``trace((H^T H)^-1)`` of n unit axes in the given axis mode.

    Free axes: ``trace(G^-1) >= 9 / trace(G) = 9/n`` (arithmetic vs harmonic mean of the
    eigenvalues of G = H^T H, whose trace is n), with equality iff ``G = (n/3) I``, reached
    for every n >= 3 (e.g. :func:`cone_axes`).

    x, y, z kept: ``H^T H = I + M``, ``M`` the sum of the m = n - 3 free axes' outer products
    (trace m, rank <= min(m, 3)): for m >= 3 ``M = (m/3) I`` is reachable and the bound is
    9/n again. For m < 3 the eigenvalues mu_1..mu_m of M sum to m and the trace is
    ``(3 - m) + sum 1/(1 + mu_k)``, smallest (convexity) at mu_k = 1: 2.5 for n = 4, 2.0 for
    n = 5 -- above 9/n (2.25, 1.8) for any layout that keeps the orthogonal primaries.
    """
    if n < MIN_SENSORS:
        raise ConfigurationError(f"n: {n} sensors, at least {MIN_SENSORS} are needed")
    m = n - 3
    if check_mode(mode) == MODE_FREE or m >= 3:
        return 9.0 / n
    return (3 - m) + m / 2.0


def cone_axes(n: int) -> FloatArray:
    """n axes equally spaced in azimuth on the cone of half-angle acos(1/sqrt 3) about z.

    ``H^T H = (n/3) I`` for n >= 3: the x and y diagonal terms are n sin^2(theta)/2 = n/3,
    the z term n cos^2(theta) = n/3, the cross terms sums of cos/sin over a full turn (zero).
    The first axis is in the xz plane.

    Returns
    -------
    ndarray, shape (n, 3)
    """
    if n < 3:
        raise ConfigurationError(f"n: {n} axes, at least 3 are needed for a cone")
    phi = 2.0 * np.pi * np.arange(n) / n
    s, c = np.sin(CONE_HALF_ANGLE_RAD), np.cos(CONE_HALF_ANGLE_RAD)
    h: FloatArray = np.column_stack([s * np.cos(phi), s * np.sin(phi), np.full(n, c)])
    return h


def isolation_target(n: int) -> int:
    """The most additive faults n sensors can isolate: the largest f with n - 2f >= 3.

    Isolating f faults needs every subset of n - 2f sensors to span 3-D, which needs
    n - 2f >= 3; generic axes reach it.
    """
    if n < MIN_SENSORS:
        raise ConfigurationError(f"n: {n} sensors, at least {MIN_SENSORS} are needed")
    return (n - 3) // 2


#: Additive faults the optimised layouts isolate by default: the document's "any two
#: failures" (opt-7..9 isolate two, opt-5..6 one; docs/synthesis.md, "The problem"), capped
#: by what n allows.
DEFAULT_ISOLATION = 2


def default_isolation(n: int) -> int:
    """``min(isolation_target(n), DEFAULT_ISOLATION)``: 0, 1, 1, 2, 2, 2 for n = 4..9."""
    return min(isolation_target(n), DEFAULT_ISOLATION)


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


def _axes_from_angles(p: FloatArray) -> FloatArray:
    """Unit vectors from (azimuth, elevation) pairs in radians, p shape (2m,) -> (m, 3)."""
    az, el = p[0::2], p[1::2]
    # h = (cos el cos az, cos el sin az, sin el)
    v: FloatArray = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return v


def _angle_derivatives(p: FloatArray) -> FloatArray:
    """d h / d p for (azimuth, elevation) pairs p, shape (2m,) -> (2m, 3); row j is the
    derivative of axis j // 2 in p_j."""
    az, el = p[0::2], p[1::2]
    m = az.size
    delta = np.empty((2 * m, 3))
    # d h / d az = (-cos el sin az, cos el cos az, 0)
    delta[0::2] = np.column_stack([-np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.zeros(m)])
    # d h / d el = (-sin el cos az, -sin el sin az, cos el)
    delta[1::2] = np.column_stack([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), np.cos(el)])
    return delta


class _Parametrisation:
    """The rows of H as functions of the optimiser's parameters p, for one n and axis mode.

    ``primaries``: ``H = [I; h(az_1, el_1); ...; h(az_m, el_m)]``, m = n - 3, p of size 2m.
    ``free``: ``H = [e_x; (cos a, sin a, 0); h(az_3, el_3); ...; h(az_n, el_n)]``, p =
    (a, az_3, el_3, ...) of size 2n - 3: the three degrees of freedom of the overall rotation
    are removed (A1 on +x, A2 in the xy plane), so results differ only by the layout's own
    finite symmetries and the figures (rotation invariant) are reproducible.
    """

    def __init__(self, n: int, mode: str) -> None:
        self.n = n
        self.mode = check_mode(mode)
        if mode == MODE_PRIMARIES:
            self.fixed: FloatArray = np.eye(3)
            self.size = 2 * (n - 3)
            #: rows[j]: the row of H that parameter j moves
            self.rows = 3 + np.arange(self.size) // 2
        else:
            self.fixed = np.array([[1.0, 0.0, 0.0]])
            self.size = 2 * n - 3
            self.rows = np.concatenate([[1], 2 + np.arange(2 * (n - 2)) // 2])

    def axes(self, p: FloatArray) -> FloatArray:
        """H, shape (n, 3), for parameters p, shape (size,)."""
        if self.mode == MODE_PRIMARIES:
            h: FloatArray = np.vstack([self.fixed, _axes_from_angles(p)])
            return h
        a = p[0]
        second = np.array([[np.cos(a), np.sin(a), 0.0]])
        h = np.vstack([self.fixed, second, _axes_from_angles(p[1:])])
        return h

    def deltas(self, p: FloatArray) -> FloatArray:
        """``d h_{rows[j]} / d p_j``, shape (size, 3)."""
        if self.mode == MODE_PRIMARIES:
            return _angle_derivatives(p)
        a = p[0]
        d: FloatArray = np.vstack([[-np.sin(a), np.cos(a), 0.0], _angle_derivatives(p[1:])])
        return d

    def start(self, v: FloatArray) -> FloatArray:
        """Parameters of the layout nearest to v: the free axes (shape (n - 3, 3)) in
        primaries mode, all n axes in free mode (rotated so that v_1 -> +x and v_2 into the
        xy plane; v_1 and v_2 must not be parallel)."""
        u = v / np.linalg.norm(v, axis=1, keepdims=True)
        if self.mode == MODE_FREE:
            # rotation R with rows e1 = u_1, e2 = the part of u_2 orthogonal to e1, e3 = e1 x e2
            e1 = u[0]
            e2 = u[1] - (u[1] @ e1) * e1
            e2 = e2 / np.linalg.norm(e2)
            r = np.vstack([e1, e2, np.cross(e1, e2)])
            u = u @ r.T
            rest = u[2:]
            lead = [float(np.arctan2(u[1, 1], u[1, 0]))]
        else:
            rest = u
            lead = []
        angles = np.column_stack(
            [np.arctan2(rest[:, 1], rest[:, 0]), np.arcsin(np.clip(rest[:, 2], -1.0, 1.0))]
        ).ravel()
        p: FloatArray = np.concatenate([lead, angles])
        return p


class _Evaluator:
    """Vectorised invariants of a layout H for one n and isolation target (and, for the
    derivatives, one axis mode)."""

    def __init__(self, n: int, target: int, mode: str = MODE_FREE) -> None:
        self.n = n
        self.target = target
        self.param = _Parametrisation(n, mode)
        k = n - 2 * target
        self.subsets: npt.NDArray[np.intp] | None = (
            np.array(list(itertools.combinations(range(n), k)), dtype=np.intp)
            if target > 0
            else None
        )
        self.pairs = np.triu_indices(n, 1)
        # member[s, i] = 1 when sensor i is in subset s
        self.member = np.zeros((0 if self.subsets is None else self.subsets.shape[0], n))
        if self.subsets is not None:
            np.put_along_axis(self.member, self.subsets, 1.0, axis=1)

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

    def precision_gradient(self, p: FloatArray) -> FloatArray:
        """``d trace((H^T H)^-1) / d p``, shape (size,)."""
        h = self.param.axes(p)
        g_inv = np.linalg.inv(h.T @ h)
        # d trace(G^-1) = -2 delta^T G^-2 h_r (from dG = delta h_r^T + h_r delta^T)
        grad: FloatArray = -2.0 * np.einsum(
            "ja,ab,jb->j", self.param.deltas(p), g_inv @ g_inv, h[self.param.rows]
        )
        return grad

    def jacobian(
        self, p: FloatArray
    ) -> tuple[
        tuple[FloatArray, FloatArray, FloatArray, float],
        FloatArray,
        FloatArray,
        FloatArray,
        FloatArray,
    ]:
        """Values of :meth:`parts` for ``H = param.axes(p)`` and their derivatives in p.

        Parameters
        ----------
        p : ndarray, shape (size,)
            The parameters of :class:`_Parametrisation` (angles in radians).

        Returns
        -------
        values, d_angles (pairs, size), d_sv (subsets, size), d_diag (n, size), d_prec (size,)
        """
        size = self.param.size
        h = self.param.axes(p)
        values = self.parts(h)
        _angles, sv, d, _prec = values
        # parameter j moves row rows[j] by delta_j = d h_r / d p_j
        delta = self.param.deltas(p)
        rows = self.param.rows
        g_inv = np.linalg.inv(h.T @ h)
        w = np.eye(self.n) - h @ g_inv @ h.T
        # dW = -(q w_r^T + w_r q^T), q = H G^-1 delta (from dG = delta h_r^T + h_r delta^T)
        q = (h @ g_inv @ delta.T).T  # (size, n)
        w_r = w[rows]  # (size, n)
        dw = -(q[:, :, None] * w_r[:, None, :] + w_r[:, :, None] * q[:, None, :])  # (size, n, n)
        d_diag = np.einsum("jkk->kj", dw)
        i, k = self.pairs
        root = np.sqrt(np.maximum(d[i] * d[k], 1e-300))
        sign = np.sign(w[i, k])
        cos = np.abs(w[i, k]) / root
        # d cos = s dw_ik / root - cos (dw_ii / w_ii + dw_kk / w_kk) / 2
        d_cos = (sign[:, None] * dw[:, i, k].T) / root[:, None] - cos[:, None] * 0.5 * (
            d_diag[i] / np.maximum(d[i], 1e-300)[:, None]
            + d_diag[k] / np.maximum(d[k], 1e-300)[:, None]
        )
        if self.target > 0:
            d_angles = (
                -d_cos / np.sqrt(np.maximum(1.0 - np.minimum(cos, 1.0) ** 2, 1e-300))[:, None]
            )
        else:  # n = 4: every angle is 0 and not used (the merit is diag W)
            d_angles = np.zeros_like(d_cos)
        # d trace(G^-1) = -2 delta^T G^-2 h_r
        d_prec = -2.0 * np.einsum("ja,ab,jb->j", delta, g_inv @ g_inv, h[rows])
        if self.subsets is None:
            d_sv = np.zeros((1, size))
        else:
            v = _smallest_eigenvectors_3x3(h, self.subsets, sv**2)
            member = self.member
            # d lambda = v^T dG_S v = 2 (v . delta)(v . h_r) for r in S; d sigma = d lambda/2 sigma
            d_lam = 2.0 * (v @ delta.T) * (v @ h.T)[:, rows] * member[:, rows]
            d_sv = d_lam / (2.0 * np.maximum(sv, 1e-12))[:, None]
        return values, d_angles, d_sv, d_diag, d_prec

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


def _smallest_eigenvectors_3x3(
    h: FloatArray, subsets: npt.NDArray[np.intp], lam: FloatArray
) -> FloatArray:
    """Unit eigenvectors of ``G_S = H_S^T H_S`` for the eigenvalues ``lam``, shape (k, 3).

    The eigenvector is orthogonal to the rows of ``G_S - lam I``: the cross product of two of
    its rows, the pair with the largest cross product.
    """
    outer = h[:, :, None] * h[:, None, :]
    b = outer[subsets].sum(axis=1) - lam[:, None, None] * np.eye(3)

    def cross(u: FloatArray, v: FloatArray) -> FloatArray:
        c: FloatArray = np.column_stack(
            [
                u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
                u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0],
            ]
        )
        return c

    crosses = np.stack(
        [cross(b[:, 0], b[:, 1]), cross(b[:, 0], b[:, 2]), cross(b[:, 1], b[:, 2])], axis=1
    )  # (k, 3 pairs, 3)
    norms = np.linalg.norm(crosses, axis=2)
    best = np.argmax(norms, axis=1)
    v = crosses[np.arange(len(best)), best]
    unit: FloatArray = v / np.maximum(norms[np.arange(len(best)), best], 1e-300)[:, None]
    return unit


def layout_figures(h: npt.ArrayLike, target: int | None = None) -> LayoutFigures:
    """The optimiser's invariants of any layout H, shape (n, 3).

    ``target`` (f of the subset margin) defaults to :func:`default_isolation` of n.
    """
    hm = np.asarray(h, dtype=np.float64)
    if hm.ndim != 2 or hm.shape[1] != 3:
        raise ConfigurationError(f"H: expected shape (n, 3), got {hm.shape}")
    n = hm.shape[0]
    f = default_isolation(n) if target is None else target
    if f < 0 or n - 2 * f < 3:
        raise ConfigurationError(f"target: {f} isolable faults need n - 2f >= 3, n is {n}")
    return _Evaluator(n, f).figures(hm)


# -- continuous optimisation ------------------------------------------------------------------

#: SLSQP sees this many of the smallest merits and subset margins per free parameter plus one.
_KEEP_FACTOR = 3


@dataclass(frozen=True)
class OptimisationSettings:
    """Knobs of :func:`optimise_layout` (defaults are the ones that made the recorded presets).

    Attributes
    ----------
    starts : int
        Number of starting layouts (multi-start): random ones from the seed; in free mode
        the first start is the n-cone (:func:`cone_axes`), the optimum of the precision.
    seed : int
        Seed of ``numpy.random.default_rng`` for the starts.
    margin : float
        Every (n - 2f)-subset of rows of H must have its smallest singular value >= margin
        (f = the isolation target): isolation that survives axis errors and noise, not only
        a rank condition.
    precision_tolerance : float
        ``precision_index <= (1 + tolerance) * precision_bound(n, mode)``.
    tie_weight : float
        Weight of ``precision_index / precision_bound`` against the angle in radians.
    max_iterations : int
        SLSQP iteration limit of a polishing run.
    screen_iterations : int
        SLSQP iteration limit of the short screening run every start gets.
    polish : int
        How many of the best screened starts are run to convergence.
    isolate : int, optional
        Additive faults to isolate (f of the subset margin); default
        :func:`default_isolation` (n).
    mode : str, optional
        Axis mode, one of :data:`AXIS_MODES`; default :func:`default_mode` (n), the mode of
        the recorded ``opt-N``.
    """

    starts: int = 32
    seed: int = 20261212
    margin: float = 0.1
    precision_tolerance: float = 0.04
    tie_weight: float = 1e-3
    max_iterations: int = 400
    screen_iterations: int = 30
    polish: int = 8
    isolate: int | None = None
    mode: str | None = None

    def __post_init__(self) -> None:
        if self.starts < 1:
            raise ConfigurationError(f"starts: {self.starts}, at least 1 is needed")
        if not 0.0 <= self.margin < 1.0:
            raise ConfigurationError(f"margin: {self.margin}, expected 0 <= margin < 1")
        if not 0.0 <= self.precision_tolerance <= 1.0:
            raise ConfigurationError(
                f"precision_tolerance: {self.precision_tolerance}, expected within [0, 1]"
            )
        if self.isolate is not None and self.isolate < 0:
            raise ConfigurationError(f"isolate: {self.isolate}, must be >= 0")
        if self.mode is not None:
            check_mode(self.mode)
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
    mode : str
        Axis mode (:data:`MODE_FREE` or :data:`MODE_PRIMARIES`).
    free_axes : ndarray, shape (n, 3) in free mode, (n - 3, 3) in primaries mode
        The optimised unit axes (rounded, canonical sign; free mode: A1 = +x, A2 in the xy
        plane, the rest sorted; primaries mode: sorted), to be added to x, y, z in primaries
        mode.
    figures : LayoutFigures
        Invariants of the rounded layout.
    precision_bound : float
        :func:`precision_bound` of n in this mode.
    feasible_starts : int
        How many of the polished candidates ended feasible.
    starts : int
        How many starts were run.
    """

    n: int
    mode: str
    free_axes: FloatArray
    figures: LayoutFigures
    precision_bound: float
    feasible_starts: int
    starts: int

    @property
    def H(self) -> FloatArray:
        """Full measurement matrix, shape (n, 3): the (renormalised) optimised axes, after
        x, y, z in primaries mode."""
        free: FloatArray = self.free_axes / np.linalg.norm(self.free_axes, axis=1, keepdims=True)
        if self.mode == MODE_FREE:
            return free
        h: FloatArray = np.vstack([np.eye(3), free])
        return h


def canonical_axes(axes: npt.ArrayLike, decimals: int = 6, leading: int = 0) -> FloatArray:
    """Fix the sign (largest component positive), round and sort axes.

    Parameters
    ----------
    axes : array_like, shape (m, 3)
    decimals : int
        Rounding of the recorded numbers.
    leading : int
        The first ``leading`` rows keep their place (free mode: A1 on +x and A2 in the xy
        plane, the rotation gauge); the others are sorted in descending order.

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
    a = np.round(a, decimals) + 0.0  # + 0.0 turns -0.0 into 0.0
    rest = sorted(range(leading, a.shape[0]), key=lambda i: tuple(-a[i]))
    out: FloatArray = a[[*range(min(leading, a.shape[0])), *rest]]
    return out


def optimise_layout(n: int, settings: OptimisationSettings | None = None) -> OptimisedLayout:
    """Optimise the unit axes of an n-sensor layout.

    In free mode all n axes are optimised (A1 fixed on +x and A2 in the xy plane: the overall
    rotation changes no figure); in primaries mode x, y, z are kept and n - 3 axes added.
    Lexicographic aims, as an epigraph problem solved by SLSQP from ``settings.starts``
    starts (fixed seed): every start gets a short screening run, the most promising
    ``settings.polish`` are run to convergence, the best feasible one wins:

    1. isolate f = ``settings.isolate`` (default :func:`default_isolation` (n)) additive
       faults with a margin: every subset of n - 2f rows has smallest singular value
       >= ``margin`` (constraint);
    2. precision ``trace((H^T H)^-1) <= (1 + tol) * precision_bound(n, mode)`` (constraint);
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
    from scipy.optimize import minimize

    s = settings or OptimisationSettings()
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise ConfigurationError(f"n: {n!r} is not an integer")
    if not MIN_SENSORS <= n <= MAX_OPTIMISED_SENSORS:
        raise ConfigurationError(
            f"n: {n} sensors, expected {MIN_SENSORS} <= n <= {MAX_OPTIMISED_SENSORS}"
        )
    n = int(n)
    mode = default_mode(n) if s.mode is None else s.mode
    target = default_isolation(n) if s.isolate is None else s.isolate
    if target > isolation_target(n):
        raise ConfigurationError(
            f"isolate: {target} additive faults need n - 2f >= 3, at most "
            f"{isolation_target(n)} for n = {n}"
        )
    ev = _Evaluator(n, target, mode)
    param = ev.param
    bound = precision_bound(n, mode)
    limit = (1.0 + s.precision_tolerance) * bound

    def aim(p: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        angles, sv, d, prec = ev.parts(param.axes(p))
        merit = angles if target > 0 else d
        return merit, sv, prec

    def objective(z: FloatArray) -> float:
        h = param.axes(z[:-1])
        prec = float(np.trace(np.linalg.inv(h.T @ h)))
        return float(-z[-1] + s.tie_weight * prec / bound)

    def objective_gradient(z: FloatArray) -> FloatArray:
        grad = np.empty(param.size + 1)
        grad[:-1] = ev.precision_gradient(z[:-1]) * (s.tie_weight / bound)
        grad[-1] = -1.0
        return grad

    # SLSQP's cost grows fast with the number of constraints, so it sees only the K smallest
    # merits and subset margins (sorted values are continuous in z; min >= t is unchanged).
    keep = _KEEP_FACTOR * (param.size + 1)

    def constraints(z: FloatArray) -> FloatArray:
        merit, sv, prec = aim(z[:-1])
        parts = [np.sort(merit)[:keep] - z[-1], np.array([limit - prec])]
        if target > 0:
            parts.append(np.sort(sv)[:keep] - s.margin)
        return np.concatenate(parts)

    def worst_violation(z: FloatArray) -> float:
        merit, sv, prec = aim(z[:-1])
        worst = min(float(merit.min() - z[-1]), limit - prec)
        if target > 0:
            worst = min(worst, float(sv.min() - s.margin))
        return max(0.0, -worst)

    def constraints_jacobian(z: FloatArray) -> FloatArray:
        values, d_angles, d_sv, d_diag, d_prec = ev.jacobian(z[:-1])
        angles, sv, d, _prec = values
        merit, d_merit = (angles, d_angles) if target > 0 else (d, d_diag)
        order = np.argsort(merit, kind="stable")[:keep]
        blocks = [
            np.hstack([d_merit[order], -np.ones((len(order), 1))]),
            np.append(-d_prec, 0.0)[None, :],
        ]
        if target > 0:
            order_sv = np.argsort(sv, kind="stable")[:keep]
            blocks.append(np.hstack([d_sv[order_sv], np.zeros((len(order_sv), 1))]))
        jac: FloatArray = np.vstack(blocks)
        return jac

    def solve(z0: FloatArray, iterations: int) -> tuple[FloatArray, float, float]:
        """SLSQP from z0: (z, objective, worst constraint violation (<= 0 when feasible))."""
        res = minimize(
            objective,
            z0,
            jac=objective_gradient,
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": constraints, "jac": constraints_jacobian}],
            options={"maxiter": iterations, "ftol": 1e-12},
        )
        z = np.asarray(res.x, dtype=np.float64)
        log.debug("SLSQP: %d iterations, status %s", res.nit, res.status)
        return z, float(objective(z)), worst_violation(z)

    # Screening: every start gets a short SLSQP run; the most promising ones are then run to
    # convergence (a violated constraint ranks a candidate behind every feasible one).
    rng = np.random.default_rng(s.seed)
    screened: list[tuple[float, float, FloatArray]] = []
    for index in range(s.starts):
        if mode == MODE_FREE and index == 0:
            v = cone_axes(n)
        else:
            v = rng.standard_normal((n - 3 if mode == MODE_PRIMARIES else n, 3))
        p0 = param.start(v)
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
            f"(mode {mode}, margin {s.margin}, precision tolerance {s.precision_tolerance})"
        )
    h = param.axes(best[0][:-1])
    if mode == MODE_FREE:
        free = canonical_axes(h, leading=2)
        full = free
    else:
        free = canonical_axes(h[3:])
        full = np.vstack([np.eye(3), free])
    figures = ev.figures(full / np.linalg.norm(full, axis=1, keepdims=True))
    log.debug(
        "optimised n=%d (%s): %s (%d/%d feasible starts)", n, mode, figures, feasible, s.starts
    )
    return OptimisedLayout(
        n=n,
        mode=mode,
        free_axes=free,
        figures=figures,
        precision_bound=bound,
        feasible_starts=feasible,
        starts=s.starts,
    )
