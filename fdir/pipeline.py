"""`Pipeline`: fault detection, isolation and reconstruction, sample by sample.

::

    from fdir import SensorArray, Pipeline, Scenario

    array = SensorArray.preset("seed-9")
    pipe = Pipeline(array, array.scale_factors, noise_sigma=2e-3, rate_hz=200.0)
    est = pipe.step(t, raw, present)          # one sample -> Estimate
    result = pipe.run(t_all, raw_all, present_all)   # (N,), (N, n) -> RunResult (columns)

Each sample: measurements in acceleration units ``m = f / Kh`` (raw outputs divided by the
believed scale factors, `Pipeline.scale_factors`); values that are absent, NaN, infinite or
beyond full scale are left out; the diagnosis method (`fdir.methods`) tests the sensors in
service; the health state machine below turns its verdicts into statuses and events; the
specific force is the weighted least-squares estimate over the sensors in service that the
method does not blame in this sample, and every other sensor's raw output is rebuilt from it
(eq. 5). All matrices are precomputed per sensor set (`fdir.reconstruction.GeometryTable`).

The parts: the tuning is a `fdir.pipeline_config.PipelineConfig`; the per-sensor statuses,
counters and episodes are `fdir.sensor_health.SensorHealth`'s; the residual sums and the fault
type are `fdir.classifier.FaultClassifier`'s. The Pipeline runs them in order per sample
(`_screen`, `_diagnose`, `_recover`, `_estimate`), keeps the module-level state (the
unisolated alarm, the twin rule, mode and monitoring reports) and the vectorised blocks of
`run`.

Health state machine (per sensor):

- OK -> SUSPECT ("isolated") when the method blames it;
- SUSPECT -> FAILED ("confirmed") after ``confirm_samples`` blamed samples, once the method
  agrees (`DiagnosisMethod.confirmable`: the GLT waits until its episode fit has tested the
  culprit); -> OK ("cleared")
  after ``clear_samples`` consecutive samples without blame; a sensor that turns SUSPECT
  ``intermittent_limit`` times within ``intermittent_window_s`` is confirmed at once (its type
  then comes from the classifier: "intermittent" for spikes, "scale" for a drift growing through
  the per-sample threshold);
- a present sensor with ``dead_after`` consecutive rejected values fails as "dead"; one whose raw
  output repeats exactly ``stuck_after`` times fails as "stuck";
- ``offline_after`` consecutive absent samples -> OFFLINE; ``online_after`` present samples
  bring it back to OK;
- FAILED sensors keep being compared with the estimate (``r = m - h . a_hat``) to classify the
  fault: "scale" (r follows the sensor's own axis reading), "bias" (r constant), "noisy" (r
  scatters far beyond the noise) or "unknown" (not enough excitation yet); with
  ``exclude_other_faults`` a sensor whose fault is not a scale-factor fault goes on to EXCLUDED;
- a `Recovery` component (self-calibration) can move a FAILED sensor to CALIBRATING and back to
  OK with a new scale factor ("recalibrated"), or to EXCLUDED.

Whenever the set of sensors in service changes, the method's accumulated evidence is reset.

Validity: an estimate is valid only while it is *monitored* (`monitoring_gap`: the sensors in use
would detect an offset of the admissible error on any one of them) and the mode is NOMINAL or
DEGRADED. On a set that cannot isolate, an alarm without culprit ends only once the quiet samples
since bound every sensor's scale and offset errors below the admissible ones (`_released`), and a
"scale" culprit whose parity column has a twin waits for its own residual to be classified.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any, Unpack

import numpy as np
import numpy.typing as npt

from fdir.classifier import FaultClassifier
from fdir.errors import ConfigurationError
from fdir.estimate import (
    CALIBRATING,
    DEGRADED,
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
    Estimate,
    Event,
    RunResult,
    flag_names,
)
from fdir.geometry import FloatArray, SensorArray
from fdir.health import SCALE_KIND, ModuleMode
from fdir.methods import method_class
from fdir.methods.base import Block, DiagnosisMethod, MethodContext, ParitySample, Verdict
from fdir.pipeline_config import PipelineConfig, PipelineOptions
from fdir.reconstruction import COVER_TOLERANCE, GeometryTable, SubsetGeometry
from fdir.recovery import Recovery, RecoveryAction, SelfCalResult, StepRecord
from fdir.sensor_health import RECLASSIFIABLE, HealthSettings, SensorHealth
from fdir.thresholds import ThresholdSet
from fdir.validation import positive_float

logger = logging.getLogger(__name__)

BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

#: Samples of mean parity by which `monitoring_gap` judges a sensor set: the GLT's episode
#: window (0.2 s at 200 Hz), over which a persistent offset stands out of the noise.
MONITOR_SAMPLES = 40


def monitoring_gap(
    geo: SubsetGeometry,
    sigma: FloatArray,
    thresholds: ThresholdSet,
    labels: Sequence[str],
    samples: int = MONITOR_SAMPLES,
) -> str:
    """Why the sensor set ``geo`` no longer checks its estimate, or "" when it does.

    A set monitors its estimate when an offset of the admissible error ``eps_adm`` on any one
    of its sensors would be detected: over ``samples`` samples the mean parity gains the
    non-centrality ``samples w_jj (eps_adm / sigma_j)^2``, which must reach the per-sample
    chi-square threshold of the set's degrees of freedom. It fails for fewer than four
    sensors (no parity at all) and for a sensor in no parity relation (``w_jj = 0``, e.g. the
    only sensor of a set with a component along some axis).

    Returns
    -------
    str
        "" when monitored; otherwise one line naming the sensors that would go unchecked.
    """
    if not geo.spans:
        return "the sensors in use do not span 3-D"
    if geo.dof <= 0:
        return f"{len(geo.members)} sensors in use: no parity relation checks them"
    thr = thresholds.chi2_value(geo.dof)
    eps = thresholds.admissible_error
    seen = samples * geo.w * (eps / sigma) ** 2
    blind = [labels[j] for j in geo.members if not seen[j] >= thr]
    if not blind:
        return ""
    return (
        f"an offset of {eps:g} m/s^2 on {', '.join(blind)} would go undetected "
        f"(in no parity relation of the {len(geo.members)} sensors in use)"
    )


def parallel_columns(geo: SubsetGeometry) -> BoolArray:
    """Sensors of ``geo`` whose parity column is parallel to another sensor's, shape (n,).

    An offset of such a sensor and an offset of its twin move the parity vector along the
    same line: no test can tell which of the two it is.
    """
    d = np.sqrt(np.diag(geo.W))
    covered = d > math.sqrt(COVER_TOLERANCE)
    ds = np.where(covered, d, 1.0)
    cos = np.abs(geo.W) / np.outer(ds, ds)
    np.fill_diagonal(cos, 0.0)
    cos[~covered, :] = 0.0
    cos[:, ~covered] = 0.0
    twins: BoolArray = (cos > 1.0 - 1e-6).any(axis=1)
    return twins


class _Falses(dict[int, BoolArray]):
    """Read-only all-False masks by length (the usual ``rejected`` field)."""

    def __missing__(self, n: int) -> BoolArray:
        a = np.zeros(n, dtype=bool)
        a.setflags(write=False)
        self[n] = a
        return a


_NO_REJECT = _Falses()

# The status codes as plain ints for the per-sample comparisons with the status array: numpy
# looks an IntEnum operand up for its array protocol first, which costs about 3 us per
# comparison (the result is the same).
_OK_CODE, _SUSPECT_CODE, _FAILED_CODE = int(OK), int(SUSPECT), int(FAILED)


def _scale_value(label: str, value: object) -> float:
    """A scale factor given by a caller: a real number, finite and > 0."""
    return positive_float(f"scale_factor: sensor {label!r} value", value)


#: dtype kinds accepted as real numbers (float, signed and unsigned integers).
_REAL_KINDS = "fiu"


def _short(value: object) -> str:
    """repr of a caller's value, cut to one short line for an error message."""
    text = repr(value).replace("\n", " ")
    return text if len(text) <= 60 else text[:57] + "..."


