"""On four sensors the sequential test names a scale fault from the joint fit's error range.

Four sensors have one parity dimension: every leave-one-out residual is the same scalar, so
the sensor whose window estimate lies farthest outside the healthy band is often not the
faulty one, and only the joint fit can tell them apart. A uniform scale error of all four
moves no parity, so the joint fit leaves that direction free and its minimum-norm estimate
spreads the fault over every sensor; the culprit is named when its error lies beyond its
band in every explanation that keeps the other three healthy
(`fdir.joint_scale.error_range`). Before that rule a fault of sensor 0, the one along x that
the burn measures best, was never named: the three skew sensors' leave-one-out estimates lie
farther outside their bands, and the joint fit refused any sensor that a free direction moves
(the campaign's opt-4 flights with a scale fault of sensor 0 ended UNISOLATED).
"""

from __future__ import annotations

import numpy as np
import pytest

from fdir import Pipeline, SensorArray
from fdir.methods.base import ParitySample
from fdir.methods.sequential import Sequential
from tests.fdir.helpers import RATE, SIGMA


def _flight(faulty: int | None, size: float, seed: int) -> tuple[Pipeline, np.ndarray]:
    """The campaign's exercise in short: a coast, 20 s at 2.5 g along x (3 % lateral), then
    10 s at 1.5 m/s^2 along y and along z; healthy scale spreads of 5e-5."""
    array = SensorArray.preset("opt-4")
    pipe = Pipeline(array, noise_sigma=SIGMA, rate_hz=RATE)
    rng = np.random.default_rng(seed)
    legs = [([0.0, 0.0, 0.0], 10), ([24.5, 0.6, 0.4], 20), ([0.0, 1.5, 0.0], 10), ([0, 0, 1.5], 10)]
    a = np.vstack([np.tile(leg, (int(secs * RATE), 1)) for leg, secs in legs])
    gain = 1.0 + rng.normal(0.0, 5e-5, array.n)
    if faulty is not None:
        gain[faulty] += size
    m = (a @ array.H.T) * gain + rng.normal(0.0, SIGMA, (a.shape[0], array.n))
    return pipe, m


def _verdicts(faulty: int | None, size: float, seed: int) -> list[tuple[int, ...]]:
    """The culprits named in each sample."""
    pipe, m = _flight(faulty, size, seed)
    geo = pipe.geometry.get(pipe.geometry.full_mask)
    seq = Sequential(pipe.context)
    return [
        seq.step(ParitySample.from_measurements(geo, row, k / RATE)).isolated
        for k, row in enumerate(m)
    ]


def _named(faulty: int | None, size: float, seed: int) -> set[tuple[int, ...]]:
    return {v for v in _verdicts(faulty, size, seed) if v}


@pytest.mark.parametrize("faulty", [0, 1, 2, 3])
@pytest.mark.parametrize("size", [2e-3, -2.5e-3])
def test_a_scale_fault_on_four_sensors_is_named_and_nobody_else(faulty: int, size: float) -> None:
    verdicts = _verdicts(faulty, size, seed=faulty + 1)
    assert {v for v in verdicts if v} == {(faulty,)}
    # once named it stays named (while the alarm lasts: its CUSUM may dip below h for a batch
    # as it first crosses): the leave-one-out ranking, which the best-excited sensor leads
    # whoever is faulty, must not drop a culprit the joint fit named. It did, after one batch,
    # and the Pipeline then counted an intermittent fault of one episode per 2.5 s
    first = next(k for k, v in enumerate(verdicts) if v)
    named = sum(v == (faulty,) for v in verdicts[first:])
    assert named >= 0.95 * len(verdicts[first:])


def test_a_fault_free_flight_names_nobody() -> None:
    assert _named(None, 0.0, seed=5) == set()
