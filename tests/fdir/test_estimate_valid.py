"""`valid` only while a fault would still be detected (issue 10.2 and 10.3).

Two ways an estimate stops being checked: the sensors in use no longer detect an offset of the
admissible error on one of them (fewer than four, or a sensor in no parity relation: the
estimate is then ``monitored=False`` and not valid), and a set that can detect but not isolate
(four sensors) loses sight of a fault it detected (a scale fault in a coast, a drift near the
threshold): its alarm then ends only once the evidence bounds every sensor's error below the
admissible size.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluation.scoring import optimum_rms
from fdir import Pipeline, Scenario, SensorArray
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.pipeline import monitoring_gap
from fdir.reconstruction import mask_of
from fdir.scenario import Fault
from tests.fdir.helpers import RATE, SIGMA

SEED6 = SensorArray.preset("seed-6")  # x, y, z, S1 (xy), S2 (yz), S3 (xz)
SEED4 = SensorArray.preset("seed-4")  # x, y, z, S


def _gap(array: SensorArray, members: list[int]) -> str:
    pipe = Pipeline(array)
    return monitoring_gap(
        pipe.geometry.get(mask_of(members)), pipe.noise_sigma, pipe.thresholds, array.labels
    )


def test_the_monitoring_gap_names_what_goes_unchecked() -> None:
    assert _gap(SEED6, list(range(6))) == ""
    assert _gap(SEED6, [0, 1, 3, 4, 5]) == ""
    # x, y, S1 lie in one plane: S3 is the only sensor with a z component left
    assert _gap(SEED6, [0, 1, 3, 5]) == (
        "an offset of 0.01 m/s^2 on S3 would go undetected "
        "(in no parity relation of the 4 sensors in use)"
    )
    assert _gap(SEED4, [1, 2, 3]) == "3 sensors in use: no parity relation checks them"
    assert _gap(SEED4, [0, 1, 2, 3]) == ""


QUIET = FlightProfile([Segment("burn", 0.5, 3.0, (1.0, 0.0, 0.0), GRAVITY, lateral=0.02)], 4.0)


@pytest.mark.parametrize("how", ["step", "run"])
def test_an_estimate_no_longer_checked_is_not_valid_and_says_so(how: str) -> None:
    sc = Scenario(SEED6, seed=3, profile=QUIET)
    pipe = Pipeline(SEED6, sc.scale_factors, SIGMA, RATE)
    k1, k2 = sc.index_at(1.0), sc.index_at(2.0)
    parts = [slice(0, k1), slice(k1, k2), slice(k2, len(sc))]
    valid, monitored, modes, events = [], [], [], []
    for k, rows in enumerate(parts):
        if k == 1:
            pipe.exclude(1)  # y and S2 out: S1, the only y sensor left, is unchecked
            pipe.exclude(4)
        elif k == 2:
            pipe.include(4)  # S2 back: every sensor checked again
        if how == "run":
            res = pipe.run(sc.t[rows], sc.raw[rows], sc.present[rows])
            valid += res.valid.tolist()
            monitored += res.monitored.tolist()
            modes += [int(m) for m in res.mode]
            events += res.events
        else:
            for i in range(rows.start, rows.stop):
                est = pipe.step(float(sc.t[i]), sc.raw[i], sc.present[i])
                valid.append(est.valid)
                monitored.append(est.monitored)
                modes.append(["NOMINAL", "DEGRADED", "UNISOLATED", "LOST"].index(est.mode))
                events += list(est.events)
    assert valid == monitored
    assert all(valid[:k1]) and not any(valid[k1:k2]) and all(valid[k2:])
    # the mode stays DEGRADED: the sensors are handled, the estimate just is not checked
    assert set(modes[k1:]) == {1}
    assert [(e.t, e.detail) for e in events if e.kind == "monitoring"] == [
        (float(sc.t[k1]), "lost: " + _gap(SEED6, [0, 2, 3, 5])),
        (float(sc.t[k2]), "resumed"),
    ]
    assert pipe.monitored


# -- four sensors: detected, not isolated, and not valid again until the evidence says so --

HEALTHY_RMS4 = optimum_rms(SEED4.H, range(SEED4.n), SIGMA)


def _worst_valid_rms(valid: np.ndarray, err: np.ndarray) -> float:
    width = int(RATE)
    worst = 0.0
    for start in range(0, valid.shape[0] - width + 1, width):
        rows = slice(start, start + width)
        if valid[rows].all():
            worst = max(worst, math.sqrt(float((err[rows] ** 2).sum(axis=1).mean())))
    return worst


def _seed4_burn(seed: int, fault: Fault) -> Scenario:
    """45 s: a 1.5-3 g burn along x from 2 s to 42 s with a 1-5 % gimbal motion."""
    rng = np.random.default_rng(seed)
    burn = Segment(
        "burn",
        2.0,
        40.0,
        (1.0, 0.0, 0.0),
        float(rng.uniform(1.5, 3.0)) * GRAVITY,
        lateral=float(rng.uniform(0.01, 0.05)),
        phase=float(rng.uniform(0.0, 2.0 * math.pi)),
    )
    return Scenario(SEED4, seed=seed, profile=FlightProfile([burn], 45.0), faults=[fault])


@pytest.mark.slow
@pytest.mark.parametrize("first", [0, 10])
@pytest.mark.parametrize("kind", ["scale", "ramp"])
def test_a_fault_four_sensors_detected_keeps_the_estimate_invalid(kind: str, first: int) -> None:
    # 20 flights per kind (two tests of 10), x or S (the sensors the burn excites), a step of
    # 1.5e-3 or a ramp to 3e-3 over 120 s. Before: the ramp's alarm cleared after 40 quiet
    # samples and came back, in 4 of seeds 0-5 (up to 14 times a flight), valid in between
    # with errors up to 4.8x the healthy RMS; the step's alarm stayed on (a regression check)
    cleared = []
    for seed in range(first, first + 10):
        j = (0, 3)[seed % 2]
        if kind == "scale":
            fault = Fault.scale_step(j, 5.0, 1.5e-3)
        else:
            fault = Fault.scale_ramp(j, 5.0, 3e-3, 120.0)
        sc = _seed4_burn(seed, fault)
        res = Pipeline(SEED4, sc.scale_factors, SIGMA, RATE).run(sc.t, sc.raw, sc.present)
        detected = res.first("detected")
        assert detected is not None
        after = sc.t >= detected.t
        assert not res.valid[after].any()
        cleared += [(seed, e.t) for e in res.events_of("cleared", -1)]
        err = res.specific_force - sc.specific_force
        assert _worst_valid_rms(res.valid, err) <= 5.0 * HEALTHY_RMS4
    assert cleared == []
