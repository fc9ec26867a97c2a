"""No healthy sensor confirmed in thrust (issue 10.1): the GLT's window-mean test carries the
same allowance for healthy scale-factor errors as its fit tests.

Healthy sensors here have the documented spreads (`fdir.scenario.ErrorModel`: 50 ppm scale,
1e-4 m/s^2 offset, up to 100 ppm/h drift). Under a 3 g burn a 50 ppm error is a constant
0.75 sigma: the mean parity of a 40-sample window does not average it away.
"""

from __future__ import annotations

import numpy as np
import pytest

from fdir import Pipeline, Scenario, SensorArray
from fdir.profile import GRAVITY, FlightProfile, Segment

SIGMA = 2e-3
RATE = 200.0
LAYOUTS = ("seed-6", "seed-7", "seed-8", "seed-9")

#: An 8-s flight: a 3 g burn along x with a 2 % gimbal motion from 0.5 s to 7.5 s.
OUTLIER_PROFILE = FlightProfile(
    [Segment("burn", 0.5, 7.0, (1.0, 0.0, 0.0), 3.0 * GRAVITY, lateral=0.02)], 8.0
)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_an_outlier_in_a_3g_burn_gets_no_other_sensor_confirmed(layout: str) -> None:
    # one 12-sigma sample on sensor j at t = 4 s, 20 flights (the healthy errors differ by seed)
    array = SensorArray.preset(layout)
    blamed = []
    for seed in range(20):
        sc = Scenario(array, seed=seed, profile=OUTLIER_PROFILE)
        j = seed % array.n
        raw = sc.raw.copy()
        raw[sc.index_at(4.0), j] += 12.0 * SIGMA * sc.scale_factors[j]
        res = Pipeline(array, sc.scale_factors, SIGMA, RATE).run(sc.t, raw, sc.present)
        blamed += [(seed, e.sensor) for e in res.events_of("confirmed") if e.sensor != j]
    assert blamed == []


def _fault_free_burns(layout: str, flights: int, seconds: float) -> tuple[int, int, int]:
    """(confirmations, unisolated episodes, samples over the per-sample threshold) in
    ``flights`` fault-free 3 g burns."""
    profile = FlightProfile(
        [Segment("burn", 0.0, seconds + 1.0, (1.0, 0.0, 0.0), 3.0 * GRAVITY, lateral=0.02)],
        seconds,
    )
    array = SensorArray.preset(layout)
    confirmed = detected = over = 0
    for seed in range(flights):
        sc = Scenario(array, seed=1000 + seed, profile=profile)
        res = Pipeline(array, sc.scale_factors, SIGMA, RATE).run(sc.t, sc.raw, sc.present)
        confirmed += len(res.events_of("confirmed"))
        detected += len(res.events_of("detected"))
        over += int(np.count_nonzero(res.statistic > res.threshold))
    return confirmed, detected, over


@pytest.mark.slow
@pytest.mark.parametrize("layout", LAYOUTS)
def test_fault_free_3g_burns_confirm_nothing(layout: str) -> None:
    # 3.75 h of 3 g burn per layout, 15 h over the four, in 45 flights of 300 s each (45 draws
    # of the healthy errors). The budget is 0.01 confirmations per hour: 0.15 expected in
    # 15 h, so none is the only count within it. Power: before the fix these flights gave
    # 5 confirmations in the 15 h (2, 2 and 1 on seed-7, -8 and -9); at that rate (0.33/h)
    # the four runs together show none with probability exp(-5) < 0.01, one layout's 3.75 h
    # with probability exp(-1.25) = 0.29 (each test alone is weak; the four are not).
    confirmed, _detected, _over = _fault_free_burns(layout, flights=45, seconds=300.0)
    assert confirmed == 0
