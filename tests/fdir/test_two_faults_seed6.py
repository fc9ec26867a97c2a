"""Two offsets 60 s apart on `seed-6` (issue 10.2): no healthy sensor confirmed, and no valid
estimate far from the truth.

Healthy sensors have the documented spreads (`fdir.scenario.ErrorModel`). Once the first
faulty sensor is out, five remain and they detect but cannot isolate every fault: without z
(or y), S2's parity column is parallel to S3's (S1's), so an offset of S3 (S1) and an offset
of S2 move the parity vector along the same line. Under a burn along x, S3 is strongly excited
and S2 barely: the sequential test ranked S3's offset (less its healthy band e0 |u|, wide
there) below a "scale" fault of S2, and S2 was confirmed; with S2 out, S3's offset was in no
parity relation of the four left, and the estimate stayed valid with an error of 30 mm/s^2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluation.scoring import optimum_rms
from fdir import Pipeline, RunResult, Scenario, SensorArray
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.scenario import Fault
from tests.fdir.helpers import RATE, SIGMA

ARRAY = SensorArray.preset("seed-6")
#: The error RMS of least squares over all six sensors (white noise): the healthy level.
HEALTHY_RMS = optimum_rms(ARRAY.H, range(ARRAY.n), SIGMA)
#: (first faulty sensor, second): z then S3, y then S1 -- the pairs whose second offset has a
#: weakly excited twin under a burn along x.
PAIRS = ((2, 5), (1, 3))


def worst_valid_rms(res: RunResult, truth: np.ndarray) -> float:
    """The largest error RMS (m/s^2) over the 1-s windows in which every sample is valid."""
    err = res.specific_force - truth
    width = int(RATE)
    worst = 0.0
    for start in range(0, len(res) - width + 1, width):
        rows = slice(start, start + width)
        if res.valid[rows].all():
            worst = max(worst, math.sqrt(float((err[rows] ** 2).sum(axis=1).mean())))
    return worst


def _burn_flight(seed: int, first: int, second: int) -> Scenario:
    """A 100-s flight: a 1.5-3 g burn along x from 5 s to 95 s with a 1-5 % gimbal motion;
    a 0.02 m/s^2 (10 sigma) offset on ``first`` from 10 s, on ``second`` from 70 s."""
    rng = np.random.default_rng(seed)
    burn = Segment(
        "burn",
        5.0,
        90.0,
        (1.0, 0.0, 0.0),
        float(rng.uniform(1.5, 3.0)) * GRAVITY,
        lateral=float(rng.uniform(0.01, 0.05)),
        phase=float(rng.uniform(0.0, 2.0 * math.pi)),
    )
    faults = [Fault.bias_step(first, 10.0, 0.02), Fault.bias_step(second, 70.0, 0.02)]
    return Scenario(ARRAY, seed=seed, profile=FlightProfile([burn], 100.0), faults=faults)


@pytest.mark.slow
@pytest.mark.parametrize(("first", "second"), PAIRS)
def test_an_offset_with_a_weakly_excited_twin_blames_no_healthy_sensor(
    first: int, second: int
) -> None:
    # before the fix: S2 confirmed on seed 1 of both pairs (79.2 s and 78.3 s), with valid
    # 1-s windows of 28.7 and 29.0 mm/s^2 afterwards (11x the healthy RMS)
    wrong, bad = [], []
    for seed in range(5):
        sc = _burn_flight(seed, first, second)
        res = Pipeline(ARRAY, sc.scale_factors, SIGMA, RATE).run(sc.t, sc.raw, sc.present)
        wrong += [
            (seed, e.sensor) for e in res.events_of("confirmed") if e.sensor not in (first, second)
        ]
        worst = worst_valid_rms(res, sc.specific_force)
        if worst > 5.0 * HEALTHY_RMS:
            bad.append((seed, round(worst * 1e3, 1)))
        # the first offset is isolated and the sensor taken out
        assert res.first("confirmed", first) is not None
    assert wrong == []
    assert bad == []


def _standard_flight(seed: int) -> tuple[Scenario, int, int]:
    """A 400-s standard flight, offsets of 0.02 m/s^2 on two sensors 60 s apart, the first
    from a random moment between 10 and 120 s; the pair goes round every ordered pair."""
    rng = np.random.default_rng(seed)
    profile = FlightProfile.standard(400.0, rng)
    t1 = float(rng.uniform(10.0, 120.0))
    n = ARRAY.n
    first = seed % n
    second = (first + 1 + seed // n) % n
    faults = [Fault.bias_step(first, t1, 0.02), Fault.bias_step(second, t1 + 60.0, 0.02)]
    return Scenario(ARRAY, seed=seed, profile=profile, faults=faults), first, second


@pytest.mark.slow
@pytest.mark.parametrize("first_seed", [0, 5, 10, 15])
def test_two_offsets_in_standard_flights_blame_no_healthy_sensor(first_seed: int) -> None:
    # 20 flights (four tests of 5); before the fix seed 14 confirmed S2 for an offset of S3
    # and left valid 1-s windows of 29 mm/s^2 (11x the healthy RMS)
    wrong, bad = [], []
    for seed in range(first_seed, first_seed + 5):
        sc, first, second = _standard_flight(seed)
        res = Pipeline(ARRAY, sc.scale_factors, SIGMA, RATE).run(sc.t, sc.raw, sc.present)
        wrong += [
            (seed, e.sensor) for e in res.events_of("confirmed") if e.sensor not in (first, second)
        ]
        worst = worst_valid_rms(res, sc.specific_force)
        if worst > 5.0 * HEALTHY_RMS:
            bad.append((seed, round(worst * 1e3, 1)))
    assert wrong == []
    assert bad == []
