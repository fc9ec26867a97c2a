"""Statistics over trials (evaluation.statistics): summaries, intervals, paired comparisons."""

from __future__ import annotations

import math
from typing import Any

import pytest

from evaluation.scoring import TrialResult
from evaluation.statistics import paired_counts, sign_test_p, summarise, wilson_interval


def test_summaries_and_intervals() -> None:
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    base = dict(
        layout="seed-9",
        fault="bias",
        size=10.0,
        method="glt",
        flight_s=3600.0,
        fault_s=3000.0,
        detection_delay_s=0.1,
        isolation_delay_s=0.2,
        suspects=0,
        sf_rms=0.003,
        sf_rms_optimum=0.002,
        valid_fraction=1.0,
        recal_ppm=None,
        recal_time_s=None,
    )
    rs = [
        TrialResult(trial=k, outcome=o, faulty=[k % 9], blamed=b, false_alarms=fa, **base)
        for k, (o, b, fa) in enumerate(
            [("correct", [0], 0), ("correct", [1], 0), ("wrong", [5], 1), ("missed", [], 0)]
        )
    ]
    (s,) = summarise(list(reversed(rs)))
    assert s.trials == 4 and s.counts == {"correct": 2, "wrong": 1, "missed": 1}
    assert s.p_correct == 0.5 and s.p_wrong == 0.25 and s.p_missed == 0.25
    assert s.flight_hours == pytest.approx(4.0)
    assert s.false_alarms_per_hour == pytest.approx(0.25)
    assert s.detection_delay_median_s == pytest.approx(0.1)
    other = TrialResult(
        trial=0, outcome="clean", faulty=[], blamed=[], false_alarms=0, **{**base, "method": "px4"}
    )
    cells = summarise([*rs, other])
    assert [c.method for c in cells] == ["glt", "px4"]


def _trial(method: str, trial: int, outcome: str, **kw: Any) -> TrialResult:
    base: dict[str, Any] = dict(
        layout="seed-9",
        fault="scale",
        size=2.0,
        flight_s=80.0,
        fault_s=75.0,
        detection_delay_s=None,
        isolation_delay_s=None,
        false_alarms=0,
        suspects=0,
        sf_rms=None,
        sf_rms_optimum=None,
        valid_fraction=None,
        recal_ppm=None,
        recal_time_s=None,
        blamed=[],
        faulty=[trial % 9],
    )
    base.update(kw)
    return TrialResult(method=method, trial=trial, outcome=outcome, **base)


def test_paired_counts_compare_the_same_flights_only() -> None:
    trials = [
        _trial("combined", 0, "correct"),
        _trial("px4", 0, "missed"),  # only ours right
        _trial("combined", 1, "correct"),
        _trial("px4", 1, "correct"),  # both right: a tie
        _trial("combined", 2, "wrong"),
        _trial("px4", 2, "correct"),  # only theirs right
        _trial("combined", 3, "correct"),  # no px4 flight 3: not paired
        _trial("px4", 4, "clean", faulty=[]),  # fault-free flights are not compared
    ]
    assert paired_counts(trials, "combined", "px4") == {("seed-9", "scale", 2.0): (3, 1, 1)}
    assert paired_counts(trials, "px4", "combined") == {("seed-9", "scale", 2.0): (3, 1, 1)}


def test_sign_test_against_the_binomial_tails() -> None:
    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(3, 3) == 1.0
    # 6 wins, 0 losses: 2 * 0.5^6
    assert sign_test_p(6, 0) == pytest.approx(2 * 0.5**6)
    assert sign_test_p(0, 6) == sign_test_p(6, 0)
    # 9 against 1: 2 * (1 + 10) / 2^10
    assert sign_test_p(9, 1) == pytest.approx(2 * 11 / 1024)
    assert sign_test_p(9, 1) < 0.05 < sign_test_p(8, 2)
    assert math.isclose(sign_test_p(8, 2), 2 * (1 + 10 + 45) / 1024)
