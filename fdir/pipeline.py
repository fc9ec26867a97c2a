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
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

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
from fdir.methods import DEFAULT_METHOD, method_class
from fdir.methods.base import Block, DiagnosisMethod, MethodContext, ParitySample, Verdict
from fdir.reconstruction import COVER_TOLERANCE, GeometryTable, SubsetGeometry
from fdir.recovery import Recovery, RecoveryAction, SelfCalResult, StepRecord
from fdir.thresholds import ThresholdSet

logger = logging.getLogger(__name__)

BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

#: Standard gravity (full-scale default is quoted in g).
_G = 9.80665

#: Fault types of a FAILED sensor that more evidence may still change.
_RECLASSIFIABLE = ("unknown", SCALE_KIND, "bias", "sign")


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


def _scale_value(label: str, value: object) -> float:
    """A scale factor given by a caller: a real number, finite and > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ConfigurationError(f"scale_factor: sensor {label!r} value {value!r} is not a number")
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigurationError(
            f"scale_factor: sensor {label!r} value {value!r} must be finite and > 0"
        )
    return v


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


def _positive_int(name: str, value: object, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigurationError(f"{name}: {value!r} must be an integer >= {minimum}")
    return int(value)


def _positive_float(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ConfigurationError(f"{name}: {value!r} is not a number")
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigurationError(f"{name}: {value!r} must be finite and > 0")
    return v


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
    rate_hz : float
        Sample rate (default 200).
    method : str
        Diagnosis method (`fdir.methods`): "combined" (default), "glt", "sequential",
        "relations", or a registered peer method.
    method_options : mapping, optional
        Options of the method.
    false_alarm_budget : float
        False alarms per hour the per-sample tests may spend (default 0.01).
    admissible_error : float
        Admissible additive error of one sensor, m/s^2 (the document's eps_adm; 0.01).
    admissible_scale_error : float
        Relative scale-factor error at which a sensor has failed (1e-3).
    healthy_scale_error : float
        Largest scale-factor error of a healthy sensor (3e-4: 3 x 50 ppm instability plus
        100 ppm/h drift over an hour, rounded up).
    window_s : float
        Window of the sequential statistics, s (20).
    confirm_samples, clear_samples : int
        Persistence (5 blamed samples to confirm, 40 clean ones to clear).
    offline_after, online_after, dead_after, stuck_after : int
        Samples (20, 20, 20, 50; ``stuck_after=0`` disables the repeat check).
    full_scale : float
        Largest plausible |m|, m/s^2 (50 g); beyond it a value is rejected.
    intermittent_limit : int
        SUSPECT episodes within ``intermittent_window_s`` that fail a sensor (5 in 60 s).
    noisy_ratio : float
        Residual scatter, in units of its expected variance, that classifies "noisy" (4).
    classify_every : int
        Samples between re-classifications of FAILED sensors (200).
    exclude_other_faults : bool
        Move FAILED sensors with a non-scale fault type on to EXCLUDED (default True).
    recovery : Recovery, optional
        Self-calibration component.
    block_size : int
        Samples per vectorised block in `run` (4096).
    """

    def __init__(
        self,
        array: SensorArray,
        scale_factors: npt.ArrayLike | None = None,
        noise_sigma: float | npt.ArrayLike = 2e-3,
        rate_hz: float = 200.0,
        method: str = DEFAULT_METHOD,
        *,
        method_options: Mapping[str, Any] | None = None,
        false_alarm_budget: float = 0.01,
        admissible_error: float = 0.01,
        admissible_scale_error: float = 1e-3,
        healthy_scale_error: float = 3e-4,
        window_s: float = 20.0,
        confirm_samples: int = 5,
        clear_samples: int = 40,
        offline_after: int = 20,
        online_after: int = 20,
        dead_after: int = 20,
        stuck_after: int = 50,
        full_scale: float = 50.0 * _G,
        intermittent_limit: int = 5,
        intermittent_window_s: float = 60.0,
        noisy_ratio: float = 4.0,
        classify_every: int = 200,
        exclude_other_faults: bool = True,
        recovery: Recovery | None = None,
        block_size: int = 4096,
    ) -> None:
        if not isinstance(array, SensorArray):
            raise ConfigurationError(f"array: expected a SensorArray, got {type(array).__name__}")
        n = array.n
        self.array = array
        self.n = n
        kh = array.scale_factors if scale_factors is None else scale_factors
        self._kh: FloatArray = self._check_scale_factors(kh)
        self._inv_kh: FloatArray = 1.0 / self._kh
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
                    f"noise_sigma: sensor {array.labels[i]!r} value {float(s)!r} "
                    "must be finite and > 0"
                )
        self.noise_sigma: FloatArray = sig
        self.rate_hz = _positive_float("rate_hz", rate_hz)
        if self.rate_hz > 100_000.0:
            raise ConfigurationError(f"rate_hz: {rate_hz!r} above the limit 100000 Hz")
        self.confirm_samples = _positive_int("confirm_samples", confirm_samples)
        self.clear_samples = _positive_int("clear_samples", clear_samples)
        self.offline_after = _positive_int("offline_after", offline_after)
        self.online_after = _positive_int("online_after", online_after)
        self.dead_after = _positive_int("dead_after", dead_after)
        self.stuck_after = _positive_int("stuck_after", stuck_after, minimum=0)
        self.full_scale = _positive_float("full_scale", full_scale)
        self.intermittent_limit = _positive_int("intermittent_limit", intermittent_limit)
        self.intermittent_window_s = _positive_float("intermittent_window_s", intermittent_window_s)
        self.noisy_ratio = _positive_float("noisy_ratio", noisy_ratio)
        self.classify_every = _positive_int("classify_every", classify_every)
        self.block_size = _positive_int("block_size", block_size, minimum=16)
        if not isinstance(exclude_other_faults, bool):
            raise ConfigurationError(
                f"exclude_other_faults: {exclude_other_faults!r} is not a bool"
            )
        self.exclude_other_faults = exclude_other_faults
        if recovery is not None and not isinstance(recovery, Recovery):
            raise ConfigurationError(f"recovery: {recovery!r} is not a fdir.pipeline.Recovery")
        if not isinstance(method, str):
            raise ConfigurationError(f"method: {method!r} is not a method name")

        self.geometry = GeometryTable.shared(array, sig)
        full = self.geometry.get(self.geometry.full_mask)
        min_w = float(full.w[full.w > 0].min()) if full.dof > 0 else 1.0
        self.thresholds = ThresholdSet.build(
            max_dof=n - 3,
            rate_hz=self.rate_hz,
            false_alarm_budget=false_alarm_budget,
            admissible_error=admissible_error,
            admissible_scale_error=admissible_scale_error,
            healthy_scale_error=healthy_scale_error,
            window_s=window_s,
            noise_sigma=float(sig.min()),
            min_w=min_w,
        )
        self.context = MethodContext(array, sig, self.rate_hz, self.geometry, self.thresholds)
        self.method_name = method
        self.method: DiagnosisMethod = method_class(method)(self.context, method_options)

        self._bit: IntArray = np.array([1 << i for i in range(n)], dtype=np.int64)
        self._h = np.ascontiguousarray(array.H)
        self.recovery = recovery
        self._record = StepRecord(self._h, sig)
        # per sensor set (bit mask): why it does not monitor its estimate ("" when it does),
        # and which sensors have a parallel parity column
        self._gaps: dict[int, str] = {}
        self._twins: dict[int, BoolArray] = {}
        self.reset()
        if recovery is not None:
            recovery.attach(self)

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

    # -- state ------------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the start: every sensor OK, no evidence, no time seen.

        The recovery component forgets its windows and fits as well; the believed scale
        factors stay as they are (a recalibration is not undone).
        """
        n = self.n
        self._status = np.zeros(n, dtype=np.int8)
        self._status_names: tuple[str, ...] = ("OK",) * n
        self._kinds: list[str] = [""] * n
        self._healthy = np.ones(n, dtype=bool)
        self._healthy_mask = self.geometry.full_mask
        self._absent = np.zeros(n, dtype=np.int64)
        self._bad = np.zeros(n, dtype=np.int64)
        self._repeat = np.zeros(n, dtype=np.int64)
        self._online = np.zeros(n, dtype=np.int64)
        self._dirty = False
        self._hits = np.zeros(n, dtype=np.int64)
        self._misses = np.zeros(n, dtype=np.int64)
        self._episodes: list[deque[float]] = [deque() for _ in range(n)]
        self._intermittent = [False] * n
        # classifier sums per sensor, normalised residual r and axis reading u:
        # rows: count, sum r, sum u, sum u^2, sum r u, sum r^2, sum var(noise of u)
        self._acc = np.zeros((7, n))
        self._prev_raw: list[float] = [math.nan] * n
        self._t_prev = -math.inf
        self._count = 0
        self._mode = NOMINAL
        self._mode_reported = NOMINAL
        self._unisolated = False
        self._quiet_run = 0
        # evidence since the last unisolated alarm on a set that cannot isolate, per sensor:
        # sum u z / sigma, sum u^2 w / sigma^2 (scale), sum z (offset); and its sample count
        self._release: FloatArray = np.zeros((3, n))
        self._release_count = 0
        self._release_mask = -1
        # SUSPECT sensors named "scale" whose offset a twin may have: not confirmed (and the
        # module UNISOLATED) until their own residual is classified
        self._awaiting: set[int] = set()
        self._gap_reported = ""
        # samples in a row in which no channel delivered a fresh value (common-mode event)
        self._common_run = 0
        self._sample = ParitySample(n, self.geometry.get(self._healthy_mask))
        self._events: list[Event] = []
        self._refresh()
        self.method.reset()
        recovery = getattr(self, "recovery", None)
        if recovery is not None and getattr(recovery, "pipeline", None) is self:
            recovery.reset()

    def _refresh(self) -> None:
        """Recompute the cached views of the status (after any change of it)."""
        st = self._status
        self._healthy_mask = int(self._healthy @ self._bit)
        self._hgeo = self.geometry.get(self._healthy_mask)
        ro = self._healthy.copy()
        ro.setflags(write=False)
        self._healthy_ro = ro
        self._hidx = [int(j) for j in np.flatnonzero(self._healthy)]
        self._all_healthy = len(self._hidx) == self.n
        self._all_ok = bool((st == OK).all())
        self._n_suspect = int((st == SUSPECT).sum())
        self._n_track = int(((st == SUSPECT) | (st == FAILED)).sum())
        self._offline = [int(j) for j in np.flatnonzero(st == OFFLINE)]
        # FAILED sensors whose fault type the data checks may still name (stuck, dead)
        self._watch = [
            int(j) for j in np.flatnonzero(st == FAILED) if self._kinds[j] in _RECLASSIFIABLE
        ]
        self._hgap = self._gap_of(self._hgeo)
        self._mode = self._mode_now(self._hgeo)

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
        return self._status_names

    @property
    def mode(self) -> str:
        """The module mode."""
        return MODE_NAMES[self._mode]

    @property
    def fault_types(self) -> tuple[str, ...]:
        """Fault type of each sensor ("" when none): "scale", "bias", "stuck", "dead",
        "noisy", "intermittent" or "unknown"."""
        return tuple(self._kinds)

    @property
    def healthy(self) -> BoolArray:
        """Sensors in service (OK or SUSPECT), shape (n,) (a copy)."""
        return self._healthy.copy()

    # -- operator and recovery actions ------------------------------------------------------

    def exclude(self, sensor: int, t: float = math.nan, detail: str = "operator") -> Event:
        """Take a sensor out of service (-> EXCLUDED)."""
        j = self._index(sensor)
        return self._set_status(j, EXCLUDED, "excluded", t, detail=detail)

    def include(self, sensor: int, t: float = math.nan, detail: str = "operator") -> Event:
        """Return a sensor to service (-> OK), clearing its fault type."""
        j = self._index(sensor)
        self._kinds[j] = ""
        return self._set_status(j, OK, "included", t, detail=detail)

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
        self._kinds[j] = ""
        return self._set_status(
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
        if int(self._status[j]) in (EXCLUDED, OFFLINE):
            # out of service for another reason (excluded since, or no data): it stays so,
            # with the device's factor believed from now on
            event = Event(
                "restored", j, float(t), fault=self._kinds[j], old=old, new=v, detail=detail
            )
            self._events.append(event)
            return event
        self._kinds[j] = SCALE_KIND
        self._intermittent[j] = False
        # the classifier's sums were taken with the old belief: start afresh
        self._acc[:, j] = 0.0
        if self.recovery is not None:
            self.recovery.scale_factor_restored(j, v)
        return self._set_status(j, FAILED, "restored", t, old=old, new=v, detail=detail)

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
        st = int(self._status[j])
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
            return self._set_status(j, CALIBRATING, "calibrating", t, detail=action.detail)
        if action.kind == "failed":
            if st != CALIBRATING:
                raise ConfigurationError(
                    f"recovery: sensor {j} is {STATUS_NAMES[st]}, not CALIBRATING"
                )
            return self._set_status(
                j, FAILED, "confirmed", t, detail=action.detail or "calibration abandoned"
            )
        if action.kind == "excluded":
            return self._set_status(j, EXCLUDED, "excluded", t, detail=action.detail)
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

    def _set_status(
        self,
        j: int,
        code: int,
        kind: str,
        t: float,
        *,
        size: float = math.nan,
        old: float = math.nan,
        new: float = math.nan,
        confidence: float = math.nan,
        detail: str = "",
    ) -> Event:
        """Move sensor j to status ``code`` and record the event ``kind``."""
        self._status[j] = code
        names = list(self._status_names)
        names[j] = STATUS_NAMES[code]
        self._status_names = tuple(names)
        in_service = code in (OK, SUSPECT)
        if in_service != bool(self._healthy[j]):
            self._healthy[j] = in_service
            self.method.reset()
            self._hits[:] = 0
            self._misses[:] = 0
        if code != SUSPECT:
            self._hits[j] = 0
            self._misses[j] = 0
            self._awaiting.discard(j)
        if code in (OK, SUSPECT) and kind != "isolated":
            self._acc[:, j] = 0.0
        event = Event(
            kind,
            j,
            float(t),
            fault=self._kinds[j],
            size=size,
            old=old,
            new=new,
            confidence=confidence,
            detail=detail,
        )
        self._events.append(event)
        self._refresh()
        logger.debug("sensor %d: %s at t=%.6f (%s)", j, kind, t, STATUS_NAMES[code])
        return event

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

    def _reject(self, t: float, raw: FloatArray, flags: int, why: str) -> Estimate:
        event = Event("rejected", -1, t, detail=why)
        self._events.append(event)
        events = tuple(self._events)
        self._events = []
        nan3 = np.full(3, np.nan)
        return Estimate(
            t=t,
            specific_force=nan3,
            valid=False,
            status=self._status_names,
            mode=MODE_NAMES[self._mode],
            reconstructed=np.full(self.n, np.nan),
            used=np.zeros(self.n, dtype=bool),
            statistic=math.nan,
            threshold=math.nan,
            evidence=np.zeros(self.n),
            fault_tolerance=0,
            detectable=0,
            bases=0,
            events=events,
            flags=flag_names(flags),
            rejected=np.ones(self.n, dtype=bool),
            monitored=not self._hgap,
        )

    def _data_checks(
        self, t: float, raw: FloatArray, present: BoolArray, usable: BoolArray, repeat: BoolArray
    ) -> None:
        """Counters of absent, rejected and repeated values; the status changes they cause."""
        n = self.n
        self._absent = np.where(present, 0, self._absent + 1)
        self._bad = np.where(present & ~usable, self._bad + 1, 0)
        self._repeat = np.where(repeat, self._repeat + 1, 0)
        offline = self._status == OFFLINE
        self._online = np.where(offline & present, self._online + 1, 0)
        self._dirty = bool(
            self._absent.any() or self._bad.any() or self._repeat.any() or self._online.any()
        )
        for j in range(n):
            st = int(self._status[j])
            if st in (OK, SUSPECT):
                if self._absent[j] >= self.offline_after:
                    self._set_status(j, OFFLINE, "offline", t)
                elif self._bad[j] >= self.dead_after:
                    self._fail(j, t, "dead", detail=f"{self._bad[j]} rejected values")
                elif self.stuck_after and self._repeat[j] >= self.stuck_after:
                    self._fail(j, t, "stuck", detail=f"{self._repeat[j]} identical outputs")
            elif st == OFFLINE and self._online[j] >= self.online_after:
                self._set_status(j, OK, "online", t)
            elif st == FAILED and self._kinds[j] in _RECLASSIFIABLE:
                # a gross fault is often confirmed by the test before the data checks have
                # counted enough repeats or rejected values; they still name its type
                if self._bad[j] >= self.dead_after:
                    self._reclassify(j, t, "dead", f"{self._bad[j]} rejected values")
                elif self.stuck_after and self._repeat[j] >= self.stuck_after:
                    self._reclassify(j, t, "stuck", f"{self._repeat[j]} identical outputs")

    def _end_common_mode(self, t: float) -> None:
        """Fresh data after a common-mode event: say how long it lasted; service resumes."""
        self._events.append(
            Event("common-mode", -1, t, detail=f"ended after {self._common_run} samples")
        )
        logger.info("common-mode event ended after %d samples at t=%.6f", self._common_run, t)
        self._common_run = 0

    def _fail(self, j: int, t: float, kind: str, size: float = math.nan, detail: str = "") -> None:
        """Confirm sensor j as failed with fault type ``kind`` (and exclude it if need be)."""
        self._kinds[j] = kind
        self._set_status(j, FAILED, "confirmed", t, size=size, detail=detail)
        if self.exclude_other_faults and kind not in (SCALE_KIND, "unknown"):
            self._set_status(j, EXCLUDED, "excluded", t, detail=f"{kind} fault")

    def _process(
        self, t: float, raw: FloatArray, present: BoolArray | None, given: Verdict | None
    ) -> Estimate:
        n = self.n
        if not self._t_prev < t < math.inf:
            if not math.isfinite(t):
                return self._reject(t, raw, FLAG_TIME_NAN, f"time {t!r} is not finite")
            return self._reject(
                t, raw, FLAG_TIME_ORDER, f"time {t!r} does not follow {self._t_prev!r}"
            )
        self._t_prev = t
        m = raw * self._inv_kh
        ml = m.tolist()
        rl = raw.tolist()
        fs = self.full_scale
        prev = self._prev_raw
        self._prev_raw = rl
        flags = 0
        # quick test of the usual case: every sensor in service present, plausible (the
        # comparison is False for NaN), not repeating; nothing pending in the counters
        if self._all_healthy:
            # sum - sum is 0 only when every value is finite
            total = sum(ml)
            regular = (
                total - total == 0.0
                and -fs <= min(ml)
                and max(ml) <= fs
                and (present is None or all(present.tolist()))
                and not (self.stuck_after and any(map(float.__eq__, rl, prev)))
            )
        else:
            hidx = self._hidx
            pl = None if present is None else present.tolist()
            regular = (
                (pl is None or all(pl[j] for j in hidx))
                and all(-fs <= ml[j] <= fs for j in hidx)
                and not (self.stuck_after and any(rl[j] == prev[j] for j in hidx))
                and all(
                    -fs <= ml[j] <= fs and not (self.stuck_after and rl[j] == prev[j])
                    for j in self._watch
                )
                and not (self._offline and pl is not None and any(pl[j] for j in self._offline))
            )
        if regular and not self._dirty:
            if present is None:
                present = np.ones(n, dtype=bool)
            plausible = None
            usable = self._healthy_ro
            geo = self._hgeo
            if self._all_healthy or all(map(math.isfinite, ml)):
                mc = m
            else:
                mc = np.where(self._healthy, m, 0.0)
        else:
            if present is None:
                present = np.ones(n, dtype=bool)
            plausible = np.abs(m) <= fs
            usable = present & plausible
            repeat = present & (raw == np.array(prev)) if self.stuck_after else present & False
            if not present.all():
                flags |= FLAG_ABSENT
            if (present & ~plausible).any():
                flags |= FLAG_BAD_VALUE
            if (usable & ~repeat).any():
                if self._common_run:
                    self._end_common_mode(t)
                self._data_checks(t, raw, present, usable, repeat)
            else:
                # no channel delivered a fresh value: a fault common to every channel (the
                # bus, the acquisition) is not n sensor faults. Hold: no counter moves, no
                # status changes, nothing of this sample is tested or used.
                flags |= FLAG_COMMON_MODE
                if not self._common_run:
                    self._events.append(
                        Event(
                            "common-mode",
                            -1,
                            t,
                            detail="began: every channel absent, rejected or repeating",
                        )
                    )
                self._common_run += 1
                self._dirty = True
                usable = np.zeros(n, dtype=bool)
            active = self._healthy & usable
            geo = self.geometry.get(int(active @ self._bit))
            mc = np.where(active, m, 0.0)
        self._count += 1
        sample = self._sample
        if not geo.spans:
            verdict: Verdict | None = None
            a_hat = np.full(3, np.nan)
            u = np.full(n, np.nan)
            used: BoolArray = np.zeros(n, dtype=bool)
            p = np.zeros(0)
        else:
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
            used = self._healthy_ro if geo is self._hgeo else (self._healthy & usable)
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
                self._accumulate(m, u, sample.z, geo, present)
                if self._count % self.classify_every == 0:
                    self._classify_all(t, geo)
        mode = self._mode if geo is self._hgeo else self._mode_now(geo)
        if mode != self._mode_reported:
            self._mode_reported = mode
            self._events.append(Event("mode", -1, t, detail=MODE_NAMES[mode]))
        gap = self._hgap if geo is self._hgeo else self._gap_of(geo)
        if gap != self._gap_reported:
            self._report_monitoring(t, gap)
        rc = self.recovery
        if rc is not None and rc.tracks:
            # continuous calibration: the OK sensors in use; shut while anything is blamed
            gate = verdict is not None and not (
                verdict.alarm or verdict.isolated or self._n_suspect or self._unisolated
            )
            rc.track(t, m, used & (self._status == OK), gate)
        if self.recovery is not None and self.recovery.wants_samples():
            rec = self._record
            rec.t, rec.raw, rec.usable, rec.present = t, raw, usable, present
            rec.m = np.where(usable, m, np.nan)
            rec.healthy, rec.a_hat, rec.used, rec.parity = self._healthy_ro, a_hat, used, p
            rec.status, rec.fault_types = self._status.copy(), tuple(self._kinds)
            rec.scale_factors = self._kh.copy()
            for action in self.recovery.observe(rec):
                self.apply(action, t)
        if used is self._healthy_ro and self._all_healthy:
            recon = raw.copy()
        else:
            recon = np.where(used, raw, self._kh * u)
        if self._events:
            events = tuple(self._events)
            self._events = []
        else:
            events = ()
        if verdict is None:
            stat, thr, ev = math.nan, math.nan, np.zeros(n)
        else:
            stat, thr = verdict.statistic, verdict.threshold
            ev = verdict.evidence if verdict.evidence is not None else np.zeros(n)
        hg = self._hgeo
        return Estimate(
            t,
            a_hat,
            mode <= DEGRADED and not gap,
            self._status_names,
            MODE_NAMES[mode],
            recon,
            used,
            stat,
            thr,
            ev,
            hg.isolable,
            hg.detectable,
            hg.bases,
            events,
            flag_names(flags) if flags else (),
            _NO_REJECT[n] if plausible is None else present & ~plausible,
            None if rc is None else rc.calibration_status(),
            not gap,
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
        blamed = verdict.isolated
        # module-level unisolated episode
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
        for k, j in enumerate(blamed):
            st = int(self._status[j])
            size = verdict.sizes[k] if k < len(verdict.sizes) else math.nan
            if st == OK:
                if verdict.kind:
                    self._kinds[j] = verdict.kind
                self._set_status(j, SUSPECT, "isolated", t, size=size)
                self._acc[:, j] = 0.0
                self._hits[j] = 1
                self._misses[j] = 0
                ep = self._episodes[j]
                ep.append(t)
                while ep and ep[0] < t - self.intermittent_window_s:
                    ep.popleft()
                if len(ep) >= self.intermittent_limit:
                    # repeated short episodes: spikes, or a fault growing through the
                    # per-sample threshold; out of service now, the classifier tells which
                    ep.clear()
                    self._intermittent[j] = True
                    self._acc[:, j] = 0.0
                    self._fail(
                        j,
                        t,
                        self._kinds[j] or "unknown",
                        size,
                        f"intermittent: {self.intermittent_limit} episodes in "
                        f"{self.intermittent_window_s:g} s",
                    )
            elif st == SUSPECT:
                self._hits[j] += 1
                self._misses[j] = 0
                if verdict.kind:
                    self._kinds[j] = verdict.kind
        for jj in np.flatnonzero(self._status == SUSPECT):
            j = int(jj)
            if j not in blamed:
                self._misses[j] += 1
                if self._misses[j] >= self.clear_samples:
                    self._kinds[j] = ""
                    self._set_status(j, OK, "cleared", t)
        confirm = np.flatnonzero((self._status == SUSPECT) & (self._hits >= self.confirm_samples))
        if confirm.size:
            sizes = dict(zip(blamed, verdict.sizes, strict=False))
            for jj in confirm:
                j = int(jj)
                if not self.method.confirmable(j):
                    continue
                # an output repeating right now is left to the stuck check (a frozen value
                # under a steady input fits the bias model as well)
                fit = "" if self._repeat[j] else self._classify(j, s.geo)
                if self._kinds[j] == SCALE_KIND and self._unattributable(j, s.geo, fit, t):
                    continue
                kind = self._kinds[j] or fit or "unknown"
                if kind == SCALE_KIND and fit != SCALE_KIND and s.geo.isolable < 1:
                    # a set that cannot isolate an additive fault (four sensors) cannot tell
                    # the method's scale culprit from an offset of any sensor: the type (and
                    # any recalibration) waits for the classifier to reject the offset
                    kind = "unknown"
                # from here on the residual is m - h . a_hat without the sensor: start afresh
                self._acc[:, j] = 0.0
                self._fail(j, t, kind, sizes.get(j, math.nan))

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
        ep = self._episodes[j]
        if ep:
            ep.pop()
        self._kinds[j] = ""
        self._set_status(j, OK, "cleared", t, detail=f"{fit}-like residual shared with a twin")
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

    def _acc_needed(self) -> bool:
        return self._n_track > 0

    def _accumulate(
        self, m: FloatArray, u: FloatArray, z: FloatArray, geo: SubsetGeometry, usable: BoolArray
    ) -> None:
        """Add this sample's residual of every SUSPECT or FAILED sensor to its sums."""
        sig = self.noise_sigma
        inside = (geo.w > 0.0) & usable
        # leave-one-out residual inside the set (var sigma^2 / w), m - h.a_hat outside it
        # (var sigma^2 + u_var); both normalised to unit variance
        r_in = z * np.sqrt(geo.inv_w)
        sd_out = np.sqrt(sig * sig + geo.u_var)
        r_out = (m - u) / sd_out
        r = np.where(inside, r_in, r_out)
        uu = np.where(inside, u * np.sqrt(geo.w) / sig, u / sd_out)
        # SUSPECT sensors inside the set, FAILED ones outside it (one normalisation each)
        track = ((self._status == SUSPECT) & inside) | ((self._status == FAILED) & ~inside)
        want = track & usable & (np.abs(m) <= self.full_scale) & np.isfinite(r)
        if not want.any():
            return
        acc = self._acc
        # zero the unwanted entries first: an absent sensor's garbage must not even be squared
        r = np.where(want, r, 0.0)
        uu = np.where(want, uu, 0.0)
        acc[0] += want
        acc[1] += r
        acc[2] += uu
        acc[3] += uu * uu
        acc[4] += r * uu
        acc[5] += r * r
        acc[6] += np.where(want & ~inside, geo.u_var / (sd_out * sd_out), 0.0)

    def _classify(self, j: int, geo: SubsetGeometry) -> str:
        """Fault type of sensor j from its sums: "scale", "sign", "bias", "noisy" or ""."""
        cnt, sr, su, suu, sru, srr, svu = (float(v) for v in self._acc[:, j])
        if cnt < 20:
            return ""
        # fits of r = e u (scale), r = beta (bias), r = beta + e u (both); RSS in noise units
        rss_scale = srr - sru * sru / suu if suu > 0 else srr
        rss_bias = srr - sr * sr / cnt
        det = cnt * suu - su * su
        if det > 1e-9 * max(cnt * suu, 1e-300):
            beta = (suu * sr - su * sru) / det
            e = (cnt * sru - su * sr) / det
            rss_both = srr - beta * sr - e * sru
        else:
            rss_both = min(rss_scale, rss_bias)
        if rss_both / cnt > self.noisy_ratio:
            return "noisy"
        # u = h . a_hat carries the estimate's noise, which also enters r = m - u with the
        # opposite sign (errors in variables): that costs the scale model about
        # 2 |e| sum var(u noise) even for a pure scale fault under steady excitation, so the
        # margin grows by that much
        e_scale = sru / suu if suu > 0 else 0.0
        margin = self.thresholds.isolation_margin + 4.0 * abs(e_scale) * svu
        if rss_bias - rss_scale > margin and rss_scale / cnt < 2.0:
            # a gain below 0.5 of the believed one, or reversed, is no drift to recalibrate
            return SCALE_KIND if e_scale > -0.5 else "sign"
        if rss_scale - rss_bias > margin and rss_bias / cnt < 2.0:
            return "bias"
        return ""

    def _classify_all(self, t: float, geo: SubsetGeometry) -> None:
        for jj in np.flatnonzero(self._status == FAILED):
            j = int(jj)
            if self._kinds[j] not in _RECLASSIFIABLE:
                continue
            kind = self._classify(j, geo)
            if kind == "noisy" and self._intermittent[j]:
                kind = "intermittent"
            if kind and kind != self._kinds[j]:
                self._reclassify(j, t, kind)

    def _reclassify(self, j: int, t: float, kind: str, detail: str = "") -> None:
        """A FAILED sensor's fault type became clear: event, and exclusion if not "scale"."""
        self._kinds[j] = kind
        self._events.append(Event("classified", j, t, fault=kind, detail=detail))
        if self.exclude_other_faults and kind != SCALE_KIND:
            self._set_status(j, EXCLUDED, "excluded", t, detail=f"{kind} fault")
        else:
            self._refresh()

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
            self._dirty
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
        count = tt.shape[0]
        end = min(count, i + self.block_size)
        classify = self._acc_needed()
        if classify:
            # stop at the next classification so that run() classifies where step() would
            boundary = i + (self.classify_every - self._count % self.classify_every)
            end = min(end, boundary)
        tb = tt[i:end]
        rb = rr[i:end]
        pb = pp[i:end]
        mb = rb * self._inv_kh
        healthy = self._healthy
        hcols = np.flatnonzero(healthy)
        # regular: time increasing and finite; every sensor in service present, plausible and
        # not repeating its previous output; no OFFLINE sensor delivering data
        prev_t = np.concatenate(([self._t_prev], tb[:-1]))
        bad = ~(tb > prev_t) | ~np.isfinite(tb)
        mh = mb[:, hcols]
        bad |= ~(pb[:, hcols] & (np.abs(mh) <= self.full_scale)).all(axis=1)
        if self.stuck_after:
            prev_r = np.vstack([np.array(self._prev_raw)[None, :], rb[:-1]])
            bad |= (rb[:, hcols] == prev_r[:, hcols]).any(axis=1)
        offline = np.flatnonzero(self._status == OFFLINE)
        if offline.size:
            bad |= pb[:, offline].any(axis=1)
        stop = np.flatnonzero(bad)
        b = int(stop[0]) if stop.size else tb.shape[0]
        if b == 0:
            return 0
        geo = self.geometry.get(self._healthy_mask)
        stack = geo.stack
        y = mh[:b] @ stack[:, hcols].T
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
            # changes made after the last sample's report (a recovery action, an operator
            # call): step() reports their events and the new mode with the next sample, the
            # first of this block
            if self._events:
                res.events.extend(self._events)
                self._events = []
            if self._mode != self._mode_reported:
                self._mode_reported = self._mode
                res.events.append(Event("mode", -1, float(tb[0]), detail=MODE_NAMES[self._mode]))
            self._report_monitoring(float(tb[0]), self._hgap)
            if self._events:
                res.events.extend(self._events)
                self._events = []
            qs = slice(i, i + q)
            res.t[qs] = tb[:q]
            res.specific_force[qs] = block.a_hat[:q]
            mode = self._mode
            res.valid[qs] = mode <= DEGRADED and not self._hgap
            res.monitored[qs] = not self._hgap
            res.status[qs] = self._status
            res.mode[qs] = mode
            recon = block.u[:q] * self._kh
            recon[:, hcols] = rb[:q, hcols]
            res.reconstructed[qs] = recon
            res.used[qs] = healthy
            hg = geo
            res.fault_tolerance[qs] = hg.isolable
            res.detectable[qs] = hg.detectable
            res.bases[qs] = hg.bases
            if classify:
                self._accumulate_block(mb[:q], block.u[:q], geo, pb[:q])
            if self.recovery is not None and self.recovery.tracks:
                self.recovery.track_block(tb[:q], mb[:q], healthy & (self._status == OK))
                if self._events:
                    res.events.extend(self._events)
                    self._events = []
            self._t_prev = float(tb[q - 1])
            self._prev_raw = rb[q - 1].tolist()
            self._count += q
            if classify and self._count % self.classify_every == 0:
                # step() classifies before it reports the sample: do the same for the last one
                t_last = float(tb[q - 1])
                self._classify_all(t_last, geo)
                if self._mode != self._mode_reported:
                    self._mode_reported = self._mode
                    self._events.append(Event("mode", -1, t_last, detail=MODE_NAMES[self._mode]))
                self._report_monitoring(t_last, self._hgap)
                res.status[i + q - 1] = self._status
                res.mode[i + q - 1] = self._mode
                res.valid[i + q - 1] = self._mode <= DEGRADED and not self._hgap
                res.monitored[i + q - 1] = not self._hgap
                if self._events:
                    res.events.extend(self._events)
                    self._events = []
        if verdict is None:
            return q
        est = self._process(float(tb[q]), rb[q], pb[q], verdict)
        self._store(res, i + q, est)
        return q + 1

    def _accumulate_block(
        self, mb: FloatArray, ub: FloatArray, geo: SubsetGeometry, pb: BoolArray
    ) -> None:
        """`_accumulate` over a block, for FAILED sensors (outside the set in service)."""
        sig = self.noise_sigma
        failed = self._status == FAILED
        sd = np.sqrt(sig * sig + geo.u_var)
        r = (mb - ub) / sd
        uu = ub / sd
        ok = np.isfinite(r) & failed & pb & (np.abs(mb) <= self.full_scale)
        r = np.where(ok, r, 0.0)
        uu = np.where(ok, uu, 0.0)
        acc = self._acc
        acc[0] += ok.sum(axis=0)
        acc[1] += r.sum(axis=0)
        acc[2] += uu.sum(axis=0)
        acc[3] += (uu * uu).sum(axis=0)
        acc[4] += (r * uu).sum(axis=0)
        acc[5] += (r * r).sum(axis=0)
        acc[6] += ok.sum(axis=0) * (geo.u_var / (sd * sd))

    def __repr__(self) -> str:
        return (
            f"Pipeline(array={self.array.name!r}, method={self.method_name!r}, "
            f"mode={self.mode}, status={list(self._status_names)})"
        )
