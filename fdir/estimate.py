"""What the Pipeline returns: `Estimate` (one sample) and `RunResult` (columns).

The statuses, modes, flags and `Event` they carry are defined in `fdir.health` (the health
model) and importable from here as well; `Estimate.calibration` is a
`fdir.recovery.CalibrationStatus`.

Monitoring (`Estimate.monitored`): whether the sensors in use would still detect an offset of the
admissible error on any one of them; an estimate that is not monitored is not valid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fdir.geometry import FloatArray
from fdir.health import (
    CALIBRATING,
    DEGRADED,
    EVENT_KINDS,
    EXCLUDED,
    FAILED,
    FLAG_ABSENT,
    FLAG_BAD_VALUE,
    FLAG_COMMON_MODE,
    FLAG_NAMES,
    FLAG_TIME_NAN,
    FLAG_TIME_ORDER,
    LOST,
    MODE_NAMES,
    NOMINAL,
    OFFLINE,
    OK,
    STATUS_NAMES,
    SUSPECT,
    UNISOLATED,
    Event,
    flag_names,
)
from fdir.recovery import CalibrationStatus

#: The health names this module has always offered, re-exported from fdir.health.
__all__ = [
    "CALIBRATING",
    "DEGRADED",
    "EVENT_KINDS",
    "EXCLUDED",
    "FAILED",
    "FLAG_ABSENT",
    "FLAG_BAD_VALUE",
    "FLAG_COMMON_MODE",
    "FLAG_NAMES",
    "FLAG_TIME_NAN",
    "FLAG_TIME_ORDER",
    "LOST",
    "MODE_NAMES",
    "NOMINAL",
    "OFFLINE",
    "OK",
    "STATUS_NAMES",
    "SUSPECT",
    "UNISOLATED",
    "BoolArray",
    "Estimate",
    "Event",
    "Int8Array",
    "RunResult",
    "flag_names",
]

BoolArray = npt.NDArray[np.bool_]
Int8Array = npt.NDArray[np.int8]


@dataclass(frozen=True, slots=True)
class Estimate:
    """The Pipeline's answer for one sample.

    Attributes (n sensors)
    ----------
    t : float
        Sample time, s.
    specific_force : ndarray, shape (3,)
        Corrected specific force (weighted least squares over the sensors in use), m/s^2;
        NaN when it cannot be formed.
    valid : bool
        True when the mode is NOMINAL or DEGRADED, the sample was accepted and the estimate is
        ``monitored``.
    status : tuple of str, length n
        Each sensor's health (STATUS_NAMES).
    mode : str
        Module mode (MODE_NAMES).
    reconstructed : ndarray, shape (n,)
        Raw outputs the module vouches for: the sensor's own output when it is in the
        estimate (``used``), else rebuilt from the estimate, ``Kh_i h_i . a_hat`` (eq. 5).
    used : ndarray of bool, shape (n,)
        The sensors that formed this sample's estimate.
    statistic, threshold : float
        The diagnosis method's test statistic and its threshold (the parity chi-square for
        ``glt`` and ``combined``).
    evidence : ndarray, shape (n,)
        Per-sensor suspicion, 1.0 = that sensor's threshold.
    fault_tolerance : int
        Further additive faults the sensors in service can isolate.
    detectable : int
        Further additive faults they can detect.
    bases : int
        Measurement bases (independent triples) among the sensors in service.
    events : tuple of Event
        What changed in this sample.
    flags : tuple of str
        Problems with the sample itself (FLAG_NAMES).
    rejected : ndarray of bool, shape (n,)
        Values rejected in this sample (present but NaN, infinite or beyond full scale).
    calibration : CalibrationStatus or None
        The self-calibration's state (`fdir.recovery.CalibrationStatus`: the continuous
        calibration's estimate, per-sensor observability, the eq. 6 fits in progress) when the
        Pipeline has that recovery component; None otherwise.
    monitored : bool
        The sensors in use would still detect an offset of the admissible error on any one of
        them (`fdir.pipeline.monitoring_gap`); False means the values are no longer checked by
        any parity relation for at least one sensor (and ``valid`` is False).
    """

    t: float
    specific_force: FloatArray
    valid: bool
    status: tuple[str, ...]
    mode: str
    reconstructed: FloatArray
    used: BoolArray
    statistic: float
    threshold: float
    evidence: FloatArray
    fault_tolerance: int
    detectable: int
    bases: int
    events: tuple[Event, ...] = ()
    flags: tuple[str, ...] = ()
    rejected: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    calibration: CalibrationStatus | None = None
    monitored: bool = True


class RunResult:
    """`Pipeline.run` output: the estimates as columns (N samples, n sensors) plus events.

    Attributes
    ----------
    t : (N,) ; specific_force : (N, 3) ; valid : (N,) bool
    status : (N, n) int8, codes into STATUS_NAMES ; mode : (N,) int8, codes into MODE_NAMES
    reconstructed : (N, n) ; used : (N, n) bool
    statistic, threshold : (N,) ; evidence : (N, n) float32
    fault_tolerance, detectable : (N,) int8 ; bases : (N,) int16
    flags : (N,) uint8 (bits, see FLAG_NAMES) ; rejected : (N, n) bool
    monitored : (N,) bool
    events : list of Event
    """

    def __init__(self, count: int, n: int) -> None:
        self.t: FloatArray = np.full(count, np.nan)
        self.specific_force: FloatArray = np.full((count, 3), np.nan)
        self.valid: BoolArray = np.zeros(count, dtype=bool)
        self.status: Int8Array = np.zeros((count, n), dtype=np.int8)
        self.mode: Int8Array = np.zeros(count, dtype=np.int8)
        self.reconstructed: FloatArray = np.full((count, n), np.nan)
        self.used: BoolArray = np.zeros((count, n), dtype=bool)
        self.statistic: FloatArray = np.full(count, np.nan)
        self.threshold: FloatArray = np.full(count, np.nan)
        self.evidence: npt.NDArray[np.float32] = np.zeros((count, n), dtype=np.float32)
        self.fault_tolerance: Int8Array = np.zeros(count, dtype=np.int8)
        self.detectable: Int8Array = np.zeros(count, dtype=np.int8)
        self.bases: npt.NDArray[np.int16] = np.zeros(count, dtype=np.int16)
        self.flags: npt.NDArray[np.uint8] = np.zeros(count, dtype=np.uint8)
        self.rejected: BoolArray = np.zeros((count, n), dtype=bool)
        self.monitored: BoolArray = np.zeros(count, dtype=bool)
        self.events: list[Event] = []

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def estimate(self, k: int) -> Estimate:
        """Sample k as an `Estimate` (its events are those with the sample's time)."""
        tk = float(self.t[k])
        return Estimate(
            t=tk,
            specific_force=self.specific_force[k].copy(),
            valid=bool(self.valid[k]),
            status=tuple(STATUS_NAMES[c] for c in self.status[k]),
            mode=MODE_NAMES[int(self.mode[k])],
            reconstructed=self.reconstructed[k].copy(),
            used=self.used[k].copy(),
            statistic=float(self.statistic[k]),
            threshold=float(self.threshold[k]),
            evidence=self.evidence[k].astype(np.float64),
            fault_tolerance=int(self.fault_tolerance[k]),
            detectable=int(self.detectable[k]),
            bases=int(self.bases[k]),
            events=tuple(e for e in self.events if e.t == tk),
            flags=flag_names(int(self.flags[k])),
            rejected=self.rejected[k].copy(),
            monitored=bool(self.monitored[k]),
        )

    def events_of(self, kind: str, sensor: int | None = None) -> list[Event]:
        """Events of one kind (and one sensor when given), in order."""
        return [e for e in self.events if e.kind == kind and (sensor is None or e.sensor == sensor)]

    def first(self, kind: str, sensor: int | None = None) -> Event | None:
        """The first event of a kind (and sensor), or None."""
        found = self.events_of(kind, sensor)
        return found[0] if found else None

    def status_is(self, name: str) -> BoolArray:
        """(N, n) bool: where sensors had the given status."""
        out: BoolArray = self.status == STATUS_NAMES.index(name)
        return out

    def mode_is(self, name: str) -> BoolArray:
        """(N,) bool: where the module was in the given mode."""
        out: BoolArray = self.mode == MODE_NAMES.index(name)
        return out
