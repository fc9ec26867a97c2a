"""The recovery seam: what a recovery component (self-calibration) sees and may do.

The Pipeline hands a `Recovery` a `StepRecord` after each sample it asks for and applies the
`RecoveryAction` objects it returns. A recovery reads or calls the pipeline only through
`PipelineView` (the Pipeline satisfies it), so this module and `fdir.selfcal` never import
`fdir.pipeline`. The records of the self-calibration's state, `SelfCalResult` (one eq. 6 fit)
and `CalibrationStatus` (attached to every `fdir.estimate.Estimate`), live here too: the
estimate carries them, and the estimate sits below the pipeline.

Dependencies run one way: fdir.health <- fdir.recovery <- fdir.estimate <- fdir.pipeline, and
fdir.selfcal builds on fdir.recovery.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from fdir.arraycal import ArrayCalEstimate
from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray, SensorArray
from fdir.health import Event
from fdir.observability import ObservabilityReport
from fdir.thresholds import ThresholdSet

__all__ = [
    "CalibrationStatus",
    "PipelineView",
    "Recovery",
    "RecoveryAction",
    "SelfCalResult",
    "StepRecord",
]

BoolArray = npt.NDArray[np.bool_]


class PipelineView(Protocol):
    """What a recovery component may read or call on the Pipeline it is attached to."""

    @property
    def array(self) -> SensorArray:
        """The layout."""
        ...

    @property
    def n(self) -> int:
        """Number of sensors."""
        ...

    @property
    def rate_hz(self) -> float:
        """Sample rate, Hz."""
        ...

    @property
    def full_scale(self) -> float:
        """Largest plausible |m|, m/s^2; beyond it a value is rejected."""
        ...

    @property
    def noise_sigma(self) -> FloatArray:
        """Noise sigma of each measurement ``m_i``, m/s^2, shape (n,)."""
        ...

    @property
    def thresholds(self) -> ThresholdSet:
        """The decision thresholds (the healthy scale error among them)."""
        ...

    @property
    def scale_factors(self) -> FloatArray:
        """The current belief Kh, shape (n,)."""
        ...

    @property
    def status(self) -> tuple[str, ...]:
        """Each sensor's status name."""
        ...

    @property
    def mode(self) -> str:
        """The module mode's name."""
        ...

    @property
    def fault_types(self) -> tuple[str, ...]:
        """Each sensor's fault type ("" when none)."""
        ...

    @property
    def healthy(self) -> BoolArray:
        """Sensors in service (OK or SUSPECT), shape (n,)."""
        ...

    def set_scale_factor(
        self,
        sensor: int,
        value: float,
        t: float = ...,
        confidence: float = ...,
        detail: str = ...,
    ) -> Event:
        """Adopt a new scale factor and return the sensor to service ("recalibrated")."""
        ...

    def post_event(self, event: Event) -> None:
        """Add an event to those of the current sample."""
        ...


@dataclass(frozen=True)
class SelfCalResult:
    """The state of one eq. 6 fit.

    Attributes
    ----------
    sensor : int
        Index of the sensor.
    model : str
        The fit: "scale" (``f = K u``) or "scale+bias" (``f = K u + b``).
    k_old : float
        The scale factor believed when the window opened (``Kh_j``).
    k : float
        The fitted scale factor (NaN while nothing could be fitted).
    bias : float
        The fitted bias in m/s^2 (0 when no bias term is fitted).
    std_error : float
        Standard error of ``k`` (raw units per m/s^2); for the plain fit it includes the leak
        of an offset of ``assumed_bias``.
    rel_change : float
        ``k / k_old - 1``.
    rel_std : float
        ``std_error / k``: the confidence reported with a recalibration.
    samples : int
        Samples in the window.
    excitation : float
        ``sum u^2 dt`` (centred with a bias term, noise removed), (m/s^2)^2 s.
    excitation_rms : float
        RMS of ``u`` on the same basis, m/s^2.
    noise_ratio : float
        RMS of the corrected residuals over the expected healthy RMS.
    accepted : bool
        True when every acceptance test passes.
    reason : str
        Why it is refused (empty when accepted).
    """

    sensor: int
    model: str
    k_old: float
    k: float
    bias: float
    std_error: float
    rel_change: float
    rel_std: float
    samples: int
    excitation: float
    excitation_rms: float
    noise_ratio: float
    accepted: bool
    reason: str


@dataclass(frozen=True)
class CalibrationStatus:
    """What the self-calibration knows, attached to every `Estimate` (``calibration``).

    Attributes
    ----------
    t : float
        Time of the last update, s.
    array : ArrayCalEstimate or None
        The continuous calibration's estimate (None when it is off).
    observability : ObservabilityReport or None
        Which sensors' scale factors the recent data determine, and why not.
    fits : tuple of SelfCalResult
        The eq. 6 fits in progress (automatic for CALIBRATING sensors, and manual windows),
        as of their last check.
    """

    t: float
    array: ArrayCalEstimate | None
    observability: ObservabilityReport | None
    fits: tuple[SelfCalResult, ...] = ()

    def fit(self, sensor: int) -> SelfCalResult | None:
        """The fit in progress for a sensor, if any."""
        for res in self.fits:
            if res.sensor == sensor:
                return res
        return None


