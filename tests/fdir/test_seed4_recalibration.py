"""No eq. 6 recalibration from an additive-looking residual on four sensors (issue 10.3).

Four sensors isolate no additive fault: a culprit named there as a "scale" fault may as well
be any sensor's offset. Its type, and so any recalibration, waits for the classifier to reject
the offset hypothesis on the sensor's own residual.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from evaluation.trials import exercise_profile
from fdir import Pipeline, Scenario, SensorArray
from fdir.methods import METHODS, register_method
from fdir.methods.base import ParitySample, Verdict
from fdir.methods.combined import Combined
from fdir.scenario import Fault
from fdir.selfcal import SelfCalibration
from tests.fdir.helpers import RATE, SIGMA

ARRAY = SensorArray.preset("seed-4")


def _ignition_bias_flight(seed: int, sensor: int, seconds: float) -> Scenario:
    """The campaign's exercise flight, a 0.05 m/s^2 offset on ``sensor`` from a random
    moment of the main burn's ignition ramp (10 s to 10 s + ramp)."""
    rng = np.random.default_rng(seed)
    profile = exercise_profile(rng, seconds)
    onset = 10.0 + float(rng.uniform(0.05, 0.95)) * profile.segments[0].ramp
    return Scenario(
        ARRAY, seed=seed, profile=profile, faults=[Fault.bias_step(sensor, onset, 0.05)]
    )


@pytest.mark.slow
@pytest.mark.parametrize("first", [0, 10])
def test_an_offset_from_the_ignition_ramp_is_never_recalibrated(first: int) -> None:
    # 20 flights (two tests of 10), every sensor in turn; this generator gave no
    # recalibration before the change either (the independent one gave 12 of 20):
    # the mechanism itself is tested below
    recalibrated = []
    for seed in range(first, first + 10):
        sc = _ignition_bias_flight(seed, seed % ARRAY.n, 60.0)
        pipe = Pipeline(ARRAY, sc.scale_factors, SIGMA, RATE, recovery=SelfCalibration())
        res = pipe.run(sc.t, sc.raw, sc.present)
        recalibrated += [(seed, e.sensor) for e in res.events_of("recalibrated")]
    assert recalibrated == []


class _ScaleGuess(Combined):
    """The default method, except that any alarm names x as a scale-factor culprit: what a
    scale test may conclude on four sensors when an offset appears as an axis gets excited."""

    def step(self, s: ParitySample) -> Verdict:
        v = super().step(s)
        if v.alarm and s.healthy[0]:
            return Verdict(v.statistic, v.threshold, v.evidence, True, (0,), (1e-3,), "scale")
        return v


@pytest.fixture
def scale_guess() -> Iterator[str]:
    register_method("test-scale-guess-x")(_ScaleGuess)
    yield "test-scale-guess-x"
    METHODS.pop("test-scale-guess-x")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_scale_culprit_named_on_four_sensors_waits_for_the_classifier(
    seed: int, scale_guess: str
) -> None:
    # S has the offset; the method names x as a scale fault. Before: x confirmed "scale" and
    # recalibrated 10 s later by -3,400 to -7,900 ppm. Now: x's own residual is an offset,
    # it is classified "bias" (excluded), and nothing is recalibrated.
    sc = _ignition_bias_flight(seed, 3, 40.0)
    pipe = Pipeline(
        ARRAY, sc.scale_factors, SIGMA, RATE, method=scale_guess, recovery=SelfCalibration()
    )
    res = pipe.run(sc.t, sc.raw, sc.present)
    assert not res.events_of("recalibrated") and not res.events_of("calibrating")
    confirmed = res.first("confirmed", 0)
    assert confirmed is not None and confirmed.fault == "unknown"
    classified = res.first("classified", 0)
    assert classified is not None and classified.fault == "bias"
    np.testing.assert_array_equal(pipe.scale_factors, sc.scale_factors)
