"""Self-calibration of one sensor against the healthy set (the document's eq. 6).

A sensor j whose scale factor has moved gets a new one from the healthy sensors G: they give
the specific force ``a_hat_G(t)``, hence the input the sensor should have seen,
``u_t = h_j . a_hat_G(t)``; its raw output ``f_t = K_j u_t + b_j + noise`` is then fitted by
least squares over a window::

    K_j = sum f u / sum u^2                                  (no bias term)
    K_j = sum (f - f_bar)(u - u_bar) / sum (u - u_bar)^2      (with a bias term)

Per sample this is the document's ``1/K_j = h_j . a_hat / f_j``; the window makes it robust.
``u`` is itself noisy (the healthy set's noise seen along h_j, variance ``sigma_u^2``), which
biases the plain fit towards zero by ``sigma_u^2 / rms(u)^2``; the sums are corrected for it
(errors in variables with a known variance).

A new scale factor is accepted only when every test passes (docs/self-calibration.md,
"Acceptance"):

1. enough samples and enough excitation (the RMS and the integral of ``u`` along the axis);
2. the corrected residuals ``f/K_j - u`` pass the relations: their RMS is within a factor of
   the noise expected for a healthy sensor (a noisy or spiking sensor fails here);
3. the standard error of ``K_j`` is a small fraction of the admissible error;
4. ``K_j > 0`` and ``|K_j / Kh_j - 1|`` within the plausibility limit (a stuck or sign-flipped
   sensor fails here), the fitted bias within its limit (a large bias is another fault).

The first test that fails gives the reason of the refusal.

`SelfCalibrator` keeps six running sums in two banks (O(1) per sample, nothing grows): the
window holds between ``max_window/2`` and ``max_window`` samples. `CalibrationWindow` is the
operator's manual path: open it for a sensor now, read the report, apply only on request.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from fdir.analysis import ambiguity_dimension
from fdir.arraycal import ArrayCalConfig, ArrayCalibrator, ScaleFactorProposal
from fdir.errors import ConfigurationError, FdirError
from fdir.geometry import FloatArray
from fdir.health import CALIBRATING, FAILED, SCALE_KIND, SUSPECT, Event
from fdir.joint_scale import consistent, joint_fit
from fdir.observability import ObservabilityConfig, ObservabilityReport
from fdir.recovery import (
    CalibrationStatus,
    PipelineView,
    Recovery,
    RecoveryAction,
    SelfCalResult,
    StepRecord,
)

logger = logging.getLogger(__name__)

__all__ = [
    "CalibrationRefused",
    "CalibrationStatus",
    "CalibrationWindow",
    "ReferenceCheck",
    "ReferenceSample",
    "SelfCalConfig",
    "SelfCalResult",
    "SelfCalibration",
    "SelfCalibrator",
    "reference_row",
]


class CalibrationRefused(FdirError, RuntimeError):
    """A calibration that was asked to be applied but does not pass its acceptance tests."""


#: Fit models of `SelfCalConfig.model`.
_MODELS = ("auto", "scale", "scale+bias")


def _check_positive(name: str, value: float, upper: float = math.inf) -> None:
    if not (math.isfinite(value) and 0.0 < value <= upper):
        limit = f"in (0, {upper:g}]" if math.isfinite(upper) else "finite and > 0"
        raise ConfigurationError(f"{name}: {value!r} must be {limit}")


@dataclass(frozen=True)
class SelfCalConfig:
    """Acceptance rules and window of the eq. 6 self-calibration.

    Parameters
    ----------
    rate_hz : float
        Sample rate (converts the window and the excitation integral to samples).
    admissible_error : float
        ``eps_adm``, the admissible relative scale-factor error (default 1e-3).
    std_fraction : float
        The standard error of ``K_j / Kh_j`` must not exceed ``std_fraction * admissible_error``.
    plausibility : float
        Largest accepted ``|K_j / Kh_j - 1|``.
    max_bias : float
        Largest accepted fitted bias, in m/s^2 (fits with a bias term).
    max_noise_ratio : float
        Largest accepted RMS of the corrected residuals over the RMS a healthy sensor gives.
    min_samples : int
        Fewest samples in the window before any decision (2000: 10 s at 200 Hz, so that a
        second fault brewing in the reference set has time to show).
    min_excitation_rms : float
        Smallest RMS of ``u`` (centred when fitting a bias) along the sensor axis, m/s^2.
    min_excitation : float
        Smallest excitation integral ``sum u^2 dt`` (centred when fitting a bias), (m/s^2)^2 s.
    max_window_s : float
        Window while the excitation is enough, s (the window holds between half of it and all
        of it; 600).
    longest_window_s : float
        Longest window while the excitation is scarce, s (3600): a bank that alone could not
        reach the standard-error limit is merged into the older one instead of replacing it,
        so a rarely excited axis (a lateral sensor) keeps every pass of excitation it saw
        until together they are enough.
    model : str
        "scale+bias" fits ``f = K u + b`` (needs ``u`` to vary), "scale" fits ``f = K u``
        (works on a steady burn, but an offset leaks into K), "auto" (default) takes the first
        of the two that passes.
    reference_z : float
        Standard errors beyond the healthy band that a reference sensor's scale error, jointly
        estimated over the window, may reach before the fit is refused (default 6): eq. 6
        trusts the reference, and a second fault in it (two faulty sensors, one taken for
        a third) moves the new scale factor by about its own size.
    healthy_error : float
        Largest scale-factor error of a healthy sensor (relative); `SelfCalibration` takes the
        Pipeline's ``healthy_scale_error`` when it attaches.
    assumed_bias : float
        Offset, m/s^2, the plain fit allows for: its standard error includes the leak
        ``assumed_bias * |sum u| / sum u^2`` (2e-4: twice the error model's offset spread
        of 1e-4, docs/fdir-runtime.md "Scenario generator").
    correct_eiv : bool
        Remove the noise of ``u`` from ``sum u^2`` (errors in variables).
    """

    rate_hz: float = 200.0
    admissible_error: float = 1e-3
    std_fraction: float = 0.025
    plausibility: float = 0.05
    max_bias: float = 0.02
    max_noise_ratio: float = 1.5
    min_samples: int = 2000
    min_excitation_rms: float = 0.1
    min_excitation: float = 1.0
    max_window_s: float = 600.0
    longest_window_s: float = 3600.0
    model: str = "auto"
    reference_z: float = 6.0
    healthy_error: float = 3e-4
    assumed_bias: float = 2e-4
    correct_eiv: bool = True

    def __post_init__(self) -> None:
        _check_positive("rate_hz", self.rate_hz, 100_000.0)
        _check_positive("admissible_error", self.admissible_error, 0.5)
        _check_positive("std_fraction", self.std_fraction, 1.0)
        _check_positive("plausibility", self.plausibility, 0.9)
        _check_positive("max_bias", self.max_bias)
        if not (math.isfinite(self.max_noise_ratio) and self.max_noise_ratio >= 1.0):
            raise ConfigurationError(f"max_noise_ratio: {self.max_noise_ratio!r} must be >= 1")
        if not (isinstance(self.min_samples, int) and self.min_samples >= 10):
            raise ConfigurationError(f"min_samples: {self.min_samples!r} must be an int >= 10")
        _check_positive("min_excitation_rms", self.min_excitation_rms)
        _check_positive("min_excitation", self.min_excitation)
        _check_positive("max_window_s", self.max_window_s, 86_400.0)
        _check_positive("longest_window_s", self.longest_window_s, 7 * 86_400.0)
        if self.longest_window_s < self.max_window_s:
            raise ConfigurationError(
                f"longest_window_s: {self.longest_window_s!r} s must be >= max_window_s "
                f"({self.max_window_s!r} s)"
            )
        if self.model not in _MODELS:
            raise ConfigurationError(f"model: {self.model!r} is not one of {', '.join(_MODELS)}")
        _check_positive("reference_z", self.reference_z)
        if not (math.isfinite(self.healthy_error) and 0.0 <= self.healthy_error < 0.5):
            raise ConfigurationError(
                f"healthy_error: {self.healthy_error!r} must be finite, >= 0 and < 0.5"
            )
        if not (math.isfinite(self.assumed_bias) and self.assumed_bias >= 0.0):
            raise ConfigurationError(f"assumed_bias: {self.assumed_bias!r} must be finite, >= 0")
        if self.max_window_samples < 2 * self.min_samples:
            raise ConfigurationError(
                f"max_window_s: {self.max_window_s!r} s holds {self.max_window_samples} samples, "
                f"fewer than twice min_samples ({2 * self.min_samples})"
            )

    @property
    def max_window_samples(self) -> int:
        """Longest window in samples."""
        return round(self.max_window_s * self.rate_hz)

    @property
    def longest_window_samples(self) -> int:
        """Longest window in samples, while the excitation is scarce."""
        return round(self.longest_window_s * self.rate_hz)

    @property
    def max_rel_std(self) -> float:
        """Largest accepted relative standard error of the new scale factor."""
        return self.std_fraction * self.admissible_error


def reference_row(
    h: npt.ArrayLike,
    healthy: Sequence[int] | npt.NDArray[np.bool_],
    sensor: int,
    sigma: float | npt.ArrayLike = 1.0,
) -> tuple[FloatArray, float]:
    """Row g with ``u = g . m = h_j . a_hat_G`` and the noise sigma of that ``u``.

    ``a_hat_G`` is the weighted least-squares specific force from the healthy set G:
    ``a_hat_G = (H_G^T S_G H_G)^-1 H_G^T S_G m_G`` with ``S = diag(1/sigma^2)``, so
    ``g_G = h_j (H_G^T S_G H_G)^-1 H_G^T S_G`` and ``var u = sum_i g_i^2 sigma_i^2``.

    Parameters
    ----------
    h : array_like, shape (n, 3)
        Measurement matrix.
    healthy : sequence of int or bool array of shape (n,)
        The healthy set G (must not contain ``sensor`` and must span 3-D).
    sensor : int
        The sensor j being calibrated.
    sigma : float or array_like of shape (n,)
        Noise sigma of each measurement ``m_i``, m/s^2.

    Returns
    -------
    g : ndarray, shape (n,)
        Zero outside G.
    sigma_u : float
        Noise sigma of ``u``, m/s^2.
    """
    hm = np.asarray(h, dtype=np.float64)
    if hm.ndim != 2 or hm.shape[1] != 3:
        raise ConfigurationError(f"h: expected shape (n, 3), got {hm.shape}")
    n = hm.shape[0]
    if not (0 <= sensor < n):
        raise ConfigurationError(f"sensor: {sensor!r} outside 0..{n - 1}")
    hv = np.asarray(healthy)
    if hv.dtype == np.bool_:
        if hv.shape != (n,):
            raise ConfigurationError(f"healthy: expected {n} flags, got shape {hv.shape}")
        idx = np.flatnonzero(hv)
    else:
        idx = np.unique(hv.astype(np.int64).reshape(-1))
        if idx.size and (idx[0] < 0 or idx[-1] >= n):
            raise ConfigurationError(f"healthy: indices {idx.tolist()} outside 0..{n - 1}")
    if sensor in idx:
        raise ConfigurationError(f"healthy: contains the sensor being calibrated ({sensor})")
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n,))
    if not np.all(np.isfinite(sig) & (sig > 0.0)):
        raise ConfigurationError(f"sigma: {sig.tolist()} must be finite and > 0")
    hg = hm[idx]
    wg = 1.0 / sig[idx] ** 2
    normal = hg.T @ (wg[:, None] * hg)
    if idx.size < 3 or np.linalg.matrix_rank(normal) < 3:
        raise ConfigurationError(
            f"healthy: sensors {idx.tolist()} do not span 3-D, no reference for sensor {sensor}"
        )
    g = np.zeros(n)
    g[idx] = np.linalg.solve(normal, hm[sensor]) @ (hg.T * wg)
    sigma_u = float(np.sqrt(np.sum(g[idx] ** 2 * sig[idx] ** 2)))
    return g, sigma_u


@dataclass(frozen=True)
class ReferenceSample:
    """One sample of the reference set, for the test that it holds no fault (`add`).

    Attributes
    ----------
    x : ndarray, shape (n,)
        Each reference sensor's axis reading from the reference's own estimate, whitened
        (``h_i . a_hat_R / sigma_i``; zero outside the reference).
    z : ndarray, shape (n,)
        The reference's whitened parity residual projected back, ``W_R (m / sigma)``.
    projector : ndarray, shape (n, n)
        ``W_R``, the reference's parity projector in whitened units.
    structural : int
        Scale-error combinations of the reference that no excitation reveals (its
        ambiguity dimension: 1, the common scale error, unless sensors are parallel).
    redundant : bool
        False when the reference is three sensors: nothing can check it (the other fields
        are then empty).
    others_out : int
        Sensors out of service besides the one being calibrated. With none, a three-sensor
        reference is the whole rest of a four-sensor layout after its one fault, and eq. 6
        takes it for healthy as the single-fault model does; with any, two faults are in play
        already and an unchecked reference is not trusted.
    """

    x: FloatArray
    z: FloatArray
    projector: FloatArray
    structural: int
    redundant: bool = True
    others_out: int = 0


@dataclass(frozen=True)
class ReferenceCheck:
    """What makes a `ReferenceSample` of one reference set: ``a_hat_R = P m`` and ``W_R``."""

    fit: FloatArray  # (3, n), zero outside the reference set
    inv_sigma: FloatArray  # (n,): 1 / sigma_i, zero outside
    projector: FloatArray  # (n, n)
    structural: int
    dof: int
    others_out: int

    @classmethod
    def build(
        cls, h: FloatArray, reference: npt.NDArray[np.bool_], sigma: FloatArray
    ) -> ReferenceCheck:
        """The check of the sensors ``reference`` (they span 3-D: `reference_row` said so)."""

        n = h.shape[0]
        idx = np.flatnonzero(reference)
        hg = h[idx]
        wg = 1.0 / sigma[idx] ** 2
        fit = np.zeros((3, n))
        fit[:, idx] = np.linalg.solve(hg.T @ (wg[:, None] * hg), hg.T * wg)
        inv_sigma = np.zeros(n)
        inv_sigma[idx] = 1.0 / sigma[idx]
        hw = hg * inv_sigma[idx][:, None]  # whitened rows
        projector = np.zeros((n, n))
        projector[np.ix_(idx, idx)] = np.eye(idx.size) - hw @ np.linalg.pinv(hw)
        structural = ambiguity_dimension(hg, range(idx.size))
        others_out = n - int(idx.size) - 1
        return cls(fit, inv_sigma, projector, structural, int(idx.size) - 3, others_out)

    def sample(self, h: FloatArray, m: FloatArray) -> ReferenceSample:
        """The reference sample of the measurements m (m/s^2)."""
        if self.dof <= 0:
            empty = np.zeros(0)
            return ReferenceSample(
                empty, empty, np.zeros((0, 0)), 0, redundant=False, others_out=self.others_out
            )
        x = (h @ (self.fit @ m)) * self.inv_sigma
        z = self.projector @ (m * self.inv_sigma)
        return ReferenceSample(x, z, self.projector, self.structural)


def _merged_reference(old: list[Any] | None, new: list[Any] | None) -> list[Any] | None:
    """The reference set's normal equations of two banks as one ([G, g, structural, unchecked])."""
    if old is None or new is None:
        return new if old is None else old
    if old[0].shape != new[0].shape:
        return new  # the reference set changed between the banks: the newer one stands
    return [old[0] + new[0], old[1] + new[1], max(int(old[2]), int(new[2])), old[3] + new[3]]


