"""The evaluation campaign's pure core: trial seeds, scoring against the ground truth, summaries.

A *trial* is one seeded flight of one layout with one injected fault (or none), diagnosed by
one method. This module builds nothing with clocks or files: the gateway's ``accelgw bench
fdir`` (gateway.bench.campaign) schedules trials over processes, times them and writes the
report; everything here is deterministic from the trial's key and seed.

Seeds. The scenario of a trial depends on ``(seed, layout, fault, size, trial)`` and *not* on
the method: every method diagnoses exactly the same flights (common random numbers), so the
comparison between methods is paired and its noise is far smaller than with independent
flights. The key is turned into a ``numpy.random.SeedSequence`` spawn key with CRC-32 of the
names (Python's ``hash`` differs between processes), so one cell's flights do not depend on
which other cells run.

Scoring uses the per-sample health states the pipeline reports (the health model of
docs/fdir-runtime.md), so every method is judged by the same rule whatever events it emits:

- *detected* at the first sample at or after the fault's onset where some sensor is no longer
  OK (SUSPECT or worse, or OFFLINE) or the module mode is not NOMINAL;
- a sensor is *blamed* when its state becomes FAILED, EXCLUDED, CALIBRATING or OFFLINE
  (isolated and confirmed, or without data), or when it is recalibrated;
- outcome of a fault trial: ``correct`` when the blamed set equals the faulty set,
  ``wrong`` when a healthy sensor is blamed, ``unisolated`` when detected but the faulty set is
  not fully blamed (and nobody healthy is), ``missed`` when never detected;
- a *false alarm* is a healthy sensor's transition into a blamed state, or the module's
  transition into UNISOLATED while no fault is present; counted per flight hour.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray, SensorArray
from fdir.theory import binomial_halfwidth, detection_at_threshold

if TYPE_CHECKING:  # the runtime is imported where it is used, so this module loads without it
    from fdir.estimate import RunResult
    from fdir.pipeline import Pipeline
    from fdir.profile import FlightProfile
    from fdir.scenario import Fault, Scenario

#: Fault kinds the campaign injects; ``none`` is the fault-free flight.
FAULT_KINDS: tuple[str, ...] = (
    "none",
    "bias",
    "scale",
    "ramp",
    "stuck",
    "dead",
    "noise",
    "spike",
    "sign",
    "bias2",
    "scale2",
)

#: Faults the pipeline sees in the data itself; their trials fly ``short_flight_s``.
SHORT_FAULTS = frozenset({"stuck", "dead"})

#: What a fault's ``size`` means, per kind (for the report).
SIZE_UNITS: dict[str, str] = {
    "none": "-",
    "bias": "noise sigma",
    "scale": "admissible scale-factor error",
    "ramp": "admissible scale-factor error (reached at the end of the ramp)",
    "stuck": "-",
    "dead": "-",
    "noise": "noise sigma (extra standard deviation)",
    "spike": "noise sigma (spike amplitude)",
    "sign": "-",
    "bias2": "noise sigma (two sensors, the second 1.5 times the first)",
    "scale2": "admissible scale-factor error (two sensors, the second 1.5 times the first)",
}

#: Health states and module modes in the order of their codes (those of fdir.estimate; a test
#: checks that they agree).
STATUS_NAMES: tuple[str, ...] = ("OK", "SUSPECT", "FAILED", "CALIBRATING", "EXCLUDED", "OFFLINE")
MODE_NAMES: tuple[str, ...] = ("NOMINAL", "DEGRADED", "UNISOLATED", "LOST")

_BLAMED = frozenset({"FAILED", "CALIBRATING", "EXCLUDED", "OFFLINE"})
BLAMED_CODES: tuple[int, ...] = tuple(STATUS_NAMES.index(s) for s in sorted(_BLAMED))
OK_CODE = STATUS_NAMES.index("OK")
NOMINAL_CODE = MODE_NAMES.index("NOMINAL")
UNISOLATED_CODE = MODE_NAMES.index("UNISOLATED")

OUTCOMES: tuple[str, ...] = ("correct", "wrong", "unisolated", "missed", "clean", "false_alarm")


def _crc(text: str) -> int:
    return zlib.crc32(text.encode("utf-8")) & 0xFFFFFFFF


def size_key(size: float) -> int:
    """A stable integer for a fault size (its shortest float repr, CRC-32)."""
    return _crc(repr(float(size)))


def scenario_seed(seed: int, layout: str, fault: str, size: float, trial: int) -> int:
    """The 64-bit scenario seed of one trial, the same for every method.

    ``SeedSequence(seed, spawn_key=(crc(layout), crc(fault), crc(repr(size)), trial))``.
    """
    if int(seed) != seed or seed < 0:
        raise ConfigurationError(f"seed: {seed!r} must be an integer >= 0")
    if int(trial) != trial or trial < 0:
        raise ConfigurationError(f"trial: {trial!r} must be an integer >= 0")
    ss = np.random.SeedSequence(
        int(seed), spawn_key=(_crc(layout), _crc(fault), size_key(size), int(trial))
    )
    return int(ss.generate_state(1, dtype=np.uint64)[0])


def method_seed(seed: int, layout: str, fault: str, size: float, method: str, trial: int) -> int:
    """Seed of anything random inside a method (the full key, method included)."""
    if int(seed) != seed or seed < 0:
        raise ConfigurationError(f"seed: {seed!r} must be an integer >= 0")
    ss = np.random.SeedSequence(
        int(seed),
        spawn_key=(_crc(layout), _crc(fault), size_key(size), int(trial), _crc(method)),
    )
    return int(ss.generate_state(1, dtype=np.uint64)[0])


@dataclass(frozen=True, order=True)
class TrialKey:
    """Identity of one trial; the campaign sorts results by ``order`` of this key."""

    layout: str
    fault: str
    size: float
    method: str
    trial: int


@dataclass(frozen=True)
class FaultRecord:
    """One injected fault of the ground truth.

    Attributes
    ----------
    sensor : int
        Index of the faulty sensor.
    kind : str
        One of FAULT_KINDS other than ``none``.
    t_start : float
        Onset, seconds.
    t_end : float
        End (``inf`` when it lasts to the end of the flight).
    """

    sensor: int
    kind: str
    t_start: float
    t_end: float = math.inf


@dataclass
class TrialResult:
    """Score of one trial (JSON-ready: plain floats, ints, strings, lists; ``None`` if n/a).

    Wall-clock figures never appear here (they are not reproducible).
    """

    layout: str
    fault: str
    size: float
    method: str
    trial: int
    outcome: str
    faulty: list[int]
    blamed: list[int]
    flight_s: float
    fault_s: float
    detection_delay_s: float | None
    isolation_delay_s: float | None
    false_alarms: int
    suspects: int
    sf_rms: float | None
    sf_rms_optimum: float | None
    valid_fraction: float | None
    recal_ppm: float | None
    recal_time_s: float | None

    @property
    def key(self) -> TrialKey:
        return TrialKey(self.layout, self.fault, self.size, self.method, self.trial)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _first_true(mask: npt.NDArray[np.bool_]) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def _transitions_into(
    codes: npt.NDArray[np.int64], targets: Iterable[int]
) -> npt.NDArray[np.bool_]:
    """Per sample and column: True where the state enters ``targets`` (shape as codes)."""
    inside = np.isin(codes, list(targets))
    before = np.zeros_like(inside)
    before[1:] = inside[:-1]
    out: npt.NDArray[np.bool_] = inside & ~before
    return out


def optimum_rms(h: npt.ArrayLike, healthy: Sequence[int], sigma: float) -> float:
    """RMS of the specific-force error of least squares on the healthy set, white noise.

    ``E|a_hat - a|^2 = sigma^2 trace((H_G^T H_G)^-1)``; returns its square root.
    """
    hm = np.asarray(h, dtype=np.float64)[list(healthy)]
    if hm.shape[0] < 3 or np.linalg.matrix_rank(hm) < 3:
        return math.inf
    return float(sigma * math.sqrt(float(np.trace(np.linalg.inv(hm.T @ hm)))))


def score_trial(
    key: TrialKey,
    *,
    t: npt.ArrayLike,
    truth: Sequence[FaultRecord],
    status: npt.ArrayLike,
    mode: npt.ArrayLike,
    a_true: npt.ArrayLike,
    a_hat: npt.ArrayLike,
    valid: npt.ArrayLike,
    h: npt.ArrayLike,
    sigma: float,
    recalibrations: Sequence[tuple[int, float, float]] = (),
    true_scale_factors: npt.ArrayLike | None = None,
) -> TrialResult:
    """Score one diagnosed flight against its ground truth.

    Parameters
    ----------
    key : TrialKey
    t : array_like, shape (N,)
        Sample times, seconds, increasing.
    truth : sequence of FaultRecord
        Injected faults (empty on a fault-free flight).
    status : array_like of int, shape (N, n)
        Per-sample health state codes (index into STATUS_NAMES).
    mode : array_like of int, shape (N,)
        Per-sample module mode codes (index into MODE_NAMES).
    a_true, a_hat : array_like, shape (N, 3)
        True and estimated specific force.
    valid : array_like of bool, shape (N,)
        Whether the pipeline declared its estimate valid.
    h : array_like, shape (n, 3)
        The layout's measurement matrix (for the least-squares optimum).
    sigma : float
        Noise standard deviation per sample.
    recalibrations : sequence of (sensor, t, new_scale_factor)
        "recalibrated" events.
    true_scale_factors : array_like, shape (N, n) or (n,), optional
        True scale factors (for the error after recalibration, ppm).
    """
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    n_samples = tt.size
    st = np.asarray(status, dtype=np.int64)
    md = np.asarray(mode, dtype=np.int64).reshape(-1)
    at = np.asarray(a_true, dtype=np.float64)
    ah = np.asarray(a_hat, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool).reshape(-1)
    hm = np.asarray(h, dtype=np.float64)
    n = hm.shape[0]
    if n_samples < 2:
        raise ConfigurationError(f"t: {n_samples} samples, at least 2 are needed")
    for name, arr, shape in [
        ("status", st, (n_samples, n)),
        ("mode", md, (n_samples,)),
        ("a_true", at, (n_samples, 3)),
        ("a_hat", ah, (n_samples, 3)),
        ("valid", ok, (n_samples,)),
    ]:
        if arr.shape != shape:
            raise ConfigurationError(f"{name}: expected shape {shape}, got {arr.shape}")
    dt = float(np.median(np.diff(tt)))
    flight_s = float(tt[-1] - tt[0] + dt)
    faulty = sorted({f.sensor for f in truth})
    for s in faulty:
        if not 0 <= s < n:
            raise ConfigurationError(f"truth: sensor index {s} outside 0..{n - 1}")
    healthy = [i for i in range(n) if i not in faulty]

    # A fault is present at sample k when some record covers t_k.
    present = np.zeros(n_samples, dtype=bool)
    for f in truth:
        present |= (tt >= f.t_start) & (tt < f.t_end)
    onset_idx = _first_true(present)
    onset_t = float(tt[onset_idx]) if onset_idx is not None else None

    entered_blame = _transitions_into(st, BLAMED_CODES)  # (N, n)
    recal_sensors = {int(s) for s, _t, _k in recalibrations}
    blamed = sorted(
        {int(j) for j in np.flatnonzero(entered_blame.any(axis=0))}
        | {s for s in recal_sensors if 0 <= s < n}
    )
    # False alarms: a healthy sensor blamed, or UNISOLATED declared with no fault present.
    fa = int(entered_blame[:, healthy].sum()) if healthy else 0
    unisolated_entries = _transitions_into(md[:, None], [UNISOLATED_CODE])[:, 0]
    fa += int((unisolated_entries & ~present).sum())
    suspects = int(_transitions_into(st, [STATUS_NAMES.index("SUSPECT")]).sum())

    # any sensor not OK (SUSPECT, FAILED, ..., OFFLINE: a dead sensor noticed) or any mode
    alarm_any = (st != OK_CODE).any(axis=1) | (md != NOMINAL_CODE)
    detection_delay: float | None = None
    isolation_delay: float | None = None
    sf_rms: float | None = None
    sf_opt: float | None = None
    valid_fraction: float | None = None
    fault_s = 0.0
    if onset_idx is None or onset_t is None:
        outcome = "clean" if fa == 0 else "false_alarm"
    else:
        fault_s = float(present.sum() * dt)
        det = _first_true(alarm_any[onset_idx:])
        if det is not None:
            detection_delay = float(tt[onset_idx + det] - onset_t)
        # Isolation: when the last faulty sensor has been blamed (first entry of each).
        iso_times: list[float] = []
        for s in faulty:
            k = _first_true(entered_blame[onset_idx:, s])
            rec = [tr for sr, tr, _k in recalibrations if sr == s and tr >= onset_t]
            cands = ([float(tt[onset_idx + k])] if k is not None else []) + rec
            if cands:
                iso_times.append(min(cands))
        if len(iso_times) == len(faulty):
            isolation_delay = max(iso_times) - onset_t
        wrongly = [b for b in blamed if b not in faulty]
        if wrongly:
            outcome = "wrong"
        elif set(faulty) <= set(blamed):
            outcome = "correct"
        elif det is not None:
            outcome = "unisolated"
        else:
            outcome = "missed"
        during = present & ok
        valid_fraction = float(during.sum() / max(1, int(present.sum())))
        if during.any():
            err = ah[during] - at[during]
            sf_rms = float(math.sqrt(float(np.mean(np.einsum("ij,ij->i", err, err)))))
        sf_opt = optimum_rms(hm, healthy, sigma)

    recal_ppm: float | None = None
    recal_time: float | None = None
    if recalibrations and true_scale_factors is not None and onset_t is not None:
        k_true = np.asarray(true_scale_factors, dtype=np.float64)
        errs: list[float] = []
        times: list[float] = []
        for s, tr, k_new in recalibrations:
            if s not in faulty or tr < onset_t:
                continue
            idx = int(np.clip(np.searchsorted(tt, tr), 0, n_samples - 1))
            kt = float(k_true[idx, s] if k_true.ndim == 2 else k_true[s])
            errs.append(abs(float(k_new) / kt - 1.0) * 1e6)
            times.append(float(tr) - onset_t)
        if errs:
            recal_ppm = max(errs)
            recal_time = max(times)

    return TrialResult(
        layout=key.layout,
        fault=key.fault,
        size=float(key.size),
        method=key.method,
        trial=int(key.trial),
        outcome=outcome,
        faulty=faulty,
        blamed=blamed,
        flight_s=flight_s,
        fault_s=fault_s,
        detection_delay_s=detection_delay,
        isolation_delay_s=isolation_delay,
        false_alarms=fa,
        suspects=suspects,
        sf_rms=sf_rms,
        sf_rms_optimum=sf_opt,
        valid_fraction=valid_fraction,
        recal_ppm=recal_ppm,
        recal_time_s=recal_time,
    )


# -- summaries ----------------------------------------------------------------------------


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% for z = 1.96)."""
    if trials <= 0:
        return (0.0, 1.0)
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def poisson_upper(count: int, z: float = 1.96) -> float:
    """Approximate upper 95% bound of a Poisson mean (``count + z sqrt(count) + z^2``, >= 3)."""
    return float(max(3.0, count + z * math.sqrt(count) + z * z))


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if values else None


