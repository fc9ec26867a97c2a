"""No healthy sensor confirmed in thrust (issue 10.1): the GLT's window-mean test carries the
same allowance for healthy scale-factor errors as its fit tests, and so does its per-sample
detection (`fdir.methods.glt.detection_threshold`): fault-free burns raise no unisolated alarm.

Healthy sensors here have the documented spreads (`fdir.scenario.ErrorModel`: 50 ppm scale,
1e-4 m/s^2 offset, up to 100 ppm/h drift). Under a 3 g burn a 50 ppm error is a constant
0.75 sigma: the mean parity of a 40-sample window does not average it away.
"""

from __future__ import annotations

import numpy as np
import pytest

from fdir import Pipeline, Scenario, SensorArray
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.methods.base import ParitySample
from fdir.methods.glt import GLT, detection_threshold
from tests.fdir.helpers import RATE, SIGMA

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
    #
    # The same 15 h also count unisolated alarms (the module's "detected, culprit unknown",
    # a false alarm of the campaign's scoring), with the same budget: before the per-sample
    # test carried the healthy-error allowance they raised 4 (1, 2 and 1 on seed-7, -8 and
    # -9: 0.27 per hour), from 8 samples over the white-noise threshold.
    confirmed, detected, _over = _fault_free_burns(layout, flights=45, seconds=300.0)
    assert confirmed == 0
    assert detected == 0


def _burn_sample(errors: np.ndarray, force: np.ndarray) -> tuple[GLT, ParitySample]:
    """A GLT on seed-9 and one noise-free sample m = H a (1 + e) under ``force``."""
    array = SensorArray.preset("seed-9")
    pipe = Pipeline(array, noise_sigma=SIGMA, rate_hz=RATE, method="glt")
    glt = pipe.method
    assert isinstance(glt, GLT)
    geo = pipe.geometry.get(pipe.geometry.full_mask)
    m = (array.H @ force) * (1.0 + errors)
    return glt, ParitySample.from_measurements(geo, m)


#: Healthy scale errors at the bound the thresholds assume (e0 = 300 ppm), signs chosen so
#: that under a 3 g burn along x their parity crosses the white-noise threshold and lies
#: along no single sensor's direction.
AT_THE_BOUND = 3e-4 * np.array([1, -1, 1, 1, 1, 1, 1, 1, -1.0])


def test_healthy_scale_errors_under_thrust_raise_no_unisolated_alarm() -> None:
    glt, s = _burn_sample(AT_THE_BOUND, np.array([3.0 * GRAVITY, 0.0, 0.0]))
    white = float(glt.context.thresholds.chi2_value(s.geo.dof))
    chi2 = s.D
    assert chi2 > white
    v = glt.step(s)
    # before, an alarm without a culprit: the module UNISOLATED on a healthy array
    assert not v.alarm and not v.isolated
    assert chi2 <= v.threshold


def test_the_same_parity_in_a_coast_is_an_alarm() -> None:
    # the same measurements' parity without the input that explains it: beyond the
    # threshold, and the limit in a coast is the white-noise threshold itself
    glt, burn = _burn_sample(AT_THE_BOUND, np.array([3.0 * GRAVITY, 0.0, 0.0]))
    white = float(glt.context.thresholds.chi2_value(burn.geo.dof))
    coast = ParitySample.from_measurements(burn.geo, burn.m - burn.u)  # parity kept, u = 0
    chi2_burn, chi2_coast = burn.D, coast.D
    assert chi2_coast == pytest.approx(chi2_burn, rel=1e-9)
    v = glt.step(coast)
    assert v.alarm and v.threshold == pytest.approx(white, rel=1e-9)
    assert detection_threshold(white, 0.0) == pytest.approx(white, rel=1e-15)
    # the limit is the worst case of |n + q| over the direction of q: square roots add
    assert detection_threshold(16.0, 9.0) == pytest.approx(49.0)
