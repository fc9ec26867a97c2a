"""One trial's score against the ground truth.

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
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from evaluation.trials import FaultRecord, TrialKey
from fdir.errors import ConfigurationError
from fdir.health import MODE_NAMES, STATUS_NAMES

_BLAMED = frozenset({"FAILED", "CALIBRATING", "EXCLUDED", "OFFLINE"})
BLAMED_CODES: tuple[int, ...] = tuple(STATUS_NAMES.index(s) for s in sorted(_BLAMED))
OK_CODE = STATUS_NAMES.index("OK")
NOMINAL_CODE = MODE_NAMES.index("NOMINAL")
UNISOLATED_CODE = MODE_NAMES.index("UNISOLATED")

OUTCOMES: tuple[str, ...] = ("correct", "wrong", "unisolated", "missed", "clean", "false_alarm")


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
    #: What wrong blames cost (docs/evaluation.md, "What a wrong blame costs"): each scale
    #: factor written to a healthy sensor as ``[sensor, t, error_ppm]`` (error against its true
    #: value, None when the truth was not given), the healthy sensors still out of use at the
    #: end of the flight, and the sensor-seconds healthy sensors spent blamed.
    healthy_recalibrations: list[list[float | None]] = field(default_factory=list)
    healthy_out_at_end: list[int] = field(default_factory=list)
    healthy_blamed_s: float = 0.0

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
    healthy_scale_factors: npt.ArrayLike | None = None,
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
    healthy_scale_factors : array_like, shape (N, n) or (n,), optional
        True scale factors for the error of what was written to healthy sensors (ppm); the
        caller passes them when a healthy sensor was recalibrated (``true_scale_factors``
        serves when this is not given).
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

    k_healthy = healthy_scale_factors if healthy_scale_factors is not None else true_scale_factors
    wrong_recal = _healthy_recalibrations(recalibrations, healthy, tt, k_healthy)
    blamed_now = np.isin(st, BLAMED_CODES)
    out_at_end = [j for j in healthy if bool(blamed_now[-1, j])]
    blamed_s = float(blamed_now[:, healthy].sum() * dt) if healthy else 0.0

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
        healthy_recalibrations=wrong_recal,
        healthy_out_at_end=out_at_end,
        healthy_blamed_s=blamed_s,
    )


def _healthy_recalibrations(
    recalibrations: Sequence[tuple[int, float, float]],
    healthy: Sequence[int],
    t: npt.NDArray[np.float64],
    true_scale_factors: npt.ArrayLike | None,
) -> list[list[float | None]]:
    """``[sensor, t, error_ppm]`` of every scale factor written to a healthy sensor."""
    k_true = None if true_scale_factors is None else np.asarray(true_scale_factors, np.float64)
    out: list[list[float | None]] = []
    for s, tr, k_new in recalibrations:
        if s not in healthy:
            continue
        ppm: float | None = None
        if k_true is not None:
            idx = int(np.clip(np.searchsorted(t, tr), 0, t.size - 1))
            kt = float(k_true[idx, s] if k_true.ndim == 2 else k_true[s])
            ppm = (float(k_new) / kt - 1.0) * 1e6
        out.append([int(s), float(tr), ppm])
    return out
