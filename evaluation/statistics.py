"""Statistics over trials: a cell's summary, binomial and Poisson bounds, paired comparisons.

The paired comparison counts, over the flights two methods both diagnosed (the same flights:
evaluation.trials), the trials that only one of them isolated correctly; the exact sign test
says whether the difference could be chance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from evaluation.scoring import OUTCOMES, TrialResult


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


def paired_counts(
    trials: Sequence[TrialResult], a: str, b: str
) -> dict[tuple[str, str, float], tuple[int, int, int]]:
    """Per cell: (trials, a correct and b not, b correct and a not)."""
    by: dict[tuple[str, str, float, int], dict[str, bool]] = {}
    for r in trials:
        if not r.faulty:
            continue
        by.setdefault((r.layout, r.fault, r.size, r.trial), {})[r.method] = r.outcome == "correct"
    out: dict[tuple[str, str, float], tuple[int, int, int]] = {}
    for (lay, fault, size, _k), res in by.items():
        if a not in res or b not in res:
            continue
        n, ab, ba = out.get((lay, fault, size), (0, 0, 0))
        out[(lay, fault, size)] = (
            n + 1,
            ab + int(res[a] and not res[b]),
            ba + int(res[b] and not res[a]),
        )
    return out


def sign_test_p(wins: int, losses: int) -> float:
    """Two-sided exact sign test p-value of ``wins`` against ``losses`` (ties dropped)."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    tail = math.fsum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)
