"""Peer baseline (b): the accelerometer consistency check of the ArduPilot flight stack.

What we reproduce. ArduPilot's inertial-sensor consistency check (its "accels inconsistent"
arming check) compares every accelerometer with the primary one: the sensors count as
consistent while the difference stays below a limit (an acceleration threshold), and the check
passes only when that has held *continuously* for a set time; as the project's evaluation
issue summarises it, an inconsistency that outlasts that time fails the sensor. The code below
is written from this description, in our own words; no ArduPilot source is used.

Our adaptation. ArduPilot compares three-axis IMUs with the primary IMU. Our sensors are
single-axis, so the "primary estimate" of sensor j's input is the least-squares prediction from
the other healthy sensors, ``h_j . a_hat_{G \\ j}``, normalised to unit variance: ``z_j`` (as in
fdir.methods.px4, from the parity projections the Pipeline computes). Per sample:

    run_j <- run_j + 1 if |z_j| > limit_j else 0     (consecutive samples outside the limit)
    alarm when some run_j >= M = ceil(hold_s * rate); the sensor blamed is the most
    inconsistent over those M samples (largest mean |z_j|), when at least three sensors are
    compared and it is unique.

Blaming the most inconsistent sensor over the hold window is our choice: ArduPilot flags the
inconsistency; with single-axis sensors several leave-one-out residuals move when one sensor
fails (each by ``b w_ij / sqrt(w_ii)``), and the first run to reach M may belong to a healthy
sensor that happened to be outside the limit already, while the faulty one's mean
inconsistency is the largest in expectation.

The limit is in units of the residual's sigma (ArduPilot's is a fixed acceleration, for a far
noisier sensor). ``hold_s`` is a fixed design constant. The limit of sensor j follows the rule
the project applies to its own per-sample test (fdir.thresholds): the larger of the value that
spends the false-alarm budget per hour on white residuals, in closed form
(``limit_for_budget``: an alarm starts at a sample with probability ``(1 - q) q^M``,
``q = P(|z| > limit) = 2 (1 - Phi(limit))``), and the document's minimum-error threshold of
its residual at the admissible error (fdir.methods.px4.admissible_floor; the analogue of
ArduPilot's fixed acceleration limit, which leaves room for healthy errors such as
scale-factor instability under thrust).
"""

from __future__ import annotations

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
from fdir.methods.px4 import admissible_floor, unique_largest