def _real_array(name: str, value: object) -> FloatArray:
    """``value`` as a float64 array; anything but real numbers raises ConfigurationError."""
    if isinstance(value, np.ndarray):
        kind = value.dtype.kind
        if kind == "f" and value.dtype.itemsize == 8:
            return value  # the usual case: no conversion, no copy
        if kind in _REAL_KINDS:
            return value.astype(np.float64)
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):  # ragged nesting, objects numpy cannot line up
        raise ConfigurationError(
            f"{name}: {_short(value)} is not a regular array of real numbers"
        ) from None
    if a.dtype.kind not in _REAL_KINDS:
        raise ConfigurationError(
            f"{name}: {_short(value)} is not an array of real numbers (dtype {a.dtype})"
        )
    return a.astype(np.float64, copy=False)


def _bool_array(name: str, value: object) -> BoolArray:
    """``value`` as a bool array: bools, or integers 0 and 1; anything else raises."""
    if isinstance(value, np.ndarray) and value.dtype.kind == "b":
        return value
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):
        raise ConfigurationError(
            f"{name}: {_short(value)} is not a regular array of bools"
        ) from None
    if a.dtype == np.bool_:
        return a
    # ("False" is a non-empty string, hence True: strings, floats and objects are refused)
    if a.dtype.kind in "iu" and bool(((a == 0) | (a == 1)).all()):
        return a.astype(bool)
    raise ConfigurationError(
        f"{name}: {_short(value)} is not an array of bools or 0/1 (dtype {a.dtype})"
    )


def _real_time(t: object) -> float:
    """A sample time: a real number (its finiteness and order are data checks)."""
    if type(t) is float:
        return t
    if isinstance(t, (int, float, np.integer, np.floating)) and not isinstance(t, (bool, np.bool_)):
        return float(t)
    raise ConfigurationError(f"t: {_short(t)} is not a real number")