def _mean(values: Sequence[float]) -> float | None:
    return math.fsum(values) / len(values) if values else None


def _quantile(values: Sequence[float], q: float) -> float | None:
    return float(np.quantile(np.asarray(values), q)) if values else None


@dataclass
class CellSummary:
    """Statistics of one (layout, fault, size, method) cell over its trials."""

    layout: str
    fault: str
    size: float
    method: str
    trials: int
    counts: dict[str, int] = field(default_factory=dict)
    p_correct: float = 0.0
    p_correct_ci: tuple[float, float] = (0.0, 1.0)
    p_missed: float = 0.0
    p_wrong: float = 0.0
    p_unisolated: float = 0.0
    p_detected: float = 0.0
    flight_hours: float = 0.0
    false_alarms: int = 0
    false_alarms_per_hour: float = 0.0
    false_alarms_per_hour_upper: float = 0.0
    suspects_per_hour: float = 0.0
    detection_delay_median_s: float | None = None
    detection_delay_p90_s: float | None = None
    isolation_delay_median_s: float | None = None
    sf_rms_mean: float | None = None
    sf_rms_optimum_mean: float | None = None
    valid_fraction_mean: float | None = None
    recal_ppm_median: float | None = None
    recal_ppm_max: float | None = None
    recal_time_median_s: float | None = None
    recal_count: int = 0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["p_correct_ci"] = list(self.p_correct_ci)
        return d


