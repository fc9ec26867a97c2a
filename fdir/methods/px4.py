"""Peer baseline (a): the consistency voting of the PX4 flight stack, for single-axis sensors.

What we reproduce. PX4's estimator selector (the ``ekf2`` module's multi-instance selector)
compares redundant IMUs with one another. Its parameter reference describes the core: an
acceleration difference larger than a threshold (``EKF2_SEL_IMU_ACC``, m/s^2) "results in
accumulated velocity error", and an accumulated error larger than a second threshold
(``EKF2_SEL_IMU_VEL``, m/s) declares the sensor faulty. As the project's evaluation issue
summarises the selector, the difference between a sensor and the consensus is low-pass
filtered first, and with three or more sensors the one with the largest accumulator is
blamed. That is a one-sided CUSUM on a filtered inconsistency. The code below is written from
this description, in our own words; no PX4 source is used.

Our adaptation. PX4 compares three-axis IMUs with the mean of the others. Our sensors are
single-axis, so each sensor j is compared with the *least-squares prediction of its input from
the other healthy sensors*, ``h_j . a_hat_{G \\ j}``; the difference ``r_j`` is normalised by its
own standard deviation, ``z_j = r_j / sd(r_j)`` (unit variance when healthy). With the parity
projector ``W_G`` of the healthy set this is ``z_j = (W_G m_G)_j / (sigma sqrt(W_G,jj))``
(the leave-one-out residual equals ``(W m)_j / W_jj``; its variance is ``sigma^2 / W_jj``).
Per sample, with ``alpha = 1 - exp(-dt / tau)``:

    y_j <- y_j + alpha (|z_j| - y_j)                 (low-pass filtered inconsistency)
    S_j <- max(0, S_j + (y_j - allowance_j) dt)      (one-sided CUSUM, sigma x seconds)
    alarm when max_j S_j > limit; blame argmax_j S_j when at least three sensors are
    compared and the largest accumulator is unique, else the fault is unisolated.

Thresholds are in units of the residual's sigma (PX4's are fixed physical values, m/s^2 and
m/s, for a far noisier sensor). They follow the rule the project applies to its own
per-sample test (fdir.thresholds): the larger of a false-alarm-budget value and the
document's minimum-error value at the admissible error. Here the allowance of sensor j is
``max(allowance, minimum-error threshold of its residual at eps_adm)`` (`admissible_floor`;
the analogue of PX4's fixed acceleration threshold, which leaves room for healthy errors such
as scale-factor instability under thrust), and the accumulator limit spends the pipeline's
false-alarm budget per hour on white noise (`limit_for_budget`), and is at least
``accumulation_s`` times the allowance (PX4's two thresholds have that ratio, 2 s; we take
0.1 s). The campaign then measures every method's false alarms on the same fault-free
flights.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

# scipy is imported inside the functions that use it: loading it takes longer than most
# commands' own work (accelgw --help, accelgw analyze), and not every caller needs it
from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray
from fdir.methods import register_method
from fdir.methods.base import Block, DiagnosisMethod, MethodContext, ParitySample, Verdict
from fdir.thresholds import gaussian_min_error

BoolArray = npt.NDArray[np.bool_]

logger = logging.getLogger(__name__)

#: Relative gap below which the two largest accumulators count as a tie (no isolation).
TIE_TOLERANCE = 1e-6
#: A sensor is compared only when its leave-one-out residual has a defined variance.
MIN_W = 1e-9


def smoothing_gain(tau_s: float, rate_hz: float) -> float:
    """``alpha = 1 - exp(-dt / tau)`` of the first-order low-pass filter."""
    return 1.0 - math.exp(-1.0 / (rate_hz * tau_s))


@dataclass(frozen=True)
class Px4Params:
    """Constants of the PX4-style voter.

    Attributes
    ----------
    tau_s : float
        Time constant of the low-pass filter on ``|z|``, seconds.
    allowance : float
        Filtered inconsistency (sigma) above which error accumulates (PX4: EKF2_SEL_IMU_ACC).
    limit : float
        Accumulated inconsistency (sigma x s) that declares a fault (PX4: EKF2_SEL_IMU_VEL).
    accumulation_s : float
        The limit is at least ``accumulation_s`` times the smallest allowance: an excess equal
        to the allowance is declared after this long (PX4's defaults, 2 m/s over 1 m/s^2, make
        it 2 s).
    """

    tau_s: float = 0.1
    allowance: float = 1.0
    limit: float = 0.03
    accumulation_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("tau_s", "allowance", "limit", "accumulation_s"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0.0:
                raise ConfigurationError(f"px4 {name}: {v!r} must be finite and > 0")


def unique_largest(score: FloatArray, checked: BoolArray) -> int | None:
    """Index of the largest score when it stands alone (beyond `TIE_TOLERANCE`) among at
    least three compared sensors; None otherwise (a voter cannot blame out of two)."""
    if int(checked.sum()) < 3:
        return None
    top = int(np.argmax(score))
    rest = np.delete(score, top)
    if rest.size and rest.max() >= score[top] * (1.0 - TIE_TOLERANCE):
        return None
    return top


def _decide(s: FloatArray, checked: BoolArray, limit: float) -> tuple[bool, int | None]:
    """Alarm when the largest accumulator exceeds the limit; blame it when unique among >= 3."""
    if s.max() <= limit:
        return False, None
    return True, unique_largest(s, checked)


class Px4Voter:
    """Per-sample state of the voter: filtered inconsistencies and accumulators.

    Parameters
    ----------
    n : int
        Number of sensors.
    rate_hz : float
        Sample rate.
    params : Px4Params
    """

    def __init__(
        self, n: int, rate_hz: float, params: Px4Params, allowance: npt.ArrayLike | None = None
    ) -> None:
        if n < 1:
            raise ConfigurationError(f"n: {n!r} must be >= 1")
        if not math.isfinite(rate_hz) or rate_hz <= 0.0:
            raise ConfigurationError(f"rate_hz: {rate_hz!r} must be finite and > 0")
        self.n = n
        self.params = params
        kappa = np.full(n, params.allowance) if allowance is None else np.asarray(allowance, float)
        if kappa.shape != (n,) or not np.all(np.isfinite(kappa)) or np.any(kappa <= 0.0):
            raise ConfigurationError(f"allowance: expected {n} finite values > 0, got {kappa!r}")
        #: per-sensor allowance (sigma)
        self.kappa: FloatArray = kappa
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / rate_hz
        self.alpha = smoothing_gain(params.tau_s, rate_hz)
        self.y: FloatArray = np.zeros(n)
        self.s: FloatArray = np.zeros(n)

    def reset(self) -> None:
        """Clear every filter and accumulator."""
        self.y = np.zeros(self.n)
        self.s = np.zeros(self.n)

    def update(self, z: npt.ArrayLike, checked: npt.ArrayLike) -> tuple[bool, int | None]:
        """One sample: returns ``(alarm, culprit or None)``; ``self.s`` holds the accumulators.

        Parameters
        ----------
        z : array_like, shape (n,)
            Normalised leave-one-out residuals.
        checked : array_like of bool, shape (n,)
            Sensors compared this sample; the others are held at zero.
        """
        zz = np.abs(np.asarray(z, dtype=np.float64))
        c = np.asarray(checked, dtype=bool)
        p = self.params
        # y <- y + alpha (|z| - y);  S <- max(0, S + (y - allowance) dt)
        self.y = np.where(c, self.y + self.alpha * (zz - self.y), 0.0)
        self.s = np.where(c, np.maximum(0.0, self.s + (self.y - self.kappa) * self.dt), 0.0)
        return _decide(self.s, c, p.limit)

    def run(
        self, z: npt.ArrayLike, checked: npt.ArrayLike
    ) -> tuple[int, bool, int | None, FloatArray]:
        """Many samples with one fixed ``checked`` set, vectorised, up to the first alarm.

        Parameters
        ----------
        z : array_like, shape (B, n)
        checked : array_like of bool, shape (n,)

        Returns
        -------
        q : int
            Samples ``[0, q)`` raised no alarm; ``q = B`` when none did.
        alarm, culprit
            The decision at sample q (``False, None`` when ``q = B``).
        S : ndarray, shape (B, n)
            Accumulators of every sample (valid up to q included).
        """
        c = np.asarray(checked, dtype=bool)
        zz = np.where(c[None, :], np.abs(np.asarray(z, dtype=np.float64)), 0.0)
        s, y = accumulators_offline(zz, self.rate_hz, self.params, self.y, self.s, self.kappa)
        s[:, ~c] = 0.0
        y[:, ~c] = 0.0
        over = np.flatnonzero(s.max(axis=1) > self.params.limit) if s.size else np.zeros(0)
        q = int(over[0]) if over.size else s.shape[0]
        last = min(q, s.shape[0] - 1)
        if s.shape[0]:
            self.y = y[last].copy()
            self.s = s[last].copy()
        if q == s.shape[0]:
            return q, False, None, s
        alarm, culprit = _decide(self.s, c, self.params.limit)
        return q, alarm, culprit, s


def accumulators_offline(
    z: npt.ArrayLike,
    rate_hz: float,
    params: Px4Params,
    y0: npt.ArrayLike | float = 0.0,
    s0: npt.ArrayLike | float = 0.0,
    allowance: npt.ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """The voter's accumulators over a whole record without alarms (no resets), vectorised.

    The low-pass filter is a first-order IIR (``lfilter`` with initial state ``y0``); the
    CUSUM is Lindley's recursion in closed form: with ``C_k = s0 + sum_{i<=k} (y_i -
    allowance) dt`` and ``C_0 = s0``, ``S_k = C_k - min(0, min_{0<=i<=k} C_i)``.

    Parameters
    ----------
    z : array_like, shape (N,) or (N, n)
        Normalised residuals of one or several streams (columns), all compared every sample.
    y0, s0 : float or array_like, shape () or (n,)
        Filter output and accumulator before the first sample (to continue a record).
    allowance : float or array_like, shape () or (n,), optional
        Per-stream allowance (default ``params.allowance``).

    Returns
    -------
    S : ndarray, same shape as z
        Accumulators.
    y : ndarray, same shape as z
        Filtered inconsistencies.
    """
    from scipy.signal import lfilter

    zz = np.abs(np.asarray(z, dtype=np.float64))
    a = smoothing_gain(params.tau_s, rate_hz)
    y_prev = np.broadcast_to(np.asarray(y0, dtype=np.float64), zz.shape[1:])
    # y_k = (1 - a) y_{k-1} + a |z_k|: direct form with state (1 - a) y_{-1}
    zi = ((1.0 - a) * y_prev)[None, ...]
    y, _zf = lfilter([a], [1.0, -(1.0 - a)], zz, axis=0, zi=zi)
    kappa = params.allowance if allowance is None else np.asarray(allowance, dtype=np.float64)
    c = np.asarray(s0, dtype=np.float64) + np.cumsum((y - kappa) / rate_hz, axis=0)
    start = np.minimum(np.asarray(s0, dtype=np.float64), 0.0)
    low = np.minimum(np.minimum.accumulate(c, axis=0), start)
    s: FloatArray = c - np.minimum(low, 0.0)
    yy: FloatArray = np.asarray(y, dtype=np.float64)
    return s, yy


def _excursion_maxima(s: FloatArray) -> FloatArray:
    """Maximum of each excursion of a CUSUM record away from zero, shape (k,)."""
    zero = np.flatnonzero(s <= 0.0)
    if zero.size == 0:
        return np.array([float(s.max())])
    starts = zero if zero[0] == 0 else np.concatenate([[0], zero])
    out: FloatArray = np.maximum.reduceat(s, starts)
    return out


# -- the false-alarm budget ---------------------------------------------------------------

#: Exceedances of the excursion table above which the tail is extrapolated.
TAIL_COUNT = 50
#: Simulated hours of one white stream for the excursion table.
TABLE_HOURS = 4.0


def decay_rate(allowance: float, rate_hz: float) -> float:
    """Asymptotic decay rate theta of the accumulator's excursion maxima, per (sigma x s).

    The filter has unit gain at zero frequency, so over long excursions the accumulator
    behaves like the sum of ``(|z| - allowance) dt``; the tail of a random walk's maximum
    decays as ``exp(-theta h)`` where ``E exp(theta (|z| - allowance) dt) = 1``
    (Cramer-Lundberg). With ``c = theta dt`` and ``E exp(c |z|) = 2 exp(c^2 / 2) Phi(c)``:
    ``c^2 / 2 + ln(2 Phi(c)) = c allowance``.
    """
    from scipy import optimize, stats

    mean_abs = math.sqrt(2.0 / math.pi)
    if not allowance > mean_abs:
        raise ConfigurationError(
            f"px4 allowance: {allowance!r} must exceed E|z| = {mean_abs:.4f} (else the "
            "accumulator grows without a fault)"
        )

    def gap(c: float) -> float:
        return c * c / 2.0 + math.log(2.0 * float(stats.norm.cdf(c))) - c * allowance

    hi = 1.0
    while gap(hi) < 0.0:
        hi *= 2.0
    c = float(optimize.brentq(gap, 1e-9, hi, xtol=1e-14))
    return c * rate_hz


@functools.lru_cache(maxsize=8)
def excursion_table(
    rate_hz: float, tau_s: float, allowance: float, hours: float = TABLE_HOURS, seed: int = 0
) -> tuple[FloatArray, float]:
    """Excursion maxima of the accumulator on one white N(0, 1) stream, largest first.

    Simulated in half-hour chunks that carry the filter and the accumulator over. Returns the
    maxima (positive ones, descending) and the simulated hours. Cached per process.
    """
    probe = Px4Params(tau_s=tau_s, allowance=allowance)
    rng = np.random.default_rng(seed)
    chunk = int(0.5 * 3600.0 * rate_hz)
    total = int(hours * 3600.0 * rate_hz)
    maxima: list[FloatArray] = []
    y_last, s_last = 0.0, 0.0
    carry = 0.0  # maximum of the excursion still open at the end of the previous chunk
    done = 0
    while done < total:
        k = min(chunk, total - done)
        s, y = accumulators_offline(rng.standard_normal(k), rate_hz, probe, y_last, s_last)
        zero = np.flatnonzero(s <= 0.0)
        if zero.size == 0:
            carry = max(carry, float(s.max()))
        else:
            maxima.append(np.array([max(carry, float(s[: zero[0]].max(initial=0.0)))]))
            mx = _excursion_maxima(s[zero[0] :])
            maxima.append(mx[:-1])
            carry = float(mx[-1])
        y_last, s_last = float(y[-1]), float(s[-1])
        done += k
    maxima.append(np.array([carry]))
    m = np.sort(np.concatenate(maxima))[::-1]
    out: FloatArray = np.ascontiguousarray(m[m > 0.0])
    out.setflags(write=False)
    return out, total / (3600.0 * rate_hz)


def limit_for_budget(
    budget_per_hour: float,
    rate_hz: float,
    n_checked: int,
    tau_s: float = Px4Params.tau_s,
    allowance: float = Px4Params.allowance,
) -> float:
    """The accumulator limit that spends ``budget_per_hour`` false alarms on white noise.

    Each healthy ``z_j`` is white N(0, 1). With the accumulator reset after an alarm, a limit
    ``h`` raises one alarm per excursion whose maximum exceeds ``h``, so the rate per stream is
    read from `excursion_table`. The target per stream is ``budget / n_checked`` (a union
    bound, conservative for positively correlated residuals). Rarer than the table can count
    ``TAIL_COUNT`` times, the tail is extrapolated from the level ``u`` exceeded that often with
    the asymptotic decay rate: ``rate(h) = rate(u) exp(-theta (h - u))`` (`decay_rate`).
    """
    if not math.isfinite(budget_per_hour) or budget_per_hour <= 0.0:
        raise ConfigurationError(f"budget_per_hour: {budget_per_hour!r} must be finite and > 0")
    if not math.isfinite(rate_hz) or rate_hz <= 0.0:
        raise ConfigurationError(f"rate_hz: {rate_hz!r} must be finite and > 0")
    if n_checked < 1:
        raise ConfigurationError(f"n_checked: {n_checked!r} must be >= 1")
    theta = decay_rate(allowance, rate_hz)
    m, hours = excursion_table(float(rate_hz), float(tau_s), float(allowance))
    target = budget_per_hour / n_checked  # alarms per hour per stream
    want = target * hours  # excursions expected above the limit in the table
    if want >= m.size and m.size >= TAIL_COUNT:
        raise ConfigurationError(
            f"budget_per_hour: {budget_per_hour!r} exceeds what the voter can spend "
            f"({m.size / hours * n_checked:.4g} per hour at these constants)"
        )
    if want >= TAIL_COUNT:
        return float(m[int(want)])
    # level u exceeded k times in the table (k = TAIL_COUNT, or all there are; with none at
    # all, u = 0 and one excursion is assumed, an upper bound of the rate at zero)
    k = min(TAIL_COUNT, int(m.size))
    u = float(m[k - 1]) if k else 0.0
    rate_u = max(k, 1) / hours
    if rate_u <= target:
        return u
    return u + math.log(rate_u / target) / theta


def admissible_floor(context: MethodContext) -> FloatArray:
    """Per-sensor minimum-error threshold (units of the residual's sigma) at the admissible error.

    The document's rule (fdir.thresholds.gaussian_min_error) on sensor j's leave-one-out
    residual, whose standard deviation is ``sigma_j / sqrt(w_jj)`` (whitened ``w_jj``) and
    which the admissible error ``eps_adm`` shifts by ``eps_adm``: in units of its sigma the
    shift is ``eps_adm sqrt(w_jj) / sigma_j``. Zero for sensors no relation covers.
    """
    full = context.geometry.get(context.geometry.full_mask)
    eps = context.thresholds.admissible_error
    out = np.zeros(context.n)
    for j in range(context.n):
        if full.inv_w[j] > 0.0:
            shift = eps * math.sqrt(float(full.w[j])) / float(context.sigma[j])
            out[j] = gaussian_min_error(1.0, shift).value
    return out


# -- the method ---------------------------------------------------------------------------


@register_method("px4")
class Px4Method(DiagnosisMethod):
    """PX4-style consistency voting (see the module docstring), as a diagnosis method.

    Options: ``tau_s`` (0.1), ``allowance`` (1.0 sigma; raised per sensor to the
    minimum-error threshold at the admissible error unless ``floor`` is 0, see
    `admissible_floor`), ``accumulation_s`` (0.1 s), ``limit`` (sigma x s; default the larger
    of the value that spends the pipeline's false-alarm budget, `limit_for_budget` at the
    smallest allowance, and ``accumulation_s`` times that allowance).
    """

    def __init__(self, context: MethodContext, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(context, options)
        rate = context.rate_hz
        tau = self.take_option("tau_s", Px4Params.tau_s, minimum=2.0 / rate, maximum=600.0)
        base = self.take_option("allowance", Px4Params.allowance, minimum=0.8, maximum=50.0)
        use_floor = self.take_option("floor", 1.0, minimum=0.0, maximum=1.0, integer=True)
        full = context.geometry.get(context.geometry.full_mask)
        checked = full.inv_w > 0.0
        n_checked = max(1, int(np.count_nonzero(checked)))
        kappa = np.full(context.n, base)
        if use_floor:
            kappa = np.maximum(kappa, admissible_floor(context))
        kappa_min = float(kappa[checked].min()) if checked.any() else base
        acc_s = self.take_option(
            "accumulation_s", Px4Params.accumulation_s, minimum=1.0 / rate, maximum=600.0
        )
        if "limit" in (options or {}):
            limit = self.take_option("limit", Px4Params.limit, minimum=1e-9, maximum=1e6)
        else:
            budget = context.thresholds.false_alarm_budget
            limit = max(
                limit_for_budget(budget, rate, n_checked, tau, kappa_min), acc_s * kappa_min
            )
        self.finish_options()
        self.params = Px4Params(tau_s=tau, allowance=base, limit=limit, accumulation_s=acc_s)
        self.voter = Px4Voter(context.n, rate, self.params, kappa)
        logger.debug("px4 voter: %s, allowance %s", self.params, kappa)

    def reset(self) -> None:
        self.voter.reset()

    def _verdict(self, alarm: bool, culprit: int | None, z: FloatArray, geo: Any) -> Verdict:
        s = self.voter.s
        limit = self.params.limit
        if culprit is None:
            return Verdict(float(s.max()), limit, s / limit, alarm)
        # additive fault estimate v_j.p / w_jj (whitened), in m/s^2
        size = float(z[culprit] * geo.inv_w[culprit] * self.context.sigma[culprit])
        return Verdict(float(s.max()), limit, s / limit, alarm, (culprit,), (size,), "")

    def step(self, s: ParitySample) -> Verdict:
        geo = s.geo
        if not geo.spans or geo.dof < 1:
            self.voter.reset()
            return Verdict(math.nan, self.params.limit)
        checked = geo.inv_w > 0.0
        # z_j / sqrt(w_jj): the leave-one-out residual of sensor j in units of its sigma
        zn = s.z * np.sqrt(geo.inv_w)
        alarm, culprit = self.voter.update(zn, checked)
        return self._verdict(alarm, culprit, s.z, geo)

    def scan(self, block: Block) -> tuple[int, Verdict | None]:
        geo = block.geo
        if not geo.spans or geo.dof < 1:
            return super().scan(block)
        checked = geo.inv_w > 0.0
        zn = block.z * np.sqrt(geo.inv_w)[None, :]
        q, alarm, culprit, acc = self.voter.run(zn, checked)
        end = min(q + 1, acc.shape[0])
        limit = self.params.limit
        block.statistic[:end] = acc[:end].max(axis=1)
        block.threshold[:end] = limit
        block.evidence[:end] = acc[:end] / limit
        if q == acc.shape[0]:
            return q, None
        return q, self._verdict(alarm, culprit, block.z[q], geo)