@dataclass(frozen=True)
class RecoveryAction:
    """What a `Recovery` component asks the Pipeline to do with one sensor.

    Attributes
    ----------
    kind : str
        "calibrating" (FAILED -> CALIBRATING), "recalibrated" (FAILED or CALIBRATING -> OK
        with ``scale_factor``), "failed" (CALIBRATING -> FAILED, calibration abandoned) or
        "excluded" (-> EXCLUDED).
    sensor : int
    scale_factor : float
        The new Kh for "recalibrated" (raw units per m/s^2).
    confidence : float
        Reported with the "recalibrated" event.
    detail : str
        Free text carried into the event.
    """

    kind: str
    sensor: int
    scale_factor: float = math.nan
    confidence: float = math.nan
    detail: str = ""


class StepRecord:
    """What a `Recovery` component sees after each sample (reused: copy what you keep).

    Attributes (n sensors)
    ----------
    t : float
    m : (n,) measurements ``raw / Kh`` (NaN where not usable)
    raw : (n,) raw outputs as received
    usable : (n,) bool, the value was present and plausible
    healthy : (n,) bool, in service (OK or SUSPECT)
    a_hat : (3,) the estimate (from the sensors in ``used``)
    used : (n,) bool
    parity : (r,) whitened parity vector of the sensors in service
    present : (n,) bool, the sensor delivered a value in this sample
    status : (n,) int8 status codes (`fdir.health.SensorStatus`)
    fault_types : tuple of str, per sensor ("" when healthy)
    scale_factors : (n,) current Kh
    H : (n, 3) the layout's axes
    sigma : (n,) noise sigma of m
    """

    __slots__ = (
        "H",
        "a_hat",
        "fault_types",
        "healthy",
        "m",
        "parity",
        "present",
        "raw",
        "scale_factors",
        "sigma",
        "status",
        "t",
        "usable",
        "used",
    )

    def __init__(self, h: FloatArray, sigma: FloatArray) -> None:
        n = h.shape[0]
        self.t = math.nan
        self.m: FloatArray = np.zeros(n)
        self.raw: FloatArray = np.zeros(n)
        self.usable: BoolArray = np.zeros(n, dtype=bool)
        self.healthy: BoolArray = np.zeros(n, dtype=bool)
        self.a_hat: FloatArray = np.zeros(3)
        self.used: BoolArray = np.zeros(n, dtype=bool)
        self.parity: FloatArray = np.zeros(0)
        self.present: BoolArray = np.zeros(n, dtype=bool)
        self.status: npt.NDArray[np.int8] = np.zeros(n, dtype=np.int8)
        self.fault_types: tuple[str, ...] = ("",) * n
        self.scale_factors: FloatArray = np.ones(n)
        self.H = h
        self.sigma = sigma


class Recovery:
    """Base class of a recovery component (the seam for in-flight self-calibration).

    The Pipeline calls `attach` once, then, after every sample for which `wants_samples` is
    true, `observe` with a `StepRecord`; the returned actions are applied at once, in order
    (`RecoveryAction`). Recalibration should be attempted only for sensors whose
    ``fault_types`` entry is "scale". During `Pipeline.run`, samples a recovery component
    wants are processed one by one (the fast vectorised path is used only while it wants
    none).
    """

    def attach(self, pipeline: PipelineView) -> None:
        """Called once by the Pipeline it is given to."""

    def reset(self) -> None:
        """Forget everything learnt; called by `Pipeline.reset` (after `attach`)."""

    def wants_samples(self) -> bool:
        """True while the component needs to see samples (e.g. a sensor is FAILED)."""
        return False

    def observe(self, record: StepRecord) -> Sequence[RecoveryAction]:
        """Look at one processed sample; return actions (usually none)."""
        return ()

    #: True when the component wants `track` / `track_block` on every sample (continuous
    #: calibration); they never force the per-sample path.
    tracks: bool = False

    def track(self, t: float, m: FloatArray, in_set: BoolArray, gate: bool) -> None:
        """Every accepted sample: ``m = raw / Kh`` (n,), the OK sensors in use, and whether
        nothing is being isolated (``gate``)."""

    def track_block(self, t: FloatArray, m: FloatArray, in_set: BoolArray) -> None:
        """A quiet block of the vectorised path: t (N,), m (N, n), one set in use."""

    def scale_factor_restored(self, sensor: int, value: float) -> None:
        """`Pipeline.restore_scale_factor` set the sensor's Kh to ``value`` (now FAILED,
        "scale"): forget what was learnt with the previous belief."""

    def calibration_status(self) -> CalibrationStatus | None:
        """What `Estimate.calibration` carries (None by default)."""
        return None

    def open_window(self, sensor: int, t: float) -> object:
        """Open a manual calibration window (see `Pipeline.open_calibration`)."""
        raise ConfigurationError("calibration: this recovery component has no manual windows")

    def window_report(self, sensor: int) -> SelfCalResult:
        """The open window's fit (see `Pipeline.calibration_report`)."""
        raise ConfigurationError("calibration: this recovery component has no manual windows")

    def apply_window(self, sensor: int, force: bool, t: float) -> Event:
        """Adopt the window's result (see `Pipeline.apply_calibration`)."""
        raise ConfigurationError("calibration: this recovery component has no manual windows")

    def close_window(self, sensor: int) -> None:
        """Close a manual window (see `Pipeline.close_calibration`)."""
        raise ConfigurationError("calibration: this recovery component has no manual windows")