def summarise(results: Sequence[TrialResult]) -> list[CellSummary]:
    """Group trial results by cell and summarise, in sorted key order (deterministic)."""
    cells: dict[tuple[str, str, float, str], list[TrialResult]] = {}
    for r in sorted(results, key=lambda r: r.key):
        cells.setdefault((r.layout, r.fault, r.size, r.method), []).append(r)
    out: list[CellSummary] = []
    for (layout, fault, size, method), rs in cells.items():
        n = len(rs)
        counts = {o: sum(1 for r in rs if r.outcome == o) for o in OUTCOMES}
        counts = {k: v for k, v in counts.items() if v}
        faulty_trials = [r for r in rs if r.faulty]
        nf = len(faulty_trials)
        hours = math.fsum(r.flight_s for r in rs) / 3600.0
        fa = sum(r.false_alarms for r in rs)
        sus = sum(r.suspects for r in rs)
        c = sum(1 for r in faulty_trials if r.outcome == "correct")
        det = [r.detection_delay_s for r in faulty_trials if r.detection_delay_s is not None]
        iso = [r.isolation_delay_s for r in faulty_trials if r.isolation_delay_s is not None]
        rms = [r.sf_rms for r in faulty_trials if r.sf_rms is not None]
        opt = [
            r.sf_rms_optimum
            for r in faulty_trials
            if r.sf_rms_optimum is not None and math.isfinite(r.sf_rms_optimum)
        ]
        vf = [r.valid_fraction for r in faulty_trials if r.valid_fraction is not None]
        ppm = [r.recal_ppm for r in faulty_trials if r.recal_ppm is not None]
        rt = [r.recal_time_s for r in faulty_trials if r.recal_time_s is not None]
        s = CellSummary(layout=layout, fault=fault, size=size, method=method, trials=n)
        s.counts = counts
        if nf:
            s.p_correct = c / nf
            s.p_correct_ci = wilson_interval(c, nf)
            s.p_missed = counts.get("missed", 0) / nf
            s.p_wrong = counts.get("wrong", 0) / nf
            s.p_unisolated = counts.get("unisolated", 0) / nf
            s.p_detected = len(det) / nf
        s.flight_hours = hours
        s.false_alarms = fa
        s.false_alarms_per_hour = fa / hours if hours > 0 else 0.0
        s.false_alarms_per_hour_upper = poisson_upper(fa) / hours if hours > 0 else math.inf
        s.suspects_per_hour = sus / hours if hours > 0 else 0.0
        s.detection_delay_median_s = _median(det)
        s.detection_delay_p90_s = _quantile(det, 0.9)
        s.isolation_delay_median_s = _median(iso)
        s.sf_rms_mean = _mean(rms)
        s.sf_rms_optimum_mean = _mean(opt)
        s.valid_fraction_mean = _mean(vf)
        s.recal_ppm_median = _median(ppm)
        s.recal_ppm_max = max(ppm) if ppm else None
        s.recal_time_median_s = _median(rt)
        s.recal_count = len(ppm)
        out.append(s)
    return out