BoolArray = npt.NDArray[np.bool_]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ArduParams:
    """Constants of the ArduPilot-style check.

    Attributes
    ----------
    hold_s : float
        How long the limit must be broken without interruption before a fault is declared.
    limit : float
        Consistency limit on the normalised residual, in sigma.
    """

    hold_s: float = 0.05
    limit: float = 1.3

    def __post_init__(self) -> None:
        for name in ("hold_s", "limit"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0.0:
                raise ConfigurationError(f"ardupilot {name}: {v!r} must be finite and > 0")

    def hold_samples(self, rate_hz: float) -> int:
        """``M = ceil(hold_s * rate)`` (at least one sample)."""
        return max(1, math.ceil(self.hold_s * rate_hz - 1e-9))


def _decide(
    run: npt.NDArray[np.int64], window_mean: FloatArray, checked: BoolArray, hold: int
) -> tuple[bool, int | None]:
    """Alarm when a run reaches ``hold``; blame the most inconsistent sensor over the hold.

    The culprit is the checked sensor with the largest mean ``|z|`` over the last ``hold``
    samples, when it is unique and at least three sensors are compared.
    """
    if not (run >= hold).any():
        return False, None
    return True, unique_largest(np.where(checked, window_mean, -np.inf), checked)


class ArduConsistency:
    """Per-sample state of the check: runs of inconsistent samples and the recent ``|z|``.

    Parameters
    ----------
    n : int
        Number of sensors.
    rate_hz : float
        Sample rate.
    params : ArduParams
    """

    def __init__(
        self, n: int, rate_hz: float, params: ArduParams, limits: npt.ArrayLike | None = None
    ) -> None:
        if n < 1:
            raise ConfigurationError(f"n: {n!r} must be >= 1")
        if not math.isfinite(rate_hz) or rate_hz <= 0.0:
            raise ConfigurationError(f"rate_hz: {rate_hz!r} must be finite and > 0")
        self.n = n
        self.params = params
        lim = np.full(n, params.limit) if limits is None else np.asarray(limits, dtype=float)
        if lim.shape != (n,) or not np.all(np.isfinite(lim)) or np.any(lim <= 0.0):
            raise ConfigurationError(f"limits: expected {n} finite values > 0, got {lim!r}")
        #: per-sensor limit (sigma)
        self.limits: FloatArray = lim
        self.hold = params.hold_samples(rate_hz)
        self.run: npt.NDArray[np.int64] = np.zeros(n, dtype=np.int64)
        #: |z| of the last ``hold`` samples, oldest first (zero for sensors not compared)
        self.recent: FloatArray = np.zeros((self.hold, n))

    def reset(self) -> None:
        """Clear every run and the recent history."""
        self.run = np.zeros(self.n, dtype=np.int64)
        self.recent = np.zeros((self.hold, self.n))

    def update(self, z: npt.ArrayLike, checked: npt.ArrayLike) -> tuple[bool, int | None]:
        """One sample: returns ``(alarm, culprit or None)``; ``self.run`` holds the runs.

        Parameters
        ----------
        z : array_like, shape (n,)
            Normalised leave-one-out residuals.
        checked : array_like of bool, shape (n,)
            Sensors compared this sample; the others have their run cleared.
        """
        c = np.asarray(checked, dtype=bool)
        zz = np.where(c, np.abs(np.asarray(z, dtype=np.float64)), 0.0)
        over = c & (zz > self.limits)
        # run <- run + 1 outside the limit, 0 inside
        self.run = np.where(over, self.run + 1, 0)
        self.recent[:-1] = self.recent[1:]
        self.recent[-1] = zz
        return _decide(self.run, self.recent.mean(axis=0), c, self.hold)

    def scan(
        self, z: npt.ArrayLike, checked: npt.ArrayLike
    ) -> tuple[int, bool, int | None, npt.NDArray[np.int64]]:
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
        runs : ndarray of int, shape (B, n)
            Runs of every sample (valid up to q included).
        """
        c = np.asarray(checked, dtype=bool)
        zz = np.where(c[None, :], np.abs(np.asarray(z, dtype=np.float64)), 0.0)
        over = c[None, :] & (zz > self.limits[None, :])
        runs = _runs(over, self.run)
        b = runs.shape[0]
        hit = np.flatnonzero((runs >= self.hold).any(axis=1)) if b else np.zeros(0)
        q = int(hit[0]) if hit.size else b
        if b == 0:
            return 0, False, None, runs
        last = min(q, b - 1)
        self.run = runs[last].copy()
        # the hold window ending at sample `last`: carried history, then the block
        history = np.vstack([self.recent, zz[: last + 1]])
        self.recent = history[-self.hold :].copy()
        if q == b:
            return q, False, None, runs
        alarm, culprit = _decide(self.run, self.recent.mean(axis=0), c, self.hold)
        return q, alarm, culprit, runs


def _runs(over: BoolArray, run0: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Run lengths of consecutive True per column, continuing runs ``run0`` (shape (n,))."""
    b = over.shape[0]
    k = np.arange(b, dtype=np.int64)[:, None]
    # index of the last sample inside the limit; a run carried in counts as ending at -1 - run0
    inside = np.where(over, (-1 - run0)[None, :], k)
    last_inside = np.maximum.accumulate(inside, axis=0)
    out: npt.NDArray[np.int64] = (k - last_inside).astype(np.int64)
    return out


def alarm_rate_per_sample(limit: float, hold: int) -> float:
    """Probability that an alarm starts at a given sample on white N(0, 1) residuals.

    ``(1 - q) q^M``: the sample M before is inside the limit, the last M are outside.
    """
    from scipy import stats

    q = 2.0 * float(stats.norm.sf(limit))
    return (1.0 - q) * q**hold


def limit_for_budget(
    budget_per_hour: float, rate_hz: float, n_checked: int, hold_s: float
) -> float:
    """The limit (sigma) that spends ``budget_per_hour`` false alarms on white residuals.

    Solves ``n_checked (1 - q) q^M 3600 rate = budget`` for ``q < M / (M + 1)`` (the branch
    where a larger limit means fewer alarms), then ``limit = Phi^-1(1 - q / 2)``. The sum over
    sensors is a union bound, conservative for correlated residuals.
    """
    from scipy import optimize, stats

    if not math.isfinite(budget_per_hour) or budget_per_hour <= 0.0:
        raise ConfigurationError(f"budget_per_hour: {budget_per_hour!r} must be finite and > 0")
    if not math.isfinite(rate_hz) or rate_hz <= 0.0:
        raise ConfigurationError(f"rate_hz: {rate_hz!r} must be finite and > 0")
    if n_checked < 1:
        raise ConfigurationError(f"n_checked: {n_checked!r} must be >= 1")
    hold = ArduParams(hold_s=hold_s).hold_samples(rate_hz)
    target = budget_per_hour / (n_checked * 3600.0 * rate_hz)  # per sample and sensor
    q_peak = hold / (hold + 1.0)
    peak = (1.0 - q_peak) * q_peak**hold
    if target >= peak:
        raise ConfigurationError(
            f"budget_per_hour: {budget_per_hour!r} exceeds what the check can spend "
            f"({peak * n_checked * 3600.0 * rate_hz:.4g} per hour with hold {hold} samples)"
        )

    def gap(log_q: float) -> float:
        q = math.exp(log_q)
        return math.log1p(-q) + hold * log_q - math.log(target)

    log_q = float(optimize.brentq(gap, -745.0, math.log(q_peak), xtol=1e-14))
    q = math.exp(log_q)
    return float(stats.norm.isf(q / 2.0))


# -- the method ---------------------------------------------------------------------------


@register_method("ardupilot")
class ArduMethod(DiagnosisMethod):
    """ArduPilot-style consistency check (see the module docstring), as a diagnosis method.

    Options: ``hold_s`` (0.05 s), ``limit`` (sigma; default from the pipeline's false-alarm
    budget by `limit_for_budget`), raised per sensor to the minimum-error threshold at the
    admissible error unless ``floor`` is 0.
    """

    def __init__(self, context: MethodContext, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(context, options)
        rate = context.rate_hz
        hold_s = self.take_option("hold_s", ArduParams.hold_s, minimum=0.5 / rate, maximum=600.0)
        use_floor = self.take_option("floor", 1.0, minimum=0.0, maximum=1.0, integer=True)
        full = context.geometry.get(context.geometry.full_mask)
        n_checked = max(1, int(np.count_nonzero(full.inv_w > 0.0)))
        if "limit" in (options or {}):
            limit = self.take_option("limit", ArduParams.limit, minimum=1e-9, maximum=1e6)
        else:
            limit = limit_for_budget(context.thresholds.false_alarm_budget, rate, n_checked, hold_s)
        self.finish_options()
        limits = np.full(context.n, limit)
        if use_floor:
            limits = np.maximum(limits, admissible_floor(context))
        self.params = ArduParams(hold_s=hold_s, limit=limit)
        self.check = ArduConsistency(context.n, rate, self.params, limits)
        logger.debug("ardupilot check: %s, limits %s", self.params, limits)

    def reset(self) -> None:
        self.check.reset()

    def _verdict(self, alarm: bool, culprit: int | None, z: FloatArray, geo: Any) -> Verdict:
        run = self.check.run.astype(np.float64)
        hold = float(self.check.hold)
        if culprit is None:
            return Verdict(float(run.max()), hold, run / hold, alarm)
        # additive fault estimate v_j.p / w_jj (whitened), in m/s^2
        size = float(z[culprit] * geo.inv_w[culprit] * self.context.sigma[culprit])
        return Verdict(float(run.max()), hold, run / hold, alarm, (culprit,), (size,), "")

    def step(self, s: ParitySample) -> Verdict:
        geo = s.geo
        if not geo.spans or geo.dof < 1:
            self.check.reset()
            return Verdict(math.nan, float(self.check.hold))
        checked = geo.inv_w > 0.0
        # z_j / sqrt(w_jj): the leave-one-out residual of sensor j in units of its sigma
        alarm, culprit = self.check.update(s.z * np.sqrt(geo.inv_w), checked)
        return self._verdict(alarm, culprit, s.z, geo)

    def scan(self, block: Block) -> tuple[int, Verdict | None]:
        geo = block.geo
        if not geo.spans or geo.dof < 1:
            return super().scan(block)
        checked = geo.inv_w > 0.0
        q, alarm, culprit, runs = self.check.scan(block.z * np.sqrt(geo.inv_w)[None, :], checked)
        end = min(q + 1, runs.shape[0])
        hold = float(self.check.hold)
        block.statistic[:end] = runs[:end].max(axis=1)
        block.threshold[:end] = hold
        block.evidence[:end] = runs[:end] / hold
        if q == runs.shape[0]:
            return q, None
        return q, self._verdict(alarm, culprit, block.z[q], geo)