class SelfCalibrator:
    """Running eq. 6 fit for one sensor: ``f = K u (+ b)`` over a bounded window.

    Parameters
    ----------
    sensor : int
        Index of the sensor (reported back).
    k_old : float
        The believed scale factor ``Kh_j`` (raw units per m/s^2); the sums are kept relative
        to it (``r = f - Kh_j u``) for numerical precision.
    sensor_sigma : float
        Noise sigma of the sensor's measurement ``f / K``, m/s^2.
    reference_sigma : float
        Noise sigma of ``u`` (from `reference_row`), m/s^2.
    config : SelfCalConfig, optional
        Acceptance rules and window.
    """

    def __init__(
        self,
        sensor: int,
        k_old: float,
        sensor_sigma: float,
        reference_sigma: float,
        config: SelfCalConfig | None = None,
    ) -> None:
        _check_positive("k_old", k_old)
        _check_positive("sensor_sigma", sensor_sigma)
        if not (math.isfinite(reference_sigma) and reference_sigma >= 0.0):
            raise ConfigurationError(f"reference_sigma: {reference_sigma!r} must be finite, >= 0")
        self.sensor = int(sensor)
        self.k_old = float(k_old)
        self.sensor_sigma = float(sensor_sigma)
        self.reference_sigma = float(reference_sigma)
        self.config = config if config is not None else SelfCalConfig()
        self._bank = max(1, self.config.max_window_samples // 2)
        self.reset()

    def reset(self) -> None:
        """Empty the window."""
        # Sums of the current bank and of the previous (full) one:
        # n, sum u, sum u^2, sum r, sum r u, sum r^2 with r = f - k_old u; and the reference
        # set's normal equations of its own scale errors, [G, g, structural] (`fdir.joint_scale`)
        self._cur = [0.0] * 6
        self._old = [0.0] * 6
        self._ref_cur: list[Any] | None = None
        self._ref_old: list[Any] | None = None
        self.rejected_samples = 0

    @property
    def samples(self) -> int:
        """Samples in the window."""
        return int(self._cur[0] + self._old[0])

    def add(self, u: float, f: float, reference: ReferenceSample | None = None) -> bool:
        """Add one sample: ``u = h_j . a_hat_G`` (m/s^2) and the raw output ``f``.

        ``reference`` is the reference set's parity in this sample (`reference_parity`), for
        the test that the reference itself holds no fault. Non-finite values are skipped
        (counted in ``rejected_samples``). Returns True when the sample was used.
        """
        if not (math.isfinite(u) and math.isfinite(f)):
            self.rejected_samples += 1
            return False
        c = self._cur
        r = f - self.k_old * u
        c[0] += 1.0
        c[1] += u
        c[2] += u * u
        c[3] += r
        c[4] += r * u
        c[5] += r * r
        if reference is not None:
            self._add_reference(reference)
        if c[0] >= self._bank:
            self._close_bank()
        return True

    def _close_bank(self) -> None:
        """The current bank is full: it replaces the old one, or joins it while scarce.

        A bank whose excitation alone would give a standard error within the limit replaces
        the old bank (the window then holds between half of ``max_window_s`` and all of it,
        and follows a drifting scale factor). A bank that could not is merged into the old
        one, up to ``longest_window_s``: throwing it away would throw away the only passes of
        excitation a rarely excited axis gets, and its fit would never be precise enough.
        """
        c, o = self._cur, self._old
        cfg = self.config
        n = c[0]
        centred = c[2] - c[1] * c[1] / n - n * self.reference_sigma**2
        # the bank's own precision law: std(K)/K = sqrt(sigma^2 + sigma_u^2) / sqrt(sum u^2)
        noise = math.hypot(self.sensor_sigma, self.reference_sigma)
        enough = centred > 0.0 and noise <= cfg.max_rel_std * math.sqrt(centred)
        if enough or n + o[0] > cfg.longest_window_samples:
            self._old = c
            self._ref_old = self._ref_cur
        else:
            self._old = [a + b for a, b in zip(o, c, strict=True)]
            self._ref_old = _merged_reference(self._ref_old, self._ref_cur)
        self._cur = [0.0] * 6
        self._ref_cur = None

    def add_many(self, u: npt.ArrayLike, f: npt.ArrayLike) -> int:
        """Add a sequence of samples (shape (N,) each); returns how many were used."""
        ua = np.asarray(u, dtype=np.float64).reshape(-1)
        fa = np.asarray(f, dtype=np.float64).reshape(-1)
        if ua.shape != fa.shape:
            raise ConfigurationError(f"f: expected shape {ua.shape} like u, got {fa.shape}")
        used = 0
        for ui, fi in zip(ua.tolist(), fa.tolist(), strict=True):
            used += self.add(ui, fi)
        return used

    def result(self) -> SelfCalResult:
        """The current fit and its acceptance (O(1)).

        With ``model="auto"`` both fits are made from the same sums: the one with a bias term
        when it passes, else the plain one when it passes with the bias leak counted (see
        `SelfCalConfig.assumed_bias`), else the refusal of the better of the two.
        """
        model = self.config.model
        if model != "auto":
            return self._fit(model == "scale+bias")
        with_bias = self._fit(True)
        if with_bias.accepted:
            return with_bias
        plain = self._fit(False)
        if plain.accepted:
            return plain
        if math.isfinite(plain.rel_std) and not (plain.rel_std >= with_bias.rel_std):
            return plain
        return with_bias

    def _fit(self, bias_term: bool) -> SelfCalResult:
        cfg = self.config
        n, su, suu, sr, sru, srr = (float(a + b) for a, b in zip(self._cur, self._old, strict=True))
        k0 = self.k_old
        s2u = self.reference_sigma**2
        dt = 1.0 / cfg.rate_hz
        nan = math.nan
        name = "scale+bias" if bias_term else "scale"
        if n < 3:
            return self._refused(name, n, nan, 0.0, nan, 0.0, 0.0, nan, f"only {int(n)} samples")
        if bias_term:
            # Centred sums: S_xy = sum (x - x_bar)(y - y_bar).
            cuu = suu - su * su / n
            cru = sru - sr * su / n
            crr = srr - sr * sr / n
            dof = n - 2.0
            eiv = (n - 1.0) * s2u
        else:
            cuu, cru, crr, dof, eiv = suu, sru, srr, n - 1.0, n * s2u
        # Errors in variables: E[sum u^2] = sum u_true^2 + N sigma_u^2 (centred: N - 1), and
        # E[sum r u] = (K - Kh) sum u_true^2 - Kh N sigma_u^2, so both get the noise put back.
        uu = cuu - eiv if cfg.correct_eiv else cuu
        ru = cru + k0 * eiv if cfg.correct_eiv else cru
        if uu <= 0.0:
            return self._refused(
                name, n, nan, 0.0, nan, 0.0, 0.0, nan, "axis not excited: no signal above the noise"
            )
        delta = ru / uu  # K - Kh
        k = k0 + delta
        # Residual of the fit with the measured u: RSS = S_rr - 2 d S_ru + d^2 S_uu.
        rss = max(crr - 2.0 * delta * cru + delta * delta * cuu, 0.0)
        s2_fit = rss / dof
        k_abs = abs(k) if k != 0.0 else k0
        s2_pred = k_abs * k_abs * (self.sensor_sigma**2 + s2u)
        noise_ratio = math.sqrt(s2_fit / s2_pred)
        std = math.sqrt(max(s2_fit, s2_pred) / uu)
        rel_std = std / k_abs
        if bias_term:
            bias = (sr - delta * su) / n / k_abs
        else:
            bias = 0.0
            # A bias b the plain fit ignores moves K by b sum u / sum u^2 (relative, b in m/s^2).
            leak = cfg.assumed_bias * abs(su) / uu
            rel_std = math.sqrt(rel_std * rel_std + leak * leak)
            std = rel_std * k_abs
        excitation = uu * dt
        rms = math.sqrt(uu / n)
        rel_change = k / k0 - 1.0

        def refuse(reason: str) -> SelfCalResult:
            return self._refused(name, n, k, bias, std, excitation, rms, noise_ratio, reason)

        about = " about its mean" if bias_term else ""
        if n < cfg.min_samples:
            return refuse(f"only {int(n)} samples, {cfg.min_samples} needed")
        if rms < cfg.min_excitation_rms:
            return refuse(
                f"axis not excited: rms specific force along the axis{about} {rms:.3g} m/s^2 "
                f"< {cfg.min_excitation_rms:g}"
            )
        if excitation < cfg.min_excitation:
            return refuse(
                f"not enough excitation: {excitation:.3g} (m/s^2)^2 s < {cfg.min_excitation:g}"
            )
        if noise_ratio > cfg.max_noise_ratio:
            return refuse(
                f"corrected residuals fail the relations: rms {noise_ratio:.2f} times the "
                f"expected noise > {cfg.max_noise_ratio:g}"
            )
        doubt = self._reference_doubt()
        if doubt:
            return refuse(doubt)
        if rel_std > cfg.max_rel_std:
            return refuse(
                f"standard error {rel_std * 1e6:.1f} ppm > {cfg.max_rel_std * 1e6:.1f} ppm "
                f"(excitation {excitation:.3g} (m/s^2)^2 s)"
            )
        if k <= 0.0 or abs(rel_change) > cfg.plausibility:
            return refuse(
                f"implausible scale factor {k:.6g} (change {rel_change:+.3%}, "
                f"limit {cfg.plausibility:.1%}): not a scale-factor fault"
            )
        if abs(bias) > cfg.max_bias:
            return refuse(
                f"bias {bias:.3g} m/s^2 beyond {cfg.max_bias:g}: not a scale-factor fault"
            )
        return SelfCalResult(
            sensor=self.sensor,
            model=name,
            k_old=k0,
            k=k,
            bias=bias,
            std_error=std,
            rel_change=rel_change,
            rel_std=rel_std,
            samples=int(n),
            excitation=excitation,
            excitation_rms=rms,
            noise_ratio=noise_ratio,
            accepted=True,
            reason="",
        )

    def _add_reference(self, ref: ReferenceSample) -> None:
        bank = self._ref_cur
        if bank is None:
            n = ref.x.shape[0]
            bank = self._ref_cur = [np.zeros((n, n)), np.zeros(n), ref.structural, 0]
        if not ref.redundant:
            if ref.others_out > 0:
                bank[3] += 1  # a sample whose reference nothing could check, two faults in play
            return
        if bank[0].shape[0] != ref.x.shape[0]:
            n = ref.x.shape[0]
            bank[0], bank[1] = np.zeros((n, n)), np.zeros(n)
        bank[0] += np.outer(ref.x, ref.x) * ref.projector
        bank[1] += ref.x * ref.z
        bank[2] = max(int(bank[2]), ref.structural)

    def _reference_doubt(self) -> str:
        """Why the reference set cannot be trusted over the window ("" when it can).

        eq. 6 takes the reference for healthy. Two faults, one of them taken for the
        sensor being calibrated, leave a reference that holds the other; during a burn
        along one axis it can even look consistent. So the window's joint fit of the
        reference's own scale errors (`fdir.joint_scale`) must see every combination that
        some excitation reveals (all but the reference's structural ambiguity) and find
        each reference sensor within the healthy band ``e0 + reference_z se``.
        """
        banks = [b for b in (self._ref_cur, self._ref_old) if b is not None]
        if not banks:
            return ""
        if any(int(b[3]) > 0 for b in banks):
            return (
                "the reference set is three sensors and another sensor is out of service too: "
                "nothing checks that the reference holds no fault (an operator may apply the "
                "fit by force)"
            )
        # the banks in order, as sum() adds them (the same bits), typed as arrays
        gram: FloatArray = banks[0][0]
        g: FloatArray = banks[0][1]
        for b in banks[1:]:
            gram, g = gram + b[0], g + b[1]
        structural = max(int(b[2]) for b in banks)
        cfg = self.config
        # a direction counts as seen when the window measures it to a quarter of the gap
        # between the healthy and the admissible error (175 ppm by default): a second fault
        # of twice the admissible error there stands out of the band e0 + reference_z se
        precision = (cfg.admissible_error - cfg.healthy_error) / 4.0
        fit = joint_fit(gram, g, np.ones(g.shape[0]), cfg.healthy_error, cfg.reference_z, precision)
        unseen = fit.free.shape[1] - structural
        if unseen > 0:
            return (
                f"the reference set cannot be checked yet: the window's excitation leaves {unseen} "
                "combination(s) of its scale errors unseen (excite another axis)"
            )
        if not consistent(fit, ()):
            bad = np.flatnonzero(fit.active & (np.abs(fit.estimate) > fit.tolerance))
            return (
                "the reference set holds a fault: scale error(s) beyond the healthy band on "
                f"sensor(s) {', '.join(str(int(i)) for i in bad) or '(a combination)'}"
            )
        return ""

    def _refused(
        self,
        model: str,
        n: float,
        k: float,
        bias: float,
        std: float,
        excitation: float,
        rms: float,
        noise_ratio: float,
        reason: str,
    ) -> SelfCalResult:
        return SelfCalResult(
            sensor=self.sensor,
            model=model,
            k_old=self.k_old,
            k=k,
            bias=bias,
            std_error=std,
            rel_change=k / self.k_old - 1.0 if math.isfinite(k) else math.nan,
            rel_std=std / abs(k) if math.isfinite(k) and k != 0.0 else math.nan,
            samples=int(n),
            excitation=excitation,
            excitation_rms=rms,
            noise_ratio=noise_ratio,
            accepted=False,
            reason=reason,
        )


class CalibrationWindow:
    """The operator's manual calibration of one sensor: open now, report, apply on request.

    Feed it with `add` on every sample (the pipeline does); `report` gives the fit and why it
    would be refused; `apply` returns the new scale factor once, and only when the fit is
    accepted (or when forced, which still refuses a non-positive or non-finite value).

    Parameters
    ----------
    calibrator : SelfCalibrator
        The fit (its ``sensor`` and ``k_old`` name the sensor and its belief).
    t_open : float
        Time the window was opened, s.
    label : str, optional
        Sensor label for messages.
    """

    def __init__(self, calibrator: SelfCalibrator, t_open: float, label: str = "") -> None:
        if not math.isfinite(t_open):
            raise ConfigurationError(f"t_open: {t_open!r} must be finite")
        self.calibrator = calibrator
        self.t_open = float(t_open)
        self.t_last = float(t_open)
        self.label = label or str(calibrator.sensor)
        self.applied: SelfCalResult | None = None

    @property
    def sensor(self) -> int:
        """Index of the sensor."""
        return self.calibrator.sensor

    @property
    def is_open(self) -> bool:
        """True until the result has been applied."""
        return self.applied is None

    @property
    def duration(self) -> float:
        """Seconds between opening and the last sample."""
        return self.t_last - self.t_open

    def add(self, t: float, u: float, f: float, reference: ReferenceSample | None = None) -> bool:
        """One sample (ignored once applied); ``reference`` as in `SelfCalibrator.add`."""
        if self.applied is not None:
            return False
        if math.isfinite(t) and t > self.t_last:
            self.t_last = float(t)
        return self.calibrator.add(u, f, reference)

    def report(self) -> SelfCalResult:
        """The current estimate, its confidence and its acceptance."""
        return self.applied if self.applied is not None else self.calibrator.result()

    def apply(self, force: bool = False) -> SelfCalResult:
        """Take the result: returns it (``k`` is the new scale factor); the window closes.

        Raises
        ------
        CalibrationRefused
            When the fit is not accepted (and not forced), or has no usable value at all.
        """
        if self.applied is not None:
            raise CalibrationRefused(f"sensor {self.label}: calibration window already applied")
        res = self.calibrator.result()
        if not (math.isfinite(res.k) and res.k > 0.0):
            raise CalibrationRefused(
                f"sensor {self.label}: no usable scale factor ({res.reason or 'no fit'})"
            )
        if not res.accepted and not force:
            raise CalibrationRefused(f"sensor {self.label}: refused: {res.reason}")
        if not res.accepted:
            logger.warning("sensor %s: forced calibration despite: %s", self.label, res.reason)
        self.applied = res
        return res


# -- the Pipeline's self-calibration component ---------------------------------------------------


class SelfCalibration(Recovery):
    """Self-calibration for the Pipeline: eq. 6 for FAILED scale-factor sensors, continuous
    calibration of the whole array, the observability monitor and manual windows.

    - A sensor the Pipeline confirms FAILED with fault type "scale" goes to CALIBRATING; its raw
      output is fitted against ``u = h_j . a_hat`` from the sensors in use (`SelfCalibrator`)
      and, once the fit passes every acceptance test, it returns to OK with the new scale factor
      (event "recalibrated": ``old``, ``new``, ``confidence = 1 - rel_std``; the detail gives
      the samples used, the standard error and the excitation).
    - The continuous calibration (`ArrayCalibrator`) sees every sample the Pipeline accepts;
      its gate is closed while any sensor is SUSPECT or a fault is unisolated. Its proposals
      become "proposed" events (and are applied when ``apply_proposals``); the observability
      of each sensor is in ``Estimate.calibration`` and its changes are "observability" events.
    - Manual windows (`open_window`, `window_report`, `apply_window`, `close_window`; the
      Pipeline's ``open_calibration`` and friends call them) fit any sensor against the others
      and change nothing until applied.

    Parameters
    ----------
    config : SelfCalConfig, optional
        Acceptance rules of eq. 6 (its ``rate_hz`` is replaced by the Pipeline's).
    continuous : bool
        Run the continuous array calibration (default True).
    array_config : ArrayCalConfig, optional
        Its options (``rate_hz`` replaced by the Pipeline's).
    apply_proposals : bool
        Adopt the continuous calibration's proposals at once (default False: they are only
        reported, for the gateway's calibration policy).
    observability_config : ObservabilityConfig, optional
    check_every_s : float
        Seconds between two acceptance checks of an eq. 6 fit (0.25).
    observability_every_s : float
        Seconds between two observability assessments (10; about 1 ms each), and at once
        after a sensor's scale factor changed.
    """

    def __init__(
        self,
        config: SelfCalConfig | None = None,
        *,
        continuous: bool = True,
        array_config: ArrayCalConfig | None = None,
        apply_proposals: bool = False,
        observability_config: ObservabilityConfig | None = None,
        check_every_s: float = 0.25,
        observability_every_s: float = 10.0,
    ) -> None:
        _check_positive("check_every_s", check_every_s, 3600.0)
        for name, flag in (("continuous", continuous), ("apply_proposals", apply_proposals)):
            if not isinstance(flag, bool):
                raise ConfigurationError(f"{name}: {flag!r} is not a bool")
        self.config = config if config is not None else SelfCalConfig()
        self.continuous = continuous
        self.array_config = array_config if array_config is not None else ArrayCalConfig()
        self.apply_proposals = apply_proposals
        self.observability_config = observability_config
        self.check_every_s = float(check_every_s)
        _check_positive("observability_every_s", observability_every_s, 3600.0)
        self.observability_every_s = float(observability_every_s)
        self._obs_t = -math.inf
        self._obs_dirty = False
        self.tracks = continuous
        self.pipeline: PipelineView | None = None
        self.array_cal: ArrayCalibrator | None = None
        self._auto: dict[int, SelfCalibrator] = {}
        # per fit: [sum u g m (n,), sum u^2] -> the reference's weights on the others' errors
        self._weights: dict[int, list[Any]] = {}
        self._window_weights: dict[int, list[Any]] = {}
        self._windows: dict[int, CalibrationWindow] = {}
        self._fits: dict[int, SelfCalResult] = {}
        self._refs: dict[tuple[bytes, int], tuple[FloatArray, float, ReferenceCheck] | None] = {}
        self._seen = 0
        self._check_every = 1
        self._blocks_seen = -1
        self._observable: npt.NDArray[np.bool_] | None = None
        self._full_scale = math.inf
        self._signature: tuple[bytes, tuple[str, ...]] | None = None
        self.status = CalibrationStatus(math.nan, None, None)

    # -- the Recovery interface -------------------------------------------------------------

    def reset(self) -> None:
        """Forget every window, fit and proposal (`Pipeline.reset`); keep the binding."""
        self._obs_t = -math.inf
        self._obs_dirty = False
        self._auto = {}
        self._weights = {}
        self._window_weights = {}
        self._windows = {}
        self._fits = {}
        self._seen = 0
        self._blocks_seen = -1
        self._observable = None
        self._signature = None
        self.status = CalibrationStatus(math.nan, None, None)
        if self.pipeline is not None:
            self.attach(self.pipeline)

    def attach(self, pipeline: PipelineView) -> None:
        """Bind to the Pipeline (called once by it)."""
        self.pipeline = pipeline
        self._full_scale = pipeline.full_scale
        rate = pipeline.rate_hz
        self.config = replace(
            self.config, rate_hz=rate, healthy_error=pipeline.thresholds.healthy_scale_error
        )
        self._check_every = max(1, round(self.check_every_s * rate))
        if self.continuous:
            self.array_cal = ArrayCalibrator(
                pipeline.array,
                pipeline.scale_factors,
                pipeline.noise_sigma,
                replace(self.array_config, rate_hz=rate),
            )
            self.array_cal.on_block = self._proposals

    def calibration_status(self) -> CalibrationStatus:
        """The status attached to every `Estimate` (``calibration``)."""
        return self.status

    def _pipe(self) -> PipelineView:
        if self.pipeline is None:
            raise ConfigurationError("self-calibration: not attached to a Pipeline")
        return self.pipeline

    def wants_samples(self) -> bool:
        """True while an eq. 6 fit runs or is due, or a manual window is open."""
        if self._auto or self._windows:
            return True
        pipe = self._pipe()
        status, kinds = pipe.status, pipe.fault_types
        return any(s == "FAILED" and k in _FITTABLE for s, k in zip(status, kinds, strict=True))

    def scale_factor_restored(self, sensor: int, value: float) -> None:
        """The Pipeline believes ``value`` again for ``sensor`` (the device holds it): drop the
        eq. 6 fit made against the other belief (a new one starts from the next sample, the
        sensor being FAILED "scale") and give the continuous calibration the new belief."""
        self._auto.pop(sensor, None)
        self._fits.pop(sensor, None)
        self._weights.pop(sensor, None)
        self._signature = None
        if self.array_cal is not None:
            self.array_cal.reset_sensor(sensor, value)
            self._obs_dirty = True

    def observe(self, record: StepRecord) -> Sequence[RecoveryAction]:
        """Feed the eq. 6 fits with one processed sample; return the status changes due."""
        actions: list[RecoveryAction] = []
        st = record.status
        signature = (st.tobytes(), record.fault_types)
        if signature != self._signature:  # statuses changed: start or stop fits
            self._signature = signature
            for j in range(st.shape[0]):
                code = int(st[j])
                kind = record.fault_types[j]
                if code == FAILED and kind in _FITTABLE:
                    # Collect from the confirmation on (the burn that revealed the fault is
                    # the best excitation); CALIBRATING once the fault is known to be "scale".
                    if j not in self._auto:
                        sig = float(record.sigma[j])
                        self._auto[j] = SelfCalibrator(
                            j, float(record.scale_factors[j]), sig, sig, self.config
                        )
                    if kind == SCALE_KIND:
                        actions.append(RecoveryAction("calibrating", j, detail="eq. 6 window open"))
                elif j in self._auto and code not in (FAILED, CALIBRATING):
                    del self._auto[j]  # excluded, included or recalibrated by someone else
                    self._fits.pop(j, None)
        if not (self._auto or self._windows):
            return actions
        # While a fault is being isolated the reference itself is in doubt: skip the sample,
        # and start the automatic windows again (their last samples may hold the new fault).
        if (st == SUSPECT).any() or self._pipe().mode == "UNISOLATED":
            for j, cal in self._auto.items():
                cal.reset()
                self._weights.pop(j, None)
            return actions
        self._seen += 1
        check = self._seen % self._check_every == 0
        mz = np.where(record.usable, record.m, 0.0)
        for j, cal in list(self._auto.items()):
            if (
                self._feed(cal, record, mz, self._weights.setdefault(j, [np.zeros(mz.size), 0.0]))
                and check
            ):
                res = cal.result()
                self._fits[j] = res
                if res.accepted and int(st[j]) == CALIBRATING:
                    actions.append(
                        RecoveryAction(
                            "recalibrated",
                            j,
                            scale_factor=res.k,
                            confidence=1.0 - res.rel_std,
                            detail=_describe(res, "eq. 6"),
                        )
                    )
                    del self._auto[j]
                    self._fits.pop(j, None)
                    acc = self._weights.pop(j, None)
                    if self.array_cal is not None:
                        self.array_cal.reset_sensor(
                            j, res.k, max(res.rel_std, 1e-7), _reference_weights(acc)
                        )
                        self._obs_dirty = True
        for j, win in self._windows.items():
            if win.is_open and self._feed(
                win.calibrator,
                record,
                mz,
                self._window_weights.setdefault(j, [np.zeros(mz.size), 0.0]),
            ):
                win.t_last = max(win.t_last, record.t)
                if check:
                    self._fits[j] = win.calibrator.result()
        if check:
            self._refresh(record.t)
        return actions

    def _feed(
        self, cal: SelfCalibrator, record: StepRecord, mz: FloatArray, acc: list[Any]
    ) -> bool:
        """One sample into a fit; ``acc`` sums ``u g m`` and ``u^2`` for the reference weights."""
        j = cal.sensor
        fj = float(record.raw[j])
        if not (
            record.present[j] and math.isfinite(fj) and abs(fj) <= self._full_scale * cal.k_old
        ):
            return False
        row = self._reference(record.used, j, record)
        if row is None:
            return False
        g, sigma_u, check = row
        cal.reference_sigma = sigma_u
        u = float(g @ mz)
        if not cal.add(u, fj, check.sample(record.H, mz)):
            return False
        acc[0] += u * (g * mz)
        acc[1] += u * u
        return True

    def _reference(
        self, used: npt.NDArray[np.bool_], j: int, record: StepRecord
    ) -> tuple[FloatArray, float, ReferenceCheck] | None:
        """Row g of ``u = h_j . a_hat`` over the sensors in use other than j, with the test
        of that reference set (cached)."""
        key = (used.tobytes(), j)
        if key not in self._refs:
            ref = used.copy()
            ref[j] = False
            try:
                g, sigma_u = reference_row(record.H, ref, j, record.sigma)
            except ConfigurationError:
                self._refs[key] = None  # the reference set does not span 3-D
            else:
                check = ReferenceCheck.build(
                    np.asarray(record.H, dtype=np.float64),
                    ref,
                    np.broadcast_to(np.asarray(record.sigma, dtype=np.float64), ref.shape),
                )
                self._refs[key] = (g, sigma_u, check)
        return self._refs[key]

    # -- continuous calibration (every accepted sample) -------------------------------------

    def track(self, t: float, m: FloatArray, in_set: npt.NDArray[np.bool_], gate: bool) -> None:
        """One sample for the continuous calibration (the Pipeline calls it on each)."""
        if self.array_cal is not None:
            self.array_cal.update(t, m, in_set, gate)  # blocks end in `_proposals`

    def track_block(self, t: FloatArray, m: FloatArray, in_set: npt.NDArray[np.bool_]) -> None:
        """A quiet block of samples, shapes (N,) and (N, n), one healthy set (fast path)."""
        if self.array_cal is not None:
            self.array_cal.update_many(t, m, in_set)  # blocks end in `_proposals`

    def _proposals(self, proposals: list[ScaleFactorProposal]) -> None:
        """After each block the continuous calibration applies: proposals, status, events.

        With ``apply_proposals`` an adopted scale factor acts from the next sample in `step`;
        in `Pipeline.run` from the end of the vectorised block under way (up to
        ``block_size`` samples later), so the two paths may then differ slightly.
        """
        cal = self.array_cal
        if cal is None:
            return
        pipe = self._pipe()
        for prop in proposals:
            j = prop.sensor
            detail = (
                f"continuous calibration: {prop.rel_change * 1e6:+.1f} ppm, "
                f"std {prop.rel_std * 1e6:.1f} ppm"
            )
            if self.apply_proposals and pipe.status[j] == "OK":
                pipe.set_scale_factor(
                    j, prop.k_new, prop.t, confidence=1.0 - prop.rel_std, detail=detail
                )
                cal.rebase(j, prop.k_new)
            else:
                pipe.post_event(
                    Event(
                        "proposed",
                        j,
                        prop.t,
                        fault=SCALE_KIND,
                        size=prop.rel_change,
                        old=prop.k_old,
                        new=prop.k_new,
                        confidence=1.0 - prop.rel_std,
                        detail=detail,
                    )
                )
        self._refresh(cal.t)

    def _refresh(self, t: float) -> None:
        """Rebuild the status (after a calibration block or an eq. 6 check)."""
        cal = self.array_cal
        est, obs = self.status.array, self.status.observability
        if cal is not None and cal.blocks_used != self._blocks_seen:
            # the filter moved: its estimate and the observability (about 1 ms) anew
            self._blocks_seen = cal.blocks_used
            if cal.blocks_used > 0:
                est = cal.estimate()
                due = not (cal.t - self._obs_t < self.observability_every_s)
                if obs is None or due or self._obs_dirty:
                    pipe = self._pipe()
                    obs = cal.observability(
                        in_set=pipe.healthy, status=pipe.status, config=self.observability_config
                    )
                    self._obs_t = cal.t
                    self._obs_dirty = False
                    self._observability_events(obs)
        self.status = CalibrationStatus(t, est, obs, tuple(self._fits.values()))

    def _observability_events(self, obs: ObservabilityReport) -> None:
        now = obs.observable
        before = self._observable
        self._observable = now
        if before is None:
            before = np.zeros_like(now)
        pipe = self._pipe()
        for s in obs.sensors:
            if bool(now[s.sensor]) != bool(before[s.sensor]):
                detail = "observable" if s.observable else f"not observable: {s.reason}"
                pipe.post_event(
                    Event("observability", s.sensor, obs.t, size=s.recent_std, detail=detail)
                )

    # -- manual windows -----------------------------------------------------------------------

    def open_window(self, sensor: int, t: float = math.nan) -> CalibrationWindow:
        """Open a manual calibration window for a sensor now (replacing an open one)."""
        pipe = self._pipe()
        j = _sensor_index(sensor, pipe.n)
        sig = float(pipe.noise_sigma[j])
        k_old = float(pipe.scale_factors[j])
        t_open = t if math.isfinite(t) else 0.0
        win = CalibrationWindow(
            SelfCalibrator(j, k_old, sig, sig, self.config), t_open, pipe.array.labels[j]
        )
        self._windows[j] = win
        self._fits.pop(j, None)
        self._window_weights.pop(j, None)
        logger.info("manual calibration window opened for sensor %s", pipe.array.labels[j])
        return win

    def window_report(self, sensor: int) -> SelfCalResult:
        """The open window's current fit and acceptance."""
        return self._window(sensor).report()

    def apply_window(self, sensor: int, force: bool = False, t: float = math.nan) -> Event:
        """Adopt the window's scale factor (raises CalibrationRefused when it is refused)."""
        win = self._window(sensor)
        res = win.apply(force=force)
        pipe = self._pipe()
        what = "manual calibration" + (" (forced)" if force and not res.accepted else "")
        event = pipe.set_scale_factor(
            win.sensor, res.k, t, confidence=1.0 - res.rel_std, detail=_describe(res, what)
        )
        del self._windows[win.sensor]
        self._fits.pop(win.sensor, None)
        self._auto.pop(win.sensor, None)
        acc = self._window_weights.pop(win.sensor, None)
        if self.array_cal is not None:
            self.array_cal.reset_sensor(
                win.sensor, res.k, max(res.rel_std, 1e-7), _reference_weights(acc)
            )
            self._obs_dirty = True
        return event

    def close_window(self, sensor: int) -> None:
        """Close a manual window without applying anything."""
        win = self._window(sensor)
        del self._windows[win.sensor]
        self._fits.pop(win.sensor, None)
        self._window_weights.pop(win.sensor, None)

    def _window(self, sensor: int) -> CalibrationWindow:
        j = _sensor_index(sensor, self._pipe().n)
        win = self._windows.get(j)
        if win is None:
            raise CalibrationRefused(f"sensor {j}: no calibration window is open")
        return win


#: Fault types for which an eq. 6 window collects samples ("unknown": not yet classified).
_FITTABLE = (SCALE_KIND, "unknown")


def _reference_weights(acc: list[Any] | None) -> FloatArray | None:
    """``c_i = g_i sum(u m_i) / sum(u^2)``: how the fit's reference weighed sensor i.

    The eq. 6 fit ties the new scale factor to ``u = sum_i g_i m_i``; the relative error it
    inherits is ``sum_i c_i e_i`` with these weights (they sum to 1).
    """
    if acc is None or not acc[1] > 0.0:
        return None
    c: FloatArray = acc[0] / acc[1]
    return c if abs(float(c.sum())) > 1e-6 else None


def _describe(res: SelfCalResult, what: str) -> str:
    return (
        f"{what}: {res.samples} samples, {res.rel_change * 1e6:+.1f} ppm, "
        f"std {res.rel_std * 1e6:.1f} ppm, excitation {res.excitation:.3g} (m/s^2)^2 s"
    )


def _sensor_index(sensor: int, n: int) -> int:
    if isinstance(sensor, bool) or not isinstance(sensor, int | np.integer):
        raise ConfigurationError(f"sensor: {sensor!r} is not an index")
    if not 0 <= int(sensor) < n:
        raise ConfigurationError(f"sensor: {sensor!r} outside 0..{n - 1}")
    return int(sensor)