def empirical_rate(exceed: npt.ArrayLike) -> tuple[float, int, int]:
    """Fraction of True in a boolean array, with the counts: ``(fraction, hits, total)``."""
    e = np.asarray(exceed, dtype=bool).reshape(-1)
    hits = int(e.sum())
    return (hits / e.size if e.size else 0.0, hits, int(e.size))


# -- running trials -----------------------------------------------------------------------

#: Methods the campaign compares by default: the document's, ours, the default, the peers.
DEFAULT_METHODS: tuple[str, ...] = (
    "relations",
    "glt",
    "sequential",
    "combined",
    "px4",
    "ardupilot",
)
#: The project's default method (the one the acceptance compares with the peers).
PROJECT_METHOD = "combined"
PEER_METHODS: tuple[str, ...] = ("px4", "ardupilot")


@dataclass(frozen=True)
class CampaignConfig:
    """Everything a trial depends on besides its key and seed (recorded in the JSON).

    Attributes
    ----------
    rate_hz, noise_sigma : float
        Sample rate and white noise per sample (m/s^2), the error model's defaults
        (docs/fdir-runtime.md ("Scenario generator")).
    budget : float
        False alarms per hour every method's thresholds are set for in the fault trials.
    admissible_scale_error : float
        The unit of scale-factor fault sizes.
    flight_s : float
        Length of a fault trial's flight (the exercise profile needs at least 80 s).
    onset_min_s, onset_max_s : float
        The fault's onset is drawn uniformly in this interval.
    ramp_over_s : float
        A ramp reaches its size after this long.
    burst_s : float
        Noise bursts and spike trains last this long.
    spike_rate_hz : float
        Mean spikes per second of a spike train.
    fa_budget : float
        Budget of the false-alarm experiment (high enough to count alarms in a few hours).
    fa_flight_s : float
        Length of one fault-free flight of the false-alarm experiment.
    limit_spikes, limit_spacing_s : int, float
        Single-sample biases per flight of the statistical-limit experiment and their spacing.
    short_flight_s : float
        Flight length for the faults the pipeline sees in the data itself (stuck, dead): they
        need no manoeuvre, and the first 20 s of the exercise profile hold a coast and the
        start of the burn.
    """

    rate_hz: float = 200.0
    noise_sigma: float = 2e-3
    budget: float = 0.01
    admissible_scale_error: float = 1e-3
    flight_s: float = 80.0
    onset_min_s: float = 3.0
    onset_max_s: float = 8.0
    ramp_over_s: float = 60.0
    burst_s: float = 60.0
    spike_rate_hz: float = 2.0
    fa_budget: float = 36.0
    fa_flight_s: float = 600.0
    limit_spikes: int = 3000
    limit_spacing_s: float = 0.1
    short_flight_s: float = 20.0

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "noise_sigma",
            "budget",
            "admissible_scale_error",
            "ramp_over_s",
            "burst_s",
            "spike_rate_hz",
            "fa_budget",
            "fa_flight_s",
            "limit_spacing_s",
            "short_flight_s",
        ):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0.0:
                raise ConfigurationError(f"campaign {name}: {v!r} must be finite and > 0")
        if not 80.0 <= self.flight_s <= 86_400.0:
            raise ConfigurationError(
                f"campaign flight_s: {self.flight_s!r} outside [80, 86400] s (the exercise "
                "profile's manoeuvres end at 78 s)"
            )
        if (
            not 0.0
            <= self.onset_min_s
            <= self.onset_max_s
            < min(self.flight_s, self.short_flight_s)
        ):
            raise ConfigurationError(
                f"campaign onset: [{self.onset_min_s!r}, {self.onset_max_s!r}] must lie in "
                f"[0, min(flight_s, short_flight_s) = "
                f"{min(self.flight_s, self.short_flight_s)!r})"
            )
        if self.limit_spacing_s * self.rate_hz < 2.0:
            raise ConfigurationError(
                f"campaign limit_spacing_s: {self.limit_spacing_s!r} must hold at least 2 samples"
            )
        if int(self.limit_spikes) != self.limit_spikes or not 1 <= self.limit_spikes <= 10**7:
            raise ConfigurationError(
                f"campaign limit_spikes: {self.limit_spikes!r} must be an integer in [1, 1e7]"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def exercise_profile(rng: np.random.Generator, duration: float) -> FlightProfile:
    """The fault trials' flight: every axis excited once, all from the trial's seed.

    A coast (drag only) until 10 s; a main-engine burn along +x from 10 s to 30 s at 1-3 g
    with a 1-5 % gimbal lateral component; lateral translation burns of 1-2 m/s^2 along +-y
    (33-43 s) and +-z (46-56 s); an attitude manoeuvre of 1-5 deg/s about a random axis
    (58-78 s, lever-arm accelerations); then a coast to the end.

    A scale-factor fault shows only through its axis's own signal, so every axis gets one
    strong excitation here; the lateral burns are stronger than the standard profile's
    translation pulses (0.05-0.5 m/s^2, docs/fdir-runtime.md "Scenario generator"; the
    false-alarm flights), under which a lateral sensor's scale fault of a few 1e-3 stays far
    below the noise.
    """
    from fdir.profile import GRAVITY, FlightProfile, Segment

    sign_y = float(rng.choice([-1.0, 1.0]))
    sign_z = float(rng.choice([-1.0, 1.0]))
    axis = rng.normal(size=3)
    segs = [
        Segment(
            "burn",
            10.0,
            20.0,
            (1.0, 0.0, 0.0),
            float(rng.uniform(1.0, 3.0)) * GRAVITY,
            lateral=float(rng.uniform(0.01, 0.05)),
            ramp=float(rng.uniform(0.3, 1.5)),
            phase=float(rng.uniform(0.0, 2.0 * math.pi)),
        ),
        Segment("translation", 33.0, 10.0, (0.0, sign_y, 0.0), float(rng.uniform(1.0, 2.0))),
        Segment("translation", 46.0, 10.0, (0.0, 0.0, sign_z), float(rng.uniform(1.0, 2.0))),
        Segment(
            "attitude",
            58.0,
            20.0,
            (float(axis[0]), float(axis[1]), float(axis[2]) + 1e-3),
            math.radians(float(rng.uniform(1.0, 5.0))),
            ramp=0.0,
        ),
    ]
    return FlightProfile(segs, duration)


def first_sensor(layout: str, fault: str, size: float, trial: int, n: int) -> int:
    """The faulty sensor of a trial: ``(trial + offset) mod n``, the offset from the cell.

    Consecutive trials of a cell take consecutive sensors (n trials cover every sensor once);
    the offset (CRC-32 of the cell's name) makes cells with fewer than n trials start at
    different sensors, so that a campaign covers them all.
    """
    offset = _crc(f"{layout}/{fault}/{float(size)!r}") % n
    return (int(trial) + offset) % n


def second_sensor(sensor: int, trial: int, n: int) -> int:
    """The partner of a double fault: every other sensor in turn as the trials go on."""
    return (sensor + 1 + (trial // n) % (n - 1)) % n


def make_faults(
    kind: str, size: float, sensor: int, onset: float, trial: int, cfg: CampaignConfig, n: int = 0
) -> tuple[list[Fault], list[FaultRecord]]:
    """The scenario faults and the ground-truth records of one campaign fault.

    Sizes: ``bias``, ``noise``, ``spike`` in noise sigmas; ``scale`` and ``ramp`` in
    admissible scale-factor errors (a ramp reaches its size after ``ramp_over_s``); ``stuck``,
    ``dead`` (absent data on even trials, NaN on odd ones) and ``sign`` take no size.
    ``bias2`` and ``scale2`` are two simultaneous faults of different sizes (``size`` and
    1.5 ``size``) on ``sensor`` and `second_sensor` (``n`` sensors in the layout).
    """
    from fdir.scenario import Fault

    if kind not in FAULT_KINDS:
        raise ConfigurationError(f"fault: {kind!r} is not one of {', '.join(FAULT_KINDS)}")
    s = float(size)
    if not math.isfinite(s) or s < 0.0:
        raise ConfigurationError(f"size: {size!r} must be finite and >= 0")
    sigma, e_adm = cfg.noise_sigma, cfg.admissible_scale_error
    end = math.inf
    if kind == "none":
        return [], []
    if kind == "bias":
        faults = [Fault.bias_step(sensor, onset, s * sigma)]
    elif kind == "scale":
        faults = [Fault.scale_step(sensor, onset, s * e_adm)]
    elif kind == "ramp":
        faults = [Fault.scale_ramp(sensor, onset, s * e_adm, cfg.ramp_over_s)]
    elif kind == "stuck":
        faults = [Fault.stuck(sensor, onset)]
    elif kind == "dead":
        faults = [Fault.dead(sensor, onset, "absent" if trial % 2 == 0 else "nan")]
    elif kind == "noise":
        end = onset + cfg.burst_s
        faults = [Fault.noise_burst(sensor, onset, end, max(s, 1e-9) * sigma)]
    elif kind == "spike":
        end = onset + cfg.burst_s
        faults = [Fault.spikes(sensor, onset, end, max(s, 1e-9) * sigma, cfg.spike_rate_hz)]
    elif kind == "sign":
        faults = [Fault.sign_flip(sensor, onset)]
    else:  # bias2, scale2
        if n < 2:
            raise ConfigurationError(f"n: {n!r} sensors, a double fault needs at least 2")
        other = second_sensor(sensor, trial, n)
        if kind == "bias2":
            faults = [
                Fault.bias_step(sensor, onset, s * sigma),
                Fault.bias_step(other, onset, 1.5 * s * sigma),
            ]
        else:
            faults = [
                Fault.scale_step(sensor, onset, s * e_adm),
                Fault.scale_step(other, onset, 1.5 * s * e_adm),
            ]
        return faults, [FaultRecord(sensor, kind, onset), FaultRecord(other, kind, onset)]
    return faults, [FaultRecord(sensor, kind, onset, end)]


def true_scale_factors(sc: Scenario) -> FloatArray:
    """True scale factors over the flight, shape (N, n): ``Kh (1 + e + d t + fault)``."""
    gain = 1.0 + sc.scale_error[None, :] + sc.t[:, None] * sc.drift[None, :]
    for f in sc.faults:
        j = int(f.sensor)
        on = (sc.t >= f.start) & (sc.t < f.end)
        if f.kind == "scale_step":
            gain[on, j] += f.size
        elif f.kind == "scale_ramp":
            gain[on, j] += f.size * (sc.t[on] - f.start)
    out: FloatArray = gain * sc.scale_factors[None, :]
    return out


#: Methods that run with the self-calibration component (when it exists): the project's own;
#: the peer baselines have none, and the document's recovery is part of the pipeline.
RECOVERY_METHODS: frozenset[str] = frozenset({PROJECT_METHOD})
#: Where the self-calibration component lives (issue: in-flight self-calibration).
RECOVERY_CLASS = ("fdir.selfcal", "SelfCalibration")


def recovery_factory() -> Any:
    """The self-calibration component's class (``fdir.selfcal.SelfCalibration``), or None.

    Looked up by name so that the campaign runs (without recalibration metrics) before the
    component exists; the JSON records which one was used.
    """
    import importlib

    module_name, attr = RECOVERY_CLASS
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        return None
    return getattr(module, attr, None)


@dataclass
class LimitResult:
    """Empirical per-sample detection of the chi-square test beside its theoretical value.

    ``spikes`` single-sample biases of ``size`` sigma, cycling over the sensors, during a coast;
    ``hits`` of them exceeded the pipeline's threshold. ``theory`` is the mean over the same
    spikes of ``ncx2.sf(threshold, dof, size^2 w_jj)`` (fdir.theory).
    """

    layout: str
    size: float
    spikes: int
    hits: int
    empirical: float
    theory: float
    threshold: float
    dof: int
    p_false_alarm: float
    diff: float
    halfwidth: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class TrialRunner:
    """Runs campaign trials; keeps one Pipeline per (layout, method, variant) and resets it.

    Building a Pipeline precomputes the geometry of every sensor subset (the expensive part),
    so a runner reuses them: before each trial the believed scale factors are restored and
    `Pipeline.reset` clears every state. Trials are independent of what ran before (the
    campaign checks it: a parallel run, where each process sees other trials, must equal the
    serial one).
    """

    def __init__(self, cfg: CampaignConfig) -> None:
        self.cfg = cfg
        self._arrays: dict[str, SensorArray] = {}
        self._pipes: dict[tuple[str, str, str], Pipeline] = {}

    def array(self, layout: str) -> SensorArray:
        arr = self._arrays.get(layout)
        if arr is None:
            arr = SensorArray.preset(layout)
            self._arrays[layout] = arr
        return arr

    def pipeline(self, layout: str, method: str, variant: str = "faults") -> Pipeline:
        """A reset Pipeline; variants: "faults" (budget), "fa" (fa_budget), "limit" (glt)."""
        from fdir.pipeline import Pipeline

        key = (layout, method, variant)
        pipe = self._pipes.get(key)
        arr = self.array(layout)
        if pipe is None:
            cfg = self.cfg
            if variant not in ("faults", "fa", "limit"):
                raise ConfigurationError(f"variant: {variant!r} is not faults, fa or limit")
            extra: dict[str, Any] = {}
            if variant == "limit":
                # the per-sample test alone: no intermittent-fault logic on repeated spikes, and
                # a blamed sensor cleared after one clean sample (the spikes are one sample)
                extra = {"intermittent_limit": 10**9, "clear_samples": 1}
            pipe = Pipeline(
                arr,
                arr.scale_factors,
                cfg.noise_sigma,
                cfg.rate_hz,
                method,
                false_alarm_budget=cfg.fa_budget if variant == "fa" else cfg.budget,
                admissible_scale_error=cfg.admissible_scale_error,
                **extra,
            )
            self._pipes[key] = pipe
        else:
            kh = pipe.scale_factors
            for j in np.flatnonzero(kh != arr.scale_factors):
                pipe.set_scale_factor(int(j), float(arr.scale_factors[j]))
        pipe.reset()
        # a fresh self-calibration component per trial, for the project's method only
        factory = recovery_factory() if variant == "faults" and method in RECOVERY_METHODS else None
        if factory is not None:
            rec = factory()
            pipe.recovery = rec
            rec.attach(pipe)
        return pipe

    # -- the fault campaign -------------------------------------------------------------------

    def scenario(
        self, layout: str, fault: str, size: float, trial: int, seed: int
    ) -> tuple[Scenario, list[FaultRecord]]:
        """The seeded flight of one trial (the same for every method)."""
        from fdir.scenario import ErrorModel, Scenario

        cfg = self.cfg
        arr = self.array(layout)
        s = scenario_seed(seed, layout, fault, size, trial)
        rng = np.random.default_rng(np.random.SeedSequence(s, spawn_key=(101,)))
        duration = cfg.short_flight_s if fault in SHORT_FAULTS else cfg.flight_s
        profile = exercise_profile(rng, duration)
        onset = float(rng.uniform(cfg.onset_min_s, cfg.onset_max_s))
        sensor = first_sensor(layout, fault, size, trial, arr.n)
        faults, truth = make_faults(fault, size, sensor, onset, trial, cfg, arr.n)
        sc = Scenario(
            arr,
            seed=s,
            rate_hz=cfg.rate_hz,
            profile=profile,
            faults=faults,
            errors=ErrorModel(noise_sigma=cfg.noise_sigma),
        )
        return sc, truth

    def fault_trials(
        self, layout: str, fault: str, size: float, trial: int, seed: int, methods: Sequence[str]
    ) -> list[TrialResult]:
        """One flight, diagnosed by every method in ``methods``."""
        sc, truth = self.scenario(layout, fault, size, trial, seed)
        k_true = true_scale_factors(sc) if any(f.is_scale_factor for f in sc.faults) else None
        out = []
        for method in methods:
            res = self.pipeline(layout, method, "faults").run(sc.t, sc.raw, sc.present)
            out.append(
                self._score(
                    TrialKey(layout, fault, float(size), method, trial), sc, truth, res, k_true
                )
            )
        return out

    def _score(
        self,
        key: TrialKey,
        sc: Scenario,
        truth: Sequence[FaultRecord],
        res: RunResult,
        k_true: FloatArray | None,
    ) -> TrialResult:
        recal = [(e.sensor, e.t, e.new) for e in res.events if e.kind == "recalibrated"]
        return score_trial(
            key,
            t=sc.t,
            truth=truth,
            status=res.status,
            mode=res.mode,
            a_true=sc.specific_force,
            a_hat=res.specific_force,
            valid=res.valid,
            h=sc.array.H,
            sigma=self.cfg.noise_sigma,
            recalibrations=recal,
            true_scale_factors=k_true,
        )

    # -- false alarms ---------------------------------------------------------------------

    def fa_trial(
        self, layout: str, trial: int, seed: int, methods: Sequence[str], ideal: bool = False
    ) -> list[TrialResult]:
        """A fault-free standard flight (docs/fdir-runtime.md's profile) at ``fa_budget``.

        With ``ideal`` the sensors have white noise only (no scale-factor error, drift or
        offset): the model the thresholds are derived for.
        """
        from fdir.scenario import ErrorModel, Scenario

        cfg = self.cfg
        arr = self.array(layout)
        s = scenario_seed(seed, layout, "fa", 0.0, trial)
        model = ErrorModel.ideal(cfg.noise_sigma) if ideal else ErrorModel(cfg.noise_sigma)
        sc = Scenario(arr, seed=s, duration=cfg.fa_flight_s, rate_hz=cfg.rate_hz, errors=model)
        out = []
        for method in methods:
            res = self.pipeline(layout, method, "fa").run(sc.t, sc.raw, sc.present)
            out.append(self._score(TrialKey(layout, "fa", 0.0, method, trial), sc, [], res, None))
        return out

    # -- the statistical limit -------------------------------------------------------------

    def limit_cell(self, layout: str, size: float, seed: int, method: str = "glt") -> LimitResult:
        """Per-sample detection of single-sample biases of ``size`` sigma during a coast."""
        from fdir.profile import FlightProfile
        from fdir.scenario import ErrorModel, Fault, Scenario

        cfg = self.cfg
        arr = self.array(layout)
        n = arr.n
        spacing = cfg.limit_spacing_s
        count = int(cfg.limit_spikes)
        lead = 1.0  # seconds of clean coast before the first spike
        duration = lead + count * spacing + 1.0
        dt = 1.0 / cfg.rate_hz
        starts = lead + spacing * np.arange(count)
        # snap the spikes onto sample times so that each covers exactly one sample
        idx = np.round(starts * cfg.rate_hz).astype(np.int64)
        faults = [
            Fault.bias_step(
                int(k % n),
                float(i) * dt - 0.25 * dt,
                size * cfg.noise_sigma,
                float(i) * dt + 0.5 * dt,
            )
            for k, i in enumerate(idx)
        ]
        s = scenario_seed(seed, layout, "limit", size, 0)
        # white noise only: the theory's model (healthy offsets would shift the curve)
        sc = Scenario(
            arr,
            seed=s,
            rate_hz=cfg.rate_hz,
            profile=FlightProfile([], duration),
            faults=faults,
            errors=ErrorModel.ideal(cfg.noise_sigma),
        )
        pipe = self.pipeline(layout, method, "limit")
        res = pipe.run(sc.t, sc.raw, sc.present)
        in_service = np.isin(res.status, [STATUS_NAMES.index("OK"), STATUS_NAMES.index("SUSPECT")])
        full_before = in_service[idx - 1].all(axis=1)
        use = idx[full_before]
        sensors = (np.arange(count) % n)[full_before]
        hits = int(np.sum(res.statistic[use] > res.threshold[use]))
        spikes = int(use.size)
        dof = n - 3
        thr = pipe.thresholds.chi2_value(dof)
        w = pipe.geometry.get(pipe.geometry.full_mask).w
        per_sensor = np.array(
            [float(detection_at_threshold([size], float(w[j]), dof, thr)[0]) for j in range(n)]
        )
        expected = float(per_sensor[sensors].mean()) if spikes else math.nan
        empirical = hits / spikes if spikes else math.nan
        return LimitResult(
            layout=layout,
            size=float(size),
            spikes=spikes,
            hits=hits,
            empirical=empirical,
            theory=expected,
            threshold=float(thr),
            dof=dof,
            p_false_alarm=float(pipe.thresholds.chi2[dof].p_false_alarm),
            diff=empirical - expected,
            halfwidth=binomial_halfwidth(expected, max(spikes, 1)),
        )