class Pipeline:
    """The stateful per-sample FDIR object.

    Parameters
    ----------
    array : SensorArray
        Layout.
    scale_factors : array_like, shape (n,), optional
        Believed scale factors Kh (raw units per m/s^2); default ``array.scale_factors``.
    noise_sigma : float or array_like of shape (n,)
        Noise standard deviation of each measurement in m/s^2 (default 2e-3).
    rate_hz : float, optional
        Sample rate (default: the config's, 200).
    method : str, optional
        Diagnosis method (`fdir.methods`; default: the config's, "combined").
    config : PipelineConfig, optional
        The tuning (`fdir.pipeline_config.PipelineConfig`); default ``PipelineConfig()``.
    recovery : Recovery, optional
        Self-calibration component.
    **options
        Any field of `PipelineConfig` (``confirm_samples=8``, ...): changes ``config``'s
        value (every change checked again).
    """

    def __init__(
        self,
        array: SensorArray,
        scale_factors: npt.ArrayLike | None = None,
        noise_sigma: float | npt.ArrayLike = 2e-3,
        rate_hz: float | None = None,
        method: str | None = None,
        *,
        config: PipelineConfig | None = None,
        recovery: Recovery | None = None,
        **options: Unpack[PipelineOptions],
    ) -> None:
        if not isinstance(array, SensorArray):
            raise ConfigurationError(f"array: expected a SensorArray, got {type(array).__name__}")
        self.array = array
        self.n = array.n
        cfg = _configure(config, rate_hz, method, options)
        self.config = cfg
        kh = array.scale_factors if scale_factors is None else scale_factors
        self._kh: FloatArray = self._check_scale_factors(kh)
        self._inv_kh: FloatArray = 1.0 / self._kh
        self.noise_sigma: FloatArray = self._check_noise_sigma(noise_sigma)
        if recovery is not None and not isinstance(recovery, Recovery):
            raise ConfigurationError(f"recovery: {recovery!r} is not a fdir.pipeline.Recovery")
        self._copy_settings(cfg)
        self._build_parts(cfg, recovery)
        self._recovery_attached = False  # `reset` resets the recovery once it is attached
        self.reset()
        if recovery is not None:
            recovery.attach(self)
            self._recovery_attached = True

    def _copy_settings(self, cfg: PipelineConfig) -> None:
        """The settings read per sample, as plain attributes (also the public names)."""
        self.rate_hz = cfg.rate_hz
        self.method_name = cfg.method
        self.confirm_samples = cfg.confirm_samples
        self.clear_samples = cfg.clear_samples
        self.offline_after = cfg.offline_after
        self.online_after = cfg.online_after
        self.dead_after = cfg.dead_after
        self.stuck_after = cfg.stuck_after
        self.full_scale = cfg.full_scale
        self.intermittent_limit = cfg.intermittent_limit
        self.intermittent_window_s = cfg.intermittent_window_s
        self.noisy_ratio = cfg.noisy_ratio
        self.classify_every = cfg.classify_every
        self.block_size = cfg.block_size
        self.exclude_other_faults = cfg.exclude_other_faults

    def _build_parts(self, cfg: PipelineConfig, recovery: Recovery | None) -> None:
        """Geometry, thresholds, method, health state machine and classifier."""
        n, sig = self.n, self.noise_sigma
        self.geometry = GeometryTable.shared(self.array, sig)
        full = self.geometry.get(self.geometry.full_mask)
        min_w = float(full.w[full.w > 0].min()) if full.dof > 0 else 1.0
        self.thresholds = ThresholdSet.build(
            max_dof=n - 3,
            rate_hz=cfg.rate_hz,
            false_alarm_budget=cfg.false_alarm_budget,
            admissible_error=cfg.admissible_error,
            admissible_scale_error=cfg.admissible_scale_error,
            healthy_scale_error=cfg.healthy_scale_error,
            window_s=cfg.window_s,
            noise_sigma=float(sig.min()),
            min_w=min_w,
        )
        self.context = MethodContext(self.array, sig, cfg.rate_hz, self.geometry, self.thresholds)
        self.method: DiagnosisMethod = method_class(cfg.method)(self.context, cfg.method_options)
        self._bit: IntArray = np.array([1 << i for i in range(n)], dtype=np.int64)
        self._h = np.ascontiguousarray(self.array.H)
        self.recovery = recovery
        self._record = StepRecord(self._h, sig)
        # per sensor set (bit mask): why it does not monitor its estimate ("" when it does),
        # and which sensors have a parallel parity column
        self._gaps: dict[int, str] = {}
        self._twins: dict[int, BoolArray] = {}
        # the events of the current sample, shared with the health state machine
        self._events: list[Event] = []
        settings = HealthSettings(
            confirm_samples=cfg.confirm_samples,
            clear_samples=cfg.clear_samples,
            offline_after=cfg.offline_after,
            online_after=cfg.online_after,
            dead_after=cfg.dead_after,
            stuck_after=cfg.stuck_after,
            intermittent_limit=cfg.intermittent_limit,
            intermittent_window_s=cfg.intermittent_window_s,
            exclude_other_faults=cfg.exclude_other_faults,
        )
        self._health = SensorHealth(n, settings, self._events, self._status_changed)
        self._classifier = FaultClassifier(
            sig, cfg.full_scale, cfg.noisy_ratio, self.thresholds.isolation_margin
        )

    def _check_scale_factors(self, kh: npt.ArrayLike) -> FloatArray:
        try:
            k = np.array(kh, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ConfigurationError(f"scale_factors: {kh!r} is not a list of numbers") from None
        if k.shape != (self.n,):
            raise ConfigurationError(f"scale_factors: expected {self.n} values, got {k.shape[0]}")
        for i, v in enumerate(k):
            if not math.isfinite(v) or v <= 0.0:
                raise ConfigurationError(
                    f"scale_factors: sensor {self.array.labels[i]!r} value {float(v)!r} "
                    "must be finite and > 0"
                )
        return k

    def _check_noise_sigma(self, noise_sigma: float | npt.ArrayLike) -> FloatArray:
        n = self.n
        sig = np.asarray(noise_sigma, dtype=np.float64)
        if sig.ndim == 0:
            sig = np.full(n, float(sig))
        if sig.shape != (n,):
            raise ConfigurationError(
                f"noise_sigma: expected a number or {n} values, got shape {sig.shape}"
            )
        for i, s in enumerate(sig):
            if not math.isfinite(s) or s <= 0.0:
                raise ConfigurationError(
                    f"noise_sigma: sensor {self.array.labels[i]!r} value {float(s)!r} "
                    "must be finite and > 0"
                )
        return sig

    # -- state ------------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the start: every sensor OK, no evidence, no time seen.

        The recovery component forgets its windows and fits as well; the believed scale
        factors stay as they are (a recalibration is not undone).
        """
        self._events.clear()
        self._health.reset()
        self._classifier.reset()
        self._prev_raw: list[float] = [math.nan] * self.n
        self._t_prev = -math.inf
        self._count = 0
        self._mode = NOMINAL
        self._mode_reported = NOMINAL
        self._unisolated = False
        self._quiet_run = 0
        # evidence since the last unisolated alarm on a set that cannot isolate, per sensor:
        # sum u z / sigma, sum u^2 w / sigma^2 (scale), sum z (offset); and its sample count
        self._release: FloatArray = np.zeros((3, self.n))
        self._release_count = 0
        self._release_mask = -1
        # SUSPECT sensors named "scale" whose offset a twin may have: not confirmed (and the
        # module UNISOLATED) until their own residual is classified
        self._awaiting: set[int] = set()
        self._gap_reported = ""
        # samples in a row in which no channel delivered a fresh value (common-mode event)
        self._common_run = 0
        self._sample = ParitySample(self.n, self.geometry.get(self.geometry.full_mask))
        self._refresh()
        self.method.reset()
        if self.recovery is not None and self._recovery_attached:
            self.recovery.reset()

    def _status_changed(self, j: int, service_changed: bool) -> None:
        """What depends on the statuses, after sensor j's changed (`SensorHealth` calls it)."""
        code = int(self._health.status[j])
        if service_changed:
            # the method's evidence was gathered on the old set in service
            self.method.reset()
        if code != SUSPECT:
            self._awaiting.discard(j)
        if code in (OK, SUSPECT):
            # back in service or newly suspected: its residual means something new
            self._classifier.forget(j)
        self._refresh()

    def _refresh(self) -> None:
        """Recompute the cached views of the status (after any change of it)."""
        health = self._health
        st = health.status
        self._healthy_mask = int(health.healthy @ self._bit)
        self._hgeo = self.geometry.get(self._healthy_mask)
        ro = health.healthy.copy()
        ro.setflags(write=False)
        self._healthy_ro = ro
        self._hidx = [int(j) for j in np.flatnonzero(health.healthy)]
        self._all_healthy = len(self._hidx) == self.n
        self._all_ok = bool((st == OK).all())
        self._n_suspect = int((st == SUSPECT).sum())
        self._n_track = int(((st == SUSPECT) | (st == FAILED)).sum())
        self._offline = [int(j) for j in np.flatnonzero(st == OFFLINE)]
        # FAILED sensors whose fault type the data checks may still name (stuck, dead)
        self._watch = [
            int(j) for j in np.flatnonzero(st == FAILED) if health.kinds[j] in RECLASSIFIABLE
        ]
        self._hgap = self._gap_of(self._hgeo)
        self._mode = self._mode_now(self._hgeo)

    def _take_events(self) -> tuple[Event, ...]:
        """The events recorded since the last report (the list is emptied)."""
        if not self._events:
            return ()
        events = tuple(self._events)
        self._events.clear()
        return events

    def _gap_of(self, geo: SubsetGeometry) -> str:
        """`monitoring_gap` of a sensor set, cached by mask."""
        gap = self._gaps.get(geo.mask)
        if gap is None:
            gap = monitoring_gap(geo, self.noise_sigma, self.thresholds, self.array.labels)
            self._gaps[geo.mask] = gap
        return gap

    def _twins_of(self, geo: SubsetGeometry) -> BoolArray:
        """`parallel_columns` of a sensor set, cached by mask."""
        twins = self._twins.get(geo.mask)
        if twins is None:
            twins = parallel_columns(geo)
            self._twins[geo.mask] = twins
        return twins

    def _report_monitoring(self, t: float, gap: str) -> None:
        """A "monitoring" event when the estimate's monitoring changed since the last report."""
        if gap != self._gap_reported:
            self._gap_reported = gap
            detail = f"lost: {gap}" if gap else "resumed"
            self._events.append(Event("monitoring", -1, t, detail=detail))
            logger.info("monitoring %s at t=%.6f", detail, t)

    def _report_mode(self, t: float, mode: ModuleMode) -> None:
        """A "mode" event when the mode changed since the last report."""
        if mode != self._mode_reported:
            self._mode_reported = mode
            self._events.append(Event("mode", -1, t, detail=MODE_NAMES[mode]))

    @property
    def monitored(self) -> bool:
        """The sensors in service would detect an offset of the admissible error on any one."""
        return not self._hgap

    @property
    def scale_factors(self) -> FloatArray:
        """The current belief Kh, shape (n,) (a copy)."""
        return self._kh.copy()

    @property
    def status(self) -> tuple[str, ...]:
        """Each sensor's status name."""
        return self._health.names

    @property
    def mode(self) -> str:
        """The module mode."""
        return MODE_NAMES[self._mode]

    @property
    def fault_types(self) -> tuple[str, ...]:
        """Fault type of each sensor ("" when none): "scale", "bias", "stuck", "dead",
        "noisy", "intermittent" or "unknown"."""
        return tuple(self._health.kinds)

    @property
    def healthy(self) -> BoolArray:
        """Sensors in service (OK or SUSPECT), shape (n,) (a copy)."""
        return self._health.healthy.copy()

    # -- operator and recovery actions ------------------------------------------------------

    def exclude(self, sensor: int, t: float = math.nan, detail: str = "operator") -> Event:
        """Take a sensor out of service (-> EXCLUDED)."""
        j = self._index(sensor)
        return self._health.set_status(j, EXCLUDED, "excluded", t, detail=detail)

    def include(self, sensor: int, t: float = math.nan, detail: str = "operator") -> Event:
        """Return a sensor to service (-> OK), clearing its fault type."""
        j = self._index(sensor)
        self._health.kinds[j] = ""
        return self._health.set_status(j, OK, "included", t, detail=detail)

    def set_scale_factor(
        self,
        sensor: int,
        value: float,
        t: float = math.nan,
        confidence: float = math.nan,
        detail: str = "",
    ) -> Event:
        """Adopt a new scale factor for a sensor and return it to service ("recalibrated")."""
        j = self._index(sensor)
        v = _scale_value(self.array.labels[j], value)
        old = float(self._kh[j])
        self._kh[j] = v
        self._inv_kh[j] = 1.0 / v
        self._health.kinds[j] = ""
        return self._health.set_status(
            j, OK, "recalibrated", t, old=old, new=v, confidence=confidence, detail=detail
        )

    def restore_scale_factor(
        self, sensor: int, value: float, t: float = math.nan, detail: str = ""
    ) -> Event:
        """The device holds ``value``, not the factor the pipeline adopted: believe it again.

        For the daemon's write-back: when writing an adopted scale factor into a device fails
        (or the device reports another one), the pipeline's belief must follow what the device
        really applies. The sensor's believed Kh becomes ``value`` and the sensor goes back to
        FAILED with fault type "scale" (out of the estimate, its output reconstructed), so that
        the recovery component may calibrate it again from fresh evidence.

        Parameters
        ----------
        sensor : int
            Sensor index: OK (usually just after a recalibration), SUSPECT, CALIBRATING or
            FAILED go to FAILED "scale"; an EXCLUDED or OFFLINE sensor keeps its status (only
            the belief changes).
        value : float
            The scale factor the device holds, raw units per m/s^2 (finite, > 0).
        t : float
            Time stamped on the event, s.
        detail : str
            Free text carried into the event (e.g. why the write failed).

        Returns
        -------
        Event
            Kind "restored": ``old`` the factor the pipeline had, ``new`` = ``value``.

        Raises
        ------
        ConfigurationError
            For a bad sensor index or a value that is not finite and > 0.
        """
        j = self._index(sensor)
        v = _scale_value(self.array.labels[j], value)
        old = float(self._kh[j])
        self._kh[j] = v
        self._inv_kh[j] = 1.0 / v
        health = self._health
        if int(health.status[j]) in (EXCLUDED, OFFLINE):
            # out of service for another reason (excluded since, or no data): it stays so,
            # with the device's factor believed from now on
            event = Event(
                "restored", j, float(t), fault=health.kinds[j], old=old, new=v, detail=detail
            )
            self._events.append(event)
            return event
        health.kinds[j] = SCALE_KIND
        health.intermittent[j] = False
        # the classifier's sums were taken with the old belief: start afresh
        self._classifier.forget(j)
        if self.recovery is not None:
            self.recovery.scale_factor_restored(j, v)
        return health.set_status(j, FAILED, "restored", t, old=old, new=v, detail=detail)

    def post_event(self, event: Event) -> None:
        """Add an event (from a recovery component) to those of the current sample."""
        self._events.append(event)

    def _calibration(self) -> Recovery:
        if self.recovery is None:
            raise ConfigurationError(
                "calibration: the pipeline has no recovery component "
                "(Pipeline(..., recovery=fdir.selfcal.SelfCalibration()))"
            )
        return self.recovery

    def open_calibration(self, sensor: int, t: float = math.nan) -> object:
        """Open a manual calibration window for a sensor now; nothing changes until applied."""
        return self._calibration().open_window(self._index(sensor), t)

    def calibration_report(self, sensor: int) -> SelfCalResult:
        """The window's estimate, its confidence and whether it would be accepted."""
        return self._calibration().window_report(self._index(sensor))

    def apply_calibration(self, sensor: int, force: bool = False, t: float = math.nan) -> Event:
        """Adopt the window's scale factor ("recalibrated"); refused unless it passes."""
        return self._calibration().apply_window(self._index(sensor), force, t)

    def close_calibration(self, sensor: int) -> None:
        """Close the window without changing anything."""
        self._calibration().close_window(self._index(sensor))

    def apply(self, action: RecoveryAction, t: float = math.nan) -> Event | None:
        """Apply a recovery action (see `RecoveryAction`); returns the event."""
        j = self._index(action.sensor)
        st = int(self._health.status[j])
        set_status = self._health.set_status
        if action.kind == "recalibrated":
            if st not in (FAILED, CALIBRATING):
                raise ConfigurationError(
                    f"recovery: sensor {j} is {STATUS_NAMES[st]}, only FAILED or CALIBRATING "
                    "sensors can be recalibrated"
                )
            return self.set_scale_factor(
                j, action.scale_factor, t, action.confidence, action.detail
            )
        if action.kind == "calibrating":
            if st != FAILED:
                raise ConfigurationError(f"recovery: sensor {j} is {STATUS_NAMES[st]}, not FAILED")
            return set_status(j, CALIBRATING, "calibrating", t, detail=action.detail)
        if action.kind == "failed":
            if st != CALIBRATING:
                raise ConfigurationError(
                    f"recovery: sensor {j} is {STATUS_NAMES[st]}, not CALIBRATING"
                )
            return set_status(
                j, FAILED, "confirmed", t, detail=action.detail or "calibration abandoned"
            )
        if action.kind == "excluded":
            return set_status(j, EXCLUDED, "excluded", t, detail=action.detail)
        raise ConfigurationError(
            f"recovery action kind: {action.kind!r} is not one of calibrating, recalibrated, "
            "failed, excluded"
        )

    def _index(self, sensor: int) -> int:
        if isinstance(sensor, bool) or not isinstance(sensor, (int, np.integer)):
            raise ConfigurationError(f"sensor: {sensor!r} is not an index")
        if not 0 <= int(sensor) < self.n:
            raise ConfigurationError(f"sensor: {sensor!r} outside 0..{self.n - 1}")
        return int(sensor)

    # -- per sample -------------------------------------------------------------------------

    def step(self, t: float, raw: npt.ArrayLike, present: npt.ArrayLike | None = None) -> Estimate:
        """Process one sample.

        Parameters
        ----------
        t : float
            Sample time, s; must increase strictly (a sample that does not is rejected).
        raw : array_like, shape (n,)
            Raw outputs (raw units).
        present : array_like of bool, shape (n,), optional
            Which sensors delivered a value (default all); bools or the integers 0 and 1.

        Returns
        -------
        Estimate

        Raises
        ------
        ConfigurationError
            Naming the argument: ``t`` not a real number, ``raw`` not real numbers of shape
            (n,), ``present`` not bools of shape (n,). Bad data (NaN, out of range, a time
            that does not advance) never raises: it is flagged in the Estimate.
        """
        tf = _real_time(t)
        r = _real_array("raw", raw)
        if r.shape != (self.n,):
            raise ConfigurationError(f"raw: expected shape ({self.n},), got {r.shape}")
        if present is None:
            pr = np.ones(self.n, dtype=bool)
        else:
            pr = _bool_array("present", present)
            if pr.shape != (self.n,):
                raise ConfigurationError(f"present: expected shape ({self.n},), got {pr.shape}")
        return self._process(tf, r, pr, None)

    def _reject(self, t: float, flags: int, why: str) -> Estimate:
        self._events.append(Event("rejected", -1, t, detail=why))
        return Estimate(
            t=t,
            specific_force=np.full(3, np.nan),
            valid=False,
            status=self._health.names,
            mode=MODE_NAMES[self._mode],
            reconstructed=np.full(self.n, np.nan),
            used=np.zeros(self.n, dtype=bool),
            statistic=math.nan,
            threshold=math.nan,
            evidence=np.zeros(self.n),
            fault_tolerance=0,
            detectable=0,
            bases=0,
            events=self._take_events(),
            flags=flag_names(flags),
            rejected=np.ones(self.n, dtype=bool),
            monitored=not self._hgap,
        )

    def _end_common_mode(self, t: float) -> None:
        """Fresh data after a common-mode event: say how long it lasted; service resumes."""
        self._events.append(
            Event("common-mode", -1, t, detail=f"ended after {self._common_run} samples")
        )
        logger.info("common-mode event ended after %d samples at t=%.6f", self._common_run, t)
        self._common_run = 0

    def _process(
        self, t: float, raw: FloatArray, present: BoolArray | None, given: Verdict | None
    ) -> Estimate:
        """One sample through the data checks, the diagnosis and the recovery."""
        if not self._t_prev < t < math.inf:
            if not math.isfinite(t):
                return self._reject(t, FLAG_TIME_NAN, f"time {t!r} is not finite")
            return self._reject(t, FLAG_TIME_ORDER, f"time {t!r} does not follow {self._t_prev!r}")
        self._t_prev = t
        m = raw * self._inv_kh
        pr, plausible, usable, geo, mc, flags = self._screen(t, raw, m, present)
        self._count += 1
        verdict, a_hat, u, used, p = self._diagnose(t, m, mc, geo, usable, pr, given)
        mode = self._mode if geo is self._hgeo else self._mode_now(geo)
        if mode != self._mode_reported:
            self._report_mode(t, mode)
        gap = self._hgap if geo is self._hgeo else self._gap_of(geo)
        if gap != self._gap_reported:
            self._report_monitoring(t, gap)
        if self.recovery is not None:
            self._recover(t, raw, m, usable, pr, verdict, a_hat, used, p)
        recon = self._reconstruct(raw, used, u)
        rejected = _NO_REJECT[self.n] if plausible is None else pr & ~plausible
        return self._estimate(t, a_hat, recon, used, verdict, rejected, flags, mode, gap)

    def _regular(self, ml: list[float], rl: list[float], present: BoolArray | None) -> bool:
        """Quick test of the usual case: every sensor in service present, plausible (the
        comparison is False for NaN), not repeating; no OFFLINE sensor delivering data."""
        fs = self.full_scale
        prev = self._prev_raw
        if self._all_healthy:
            # sum - sum is 0 only when every value is finite
            total = sum(ml)
            return (
                total - total == 0.0
                and -fs <= min(ml)
                and max(ml) <= fs
                and (present is None or all(present.tolist()))
                and not (self.stuck_after and any(map(float.__eq__, rl, prev)))
            )
        hidx = self._hidx
        pl = None if present is None else present.tolist()
        return (
            (pl is None or all(pl[j] for j in hidx))
            and all(-fs <= ml[j] <= fs for j in hidx)
            and not (self.stuck_after and any(rl[j] == prev[j] for j in hidx))
            and all(
                -fs <= ml[j] <= fs and not (self.stuck_after and rl[j] == prev[j])
                for j in self._watch
            )
            and not (self._offline and pl is not None and any(pl[j] for j in self._offline))
        )

    def _screen(
        self, t: float, raw: FloatArray, m: FloatArray, present: BoolArray | None
    ) -> tuple[BoolArray, BoolArray | None, BoolArray, SubsetGeometry, FloatArray, int]:
        """The data checks of one sample: which values are usable, the set to estimate from.

        Returns ``(present, plausible, usable, geo, mc, flags)``: ``plausible`` (abs(m) within
        full scale) is None on the quick path, where every value is; ``geo`` the set in
        service and usable; ``mc`` the measurements, zero where not used; the sample flags.
        (A tuple, not a record: this runs for every sample.)
        """
        ml = m.tolist()
        rl = raw.tolist()
        prev = self._prev_raw
        regular = self._regular(ml, rl, present)
        self._prev_raw = rl
        if present is None:
            present = np.ones(self.n, dtype=bool)
        if regular and not self._health.dirty:
            if self._all_healthy or all(map(math.isfinite, ml)):
                mc = m
            else:
                mc = np.where(self._health.healthy, m, 0.0)
            return present, None, self._healthy_ro, self._hgeo, mc, 0
        plausible = np.abs(m) <= self.full_scale
        usable = present & plausible
        repeat = present & (raw == np.array(prev)) if self.stuck_after else present & False
        flags = 0
        if not present.all():
            flags |= FLAG_ABSENT
        if (present & ~plausible).any():
            flags |= FLAG_BAD_VALUE
        if (usable & ~repeat).any():
            if self._common_run:
                self._end_common_mode(t)
            self._health.count_data(present, usable, repeat)
            self._health.check_data(t)
        else:
            flags |= FLAG_COMMON_MODE
            usable = self._hold_common_mode(t)
        active = self._health.healthy & usable
        geo = self.geometry.get(int(active @ self._bit))
        return present, plausible, usable, geo, np.where(active, m, 0.0), flags

    def _hold_common_mode(self, t: float) -> BoolArray:
        """No channel delivered a fresh value: a fault common to every channel (the bus, the
        acquisition) is not n sensor faults. Hold: no counter moves, no status changes,
        nothing of this sample is tested or used (returns the empty usable mask)."""
        if not self._common_run:
            began = "began: every channel absent, rejected or repeating"
            self._events.append(Event("common-mode", -1, t, detail=began))
        self._common_run += 1
        self._health.dirty = True
        return np.zeros(self.n, dtype=bool)

    def _diagnose(
        self,
        t: float,
        m: FloatArray,
        mc: FloatArray,
        geo: SubsetGeometry,
        usable: BoolArray,
        present: BoolArray,
        given: Verdict | None,
    ) -> tuple[Verdict | None, FloatArray, FloatArray, BoolArray, FloatArray]:
        """The method's verdict on the set in use, its consequences, the estimate.

        Returns ``(verdict, a_hat, u, used, parity)``: no verdict when ``geo`` does not span
        3-D; ``u = H a_hat``; ``used`` the sensors the estimate came from.
        """
        n = self.n
        if not geo.spans:
            nothing = np.zeros(n, dtype=bool)
            return None, np.full(3, np.nan), np.full(n, np.nan), nothing, np.zeros(0)
        sample = self._sample
        y = geo.stack @ mc
        r = geo.dof
        sample.t = t
        sample.m = mc
        sample.usable = usable
        sample.healthy = self._healthy_ro
        sample.geo = geo
        sample.y = y
        sample.a_hat = a_hat = y[:3]
        sample.u = u = y[3 : 3 + n]
        sample.p = p = y[3 + n : 3 + n + r]
        sample.z = y[3 + n + r :]
        sample.D = sum(x * x for x in p.tolist())
        verdict = self.method.step(sample) if given is None else given
        used = self._healthy_ro if geo is self._hgeo else (self._health.healthy & usable)
        blamed = verdict.isolated
        if blamed or verdict.alarm or self._n_suspect or self._unisolated:
            self._persistence(t, verdict, sample)
            # the blamed sensors stay out of this sample's estimate
            if blamed:
                keep = used.copy()
                keep[list(blamed)] = False
                g2 = self.geometry.get(int(keep @ self._bit))
                if g2.spans:
                    y2 = g2.stack[: 3 + n] @ mc
                    a_hat, u = y2[:3], y2[3 : 3 + n]
                    used = keep
        if self._n_track:
            health = self._health
            suspect, failed = health.status == _SUSPECT_CODE, health.status == _FAILED_CODE
            self._classifier.add(m, u, sample.z, geo, present, suspect, failed)
            if self._count % self.classify_every == 0:
                self._classify_all(t)
        return verdict, a_hat, u, used, p

    def _recover(
        self,
        t: float,
        raw: FloatArray,
        m: FloatArray,
        usable: BoolArray,
        present: BoolArray,
        verdict: Verdict | None,
        a_hat: FloatArray,
        used: BoolArray,
        parity: FloatArray,
    ) -> None:
        """The recovery component's turn: continuous tracking, then its sample and actions."""
        rc = self.recovery
        if rc is None:
            return
        status = self._health.status
        if rc.tracks:
            # continuous calibration: the OK sensors in use; shut while anything is blamed
            gate = verdict is not None and not (
                verdict.alarm or verdict.isolated or self._n_suspect or self._unisolated
            )
            rc.track(t, m, used & (status == _OK_CODE), gate)
        if rc.wants_samples():
            rec = self._record
            rec.t, rec.raw, rec.usable, rec.present = t, raw, usable, present
            rec.m = np.where(usable, m, np.nan)
            rec.healthy, rec.a_hat, rec.used, rec.parity = self._healthy_ro, a_hat, used, parity
            rec.status, rec.fault_types = self._health.status.copy(), tuple(self._health.kinds)
            rec.scale_factors = self._kh.copy()
            for action in rc.observe(rec):
                self.apply(action, t)

    def _reconstruct(self, raw: FloatArray, used: BoolArray, u: FloatArray) -> FloatArray:
        """Every sensor's raw output: its own where used, ``Kh_i h_i . a_hat`` elsewhere."""
        if used is self._healthy_ro and self._all_healthy:
            return raw.copy()
        recon: FloatArray = np.where(used, raw, self._kh * u)
        return recon

    def _estimate(
        self,
        t: float,
        a_hat: FloatArray,
        recon: FloatArray,
        used: BoolArray,
        verdict: Verdict | None,
        rejected: BoolArray,
        flags: int,
        mode: ModuleMode,
        gap: str,
    ) -> Estimate:
        """The sample's `Estimate`, with the events since the last one."""
        n = self.n
        if verdict is None:
            stat, thr, ev = math.nan, math.nan, np.zeros(n)
        else:
            stat, thr = verdict.statistic, verdict.threshold
            ev = verdict.evidence if verdict.evidence is not None else np.zeros(n)
        hg = self._hgeo
        rc = self.recovery
        return Estimate(
            t=t,
            specific_force=a_hat,
            valid=mode <= DEGRADED and not gap,
            status=self._health.names,
            mode=MODE_NAMES[mode],
            reconstructed=recon,
            used=used,
            statistic=stat,
            threshold=thr,
            evidence=ev,
            fault_tolerance=hg.isolable,
            detectable=hg.detectable,
            bases=hg.bases,
            events=self._take_events() if self._events else (),
            flags=flag_names(flags) if flags else (),
            rejected=rejected,
            calibration=None if rc is None else rc.calibration_status(),
            monitored=not gap,
        )

    def _mode_now(self, geo: SubsetGeometry) -> ModuleMode:
        if not geo.spans or not self._hgeo.spans:
            return LOST
        if self._unisolated or self._awaiting:
            return UNISOLATED
        if not self._all_ok:
            return DEGRADED
        return NOMINAL

    # -- persistence ------------------------------------------------------------------------

    def _persistence(self, t: float, verdict: Verdict, s: ParitySample) -> None:
        """The verdict's effect: the module's unisolated alarm, the sensors' statuses."""
        self._module_alarm(t, verdict, s)
        blamed = verdict.isolated
        ready = self._health.blame(blamed, verdict.sizes, verdict.kind, t)
        confirm = np.flatnonzero(ready)
        if confirm.size:
            sizes = dict(zip(blamed, verdict.sizes, strict=False))
            for jj in confirm:
                self._confirm(int(jj), t, sizes, s.geo)

    def _module_alarm(self, t: float, verdict: Verdict, s: ParitySample) -> None:
        """The module-level unisolated episode: an alarm without culprit, and its end."""
        blamed = verdict.isolated
        if verdict.alarm and not blamed:
            self._quiet_run = 0
            self._release_count = 0
            if not self._unisolated:
                self._unisolated = True
                self._mode = self._mode_now(self._hgeo)
                self._events.append(Event("detected", -1, t, detail="culprit unknown"))
        elif self._unisolated:
            self._quiet_run += 1
            # a set that cannot isolate (four sensors, or five with a twin pair) may only
            # have lost sight of the fault: a scale fault vanishes in a coast, an offset
            # near the threshold flickers. Quiet samples end the alarm there only once the
            # evidence bounds every sensor's error below the admissible size
            latched = self._hgeo.isolable < 1 and not self._released(s)
            if blamed or (self._quiet_run >= self.clear_samples and not latched):
                self._unisolated = False
                self._mode = self._mode_now(self._hgeo)
                self._quiet_run = 0
                self._release_count = 0
                self._events.append(Event("cleared", -1, t))

    def _confirm(self, j: int, t: float, sizes: dict[int, float], geo: SubsetGeometry) -> None:
        """Confirm SUSPECT sensor j (blamed often enough) once the method and its type agree."""
        if not self.method.confirmable(j):
            return
        health = self._health
        # an output repeating right now is left to the stuck check (a frozen value under a
        # steady input fits the bias model as well)
        fit = "" if health.repeat[j] else self._classifier.classify(j)
        if health.kinds[j] == SCALE_KIND and self._unattributable(j, geo, fit, t):
            return
        kind = health.kinds[j] or fit or "unknown"
        if kind == SCALE_KIND and fit != SCALE_KIND and geo.isolable < 1:
            # a set that cannot isolate an additive fault (four sensors) cannot tell the
            # method's scale culprit from an offset of any sensor: the type (and any
            # recalibration) waits for the classifier to reject the offset
            kind = "unknown"
        # from here on the residual is m - h . a_hat without the sensor: start afresh
        self._classifier.forget(j)
        health.fail(j, t, kind, sizes.get(j, math.nan))

    def _unattributable(self, j: int, geo: SubsetGeometry, fit: str, t: float) -> bool:
        """Hold the confirmation of a "scale" culprit whose offset a twin may have?

        On a set with two parity dimensions or more that cannot isolate every additive
        fault, a sensor whose parity column is parallel to another's (seed-6 without z: S2
        and S3) shows an offset of its twin exactly as its own. A scale test that names it
        may be misled by the twin's offset (issue 10.2: S2 named for S3's offset under a
        burn), so it is confirmed only once its own residual is classified "scale"; until
        then the module is UNISOLATED. Classified anything else, the blame is withdrawn (the
        sensor back to OK, the episode not counted as intermittent) and the alarm stays
        unisolated. One parity dimension (four sensors) keeps its own rule (the type waits
        for the classifier after confirmation).
        """
        if geo.dof < 2 or geo.isolable >= 1 or not self._twins_of(geo)[j] or fit == SCALE_KIND:
            if j in self._awaiting:
                self._awaiting.discard(j)
                self._mode = self._mode_now(self._hgeo)
            return False
        if not fit:
            if j not in self._awaiting:
                self._awaiting.add(j)
                self._mode = self._mode_now(self._hgeo)
            return True
        # an offset (or worse) seen along a parity line shared with a twin: not attributable
        self._health.withdraw(j, t, f"{fit}-like residual shared with a twin")
        self.method.reset()
        if not self._unisolated:
            self._unisolated = True
            self._events.append(Event("detected", -1, t, detail="culprit unknown"))
        self._quiet_run = 0
        self._release_count = 0
        self._mode = self._mode_now(self._hgeo)
        return True

    def _released(self, s: ParitySample) -> bool:
        """Does the evidence since the last alarm exclude an admissible fault on every sensor?

        Sums over the quiet samples since the last alarm of the set in use: per sensor j, the
        scale estimate ``e_j = sum(u_j z_j / sigma_j) / B_j`` with ``B_j = sum(u_j^2 w_jj /
        sigma_j^2)`` and standard error ``1 / sqrt(B_j)``, and the offset estimate
        ``b_j = sigma_j sum(z_j) / (N w_jj)`` with standard error ``sigma_j / sqrt(N w_jj)``.
        Released when, for every covered sensor, both bounds (estimate + ``z_window``
        standard errors) lie below the admissible errors (e1, eps_adm): an axis never excited
        since the alarm keeps the alarm (its scale error is not measured).
        """
        geo = s.geo
        acc = self._release
        if geo.mask != self._release_mask or self._release_count == 0:
            acc[:] = 0.0
            self._release_count = 0
            self._release_mask = geo.mask
        sig = self.noise_sigma
        u, z = s.u, s.z
        acc[0] += u * z / sig
        acc[1] += u * u * geo.w / (sig * sig)
        acc[2] += z
        self._release_count += 1
        count = self._release_count
        covered = geo.inv_w > 0.0
        th = self.thresholds
        zq = th.z_window
        with np.errstate(divide="ignore", invalid="ignore"):
            b_scale = acc[1]
            scale_bound = (np.abs(acc[0]) + zq * np.sqrt(b_scale)) / b_scale
            offset_bound = sig * (
                np.abs(acc[2]) * geo.inv_w / count + zq * np.sqrt(geo.inv_w / count)
            )
        ok = (
            (b_scale > 0.0)
            & (scale_bound < th.admissible_scale_error)
            & (offset_bound < th.admissible_error)
        )
        return bool(ok[covered].all())

    # -- fault classification ---------------------------------------------------------------

    def _classify_all(self, t: float) -> None:
        """Re-classify every FAILED sensor whose type more evidence may still change."""
        health = self._health
        for jj in np.flatnonzero(health.status == FAILED):
            j = int(jj)
            if health.kinds[j] not in RECLASSIFIABLE:
                continue
            kind = self._classifier.classify(j)
            if kind == "noisy" and health.intermittent[j]:
                kind = "intermittent"
            if kind and kind != health.kinds[j]:
                health.reclassify(j, t, kind)

    # -- batch ------------------------------------------------------------------------------

    def run(
        self, t: npt.ArrayLike, raw: npt.ArrayLike, present: npt.ArrayLike | None = None
    ) -> RunResult:
        """Process N samples; the same results as N calls of `step`, in columns.

        Parameters
        ----------
        t : array_like, shape (N,)
        raw : array_like, shape (N, n)
        present : array_like of bool, shape (N, n), optional

        Returns
        -------
        RunResult
            Columns of every Estimate field and the list of all events. Quiet stretches (no
            sensor SUSPECT, no alarm, no recovery component asking for samples) are processed
            in vectorised blocks.
        """
        tt = _real_array("t", t)
        rr = _real_array("raw", raw)
        if tt.ndim != 1:
            raise ConfigurationError(f"t: expected shape (N,), got {tt.shape}")
        count = tt.shape[0]
        if rr.shape != (count, self.n):
            raise ConfigurationError(f"raw: expected shape ({count}, {self.n}), got {rr.shape}")
        if present is None:
            pp = np.ones((count, self.n), dtype=bool)
        else:
            pp = _bool_array("present", present)
            if pp.shape != (count, self.n):
                raise ConfigurationError(
                    f"present: expected shape ({count}, {self.n}), got {pp.shape}"
                )
        res = RunResult(count, self.n)
        i = 0
        while i < count:
            if self._fast_possible():
                k = self._fast_block(res, tt, rr, pp, i)
                if k > 0:
                    i += k
                    continue
            est = self._process(float(tt[i]), rr[i], pp[i], None)
            self._store(res, i, est)
            i += 1
        return res

    def _fast_possible(self) -> bool:
        return not (
            self._health.dirty
            or self._unisolated
            or self._n_suspect
            or (self.recovery is not None and self.recovery.wants_samples())
            or not self._hgeo.spans
        )

    def _store(self, res: RunResult, i: int, est: Estimate) -> None:
        res.t[i] = est.t
        res.specific_force[i] = est.specific_force
        res.valid[i] = est.valid
        res.status[i] = [STATUS_NAMES.index(s) for s in est.status]
        res.mode[i] = MODE_NAMES.index(est.mode)
        res.reconstructed[i] = est.reconstructed
        res.used[i] = est.used
        res.statistic[i] = est.statistic
        res.threshold[i] = est.threshold
        res.evidence[i] = est.evidence
        res.fault_tolerance[i] = est.fault_tolerance
        res.detectable[i] = est.detectable
        res.bases[i] = est.bases
        res.flags[i] = sum(1 << k for k, name in enumerate(FLAG_NAMES) if name in est.flags)
        res.rejected[i] = est.rejected
        res.monitored[i] = est.monitored
        res.events.extend(est.events)

    def _fast_block(
        self, res: RunResult, tt: FloatArray, rr: FloatArray, pp: BoolArray, i: int
    ) -> int:
        """Process the regular, quiet samples from i on in one vectorised block.

        Returns how many samples were processed (0: sample i needs the per-sample path).
        """
        end = min(tt.shape[0], i + self.block_size)
        classify = self._n_track > 0
        if classify:
            # stop at the next classification so that run() classifies where step() would
            end = min(end, i + (self.classify_every - self._count % self.classify_every))
        tb, rb, pb = tt[i:end], rr[i:end], pp[i:end]
        mb = rb * self._inv_kh
        healthy = self._health.healthy
        hcols = np.flatnonzero(healthy)
        mh = mb[:, hcols]
        b = self._quiet_length(tb, rb, pb, mh, hcols)
        if b == 0:
            return 0
        geo = self.geometry.get(self._healthy_mask)
        y = mh[:b] @ geo.stack[:, hcols].T
        sl = slice(i, i + b)
        block = Block.from_stack(
            tb[:b],
            np.where(healthy, mb[:b], 0.0),
            healthy,
            geo,
            y,
            statistic=res.statistic[sl],
            threshold=res.threshold[sl],
        )
        q, verdict = self.method.scan(block)
        res.evidence[i : i + q] = block.evidence[:q]
        if q > 0:
            self._store_block(res, i, q, block, (rb, mb, pb), hcols, classify)
        if verdict is None:
            return q
        est = self._process(float(tb[q]), rb[q], pb[q], verdict)
        self._store(res, i + q, est)
        return q + 1

    def _quiet_length(
        self, tb: FloatArray, rb: FloatArray, pb: BoolArray, mh: FloatArray, hcols: IntArray
    ) -> int:
        """How many samples from the block's start are regular (0 when the first is not).

        Regular: time increasing and finite; every sensor in service present, plausible and
        not repeating its previous output; no OFFLINE sensor delivering data.
        """
        prev_t = np.concatenate(([self._t_prev], tb[:-1]))
        bad = ~(tb > prev_t) | ~np.isfinite(tb)
        bad |= ~(pb[:, hcols] & (np.abs(mh) <= self.full_scale)).all(axis=1)
        if self.stuck_after:
            prev_r = np.vstack([np.array(self._prev_raw)[None, :], rb[:-1]])
            bad |= (rb[:, hcols] == prev_r[:, hcols]).any(axis=1)
        offline = np.flatnonzero(self._health.status == OFFLINE)
        if offline.size:
            bad |= pb[:, offline].any(axis=1)
        stop = np.flatnonzero(bad)
        return int(stop[0]) if stop.size else tb.shape[0]

    def _store_block(
        self,
        res: RunResult,
        i: int,
        q: int,
        block: Block,
        data: tuple[FloatArray, FloatArray, BoolArray],
        hcols: IntArray,
        classify: bool,
    ) -> None:
        """The first q samples of a quiet block into ``res``, as `step` would report them.

        ``data``: the block's raw outputs, measurements and presence; ``classify``: the
        classifier tracks sensors (FAILED ones outside the set: their sums grow).
        """
        tb = block.t
        rb, mb, pb = data
        # changes made after the last sample's report (a recovery action, an operator call):
        # step() reports their events and the new mode with the next sample, the first of
        # this block
        res.events.extend(self._take_events())
        self._report_mode(float(tb[0]), self._mode)
        self._report_monitoring(float(tb[0]), self._hgap)
        res.events.extend(self._take_events())
        qs = slice(i, i + q)
        geo = block.geo
        healthy = self._health.healthy
        res.t[qs] = tb[:q]
        res.specific_force[qs] = block.a_hat[:q]
        res.valid[qs] = self._mode <= DEGRADED and not self._hgap
        res.monitored[qs] = not self._hgap
        res.status[qs] = self._health.status
        res.mode[qs] = self._mode
        recon = block.u[:q] * self._kh
        recon[:, hcols] = rb[:q, hcols]
        res.reconstructed[qs] = recon
        res.used[qs] = healthy
        res.fault_tolerance[qs] = geo.isolable
        res.detectable[qs] = geo.detectable
        res.bases[qs] = geo.bases
        if classify:
            failed = self._health.status == FAILED
            self._classifier.add_block(mb[:q], block.u[:q], geo, pb[:q], failed)
        if self.recovery is not None and self.recovery.tracks:
            self.recovery.track_block(tb[:q], mb[:q], healthy & (self._health.status == OK))
            res.events.extend(self._take_events())
        self._t_prev = float(tb[q - 1])
        self._prev_raw = rb[q - 1].tolist()
        self._count += q
        if classify and self._count % self.classify_every == 0:
            self._classify_block_end(res, i + q - 1, float(tb[q - 1]))

    def _classify_block_end(self, res: RunResult, k: int, t_last: float) -> None:
        """step() classifies before it reports a sample: do the same for a block's last one."""
        self._classify_all(t_last)
        self._report_mode(t_last, self._mode)
        self._report_monitoring(t_last, self._hgap)
        res.status[k] = self._health.status
        res.mode[k] = self._mode
        res.valid[k] = self._mode <= DEGRADED and not self._hgap
        res.monitored[k] = not self._hgap
        res.events.extend(self._take_events())

    def __repr__(self) -> str:
        return (
            f"Pipeline(array={self.array.name!r}, method={self.method_name!r}, "
            f"mode={self.mode}, status={list(self._health.names)})"
        )


def _configure(
    config: PipelineConfig | None,
    rate_hz: float | None,
    method: str | None,
    options: PipelineOptions,
) -> PipelineConfig:
    """The Pipeline's config: ``config`` (default ``PipelineConfig()``) with the keywords."""
    if config is not None and not isinstance(config, PipelineConfig):
        raise ConfigurationError(f"config: {config!r} is not a fdir.pipeline_config.PipelineConfig")
    changes: dict[str, Any] = dict(options)
    unknown = sorted(set(changes) - _OPTION_NAMES)
    if unknown:
        raise TypeError(f"Pipeline: unexpected keyword argument {unknown[0]!r}")
    if rate_hz is not None:
        changes["rate_hz"] = rate_hz
    if method is not None:
        changes["method"] = method
    if config is None:
        return PipelineConfig(**changes)
    return config.replace(**changes) if changes else config


#: The keyword arguments of `Pipeline` that are fields of `PipelineConfig`.
_OPTION_NAMES = frozenset(PipelineOptions.__annotations__)
