"""The sequential test names the sensor farthest outside the healthy band, not the best measured.

A healthy sensor's scale error may reach e0 (3e-4); a strong burn measures it to a few ppm, so
its plain GLR ``(e / se)^2`` grows into the thousands and outweighs a lateral sensor's real
fault seen on a weak burn. These tests build that situation on seed-9 and check the rule and
its arithmetic.
"""

from __future__ import annotations

import numpy as np
import pytest

from fdir import Pipeline, SensorArray
from fdir.methods.base import ParitySample
from fdir.methods.sequential import Sequential
from tests.fdir.helpers import RATE, SIGMA


def _samples(pipe: Pipeline, m: np.ndarray) -> list[ParitySample]:
    geo = pipe.geometry.get(pipe.geometry.full_mask)
    return [ParitySample.from_measurements(geo, row, k / RATE) for k, row in enumerate(m)]


def _burn_then_lateral() -> tuple[Pipeline, np.ndarray]:
    """20 s at 3 g along x (x's healthy error -1.3e-4), then 10 s at 1.4 m/s^2 along y + z.

    S2 (sensor 7, axis (0, 1, 1) / sqrt 2) has a scale error of 2e-3 throughout.
    """
    array = SensorArray.preset("seed-9")
    pipe = Pipeline(array, noise_sigma=SIGMA, rate_hz=RATE)
    rng = np.random.default_rng(11)
    burn = np.tile([29.4, 0.3, 0.1], (int(20 * RATE), 1))
    lateral = np.tile([0.0, 1.0, 1.0], (int(10 * RATE), 1))
    a = np.vstack([burn, lateral])
    gain = np.ones(array.n)
    gain[0] += -1.3e-4
    gain[7] += 2e-3
    m = (a @ array.H.T) * gain + rng.normal(0.0, SIGMA, (a.shape[0], array.n))
    return pipe, m


def test_the_faulty_lateral_sensor_is_named_though_a_healthy_one_is_measured_better() -> None:
    pipe, m = _burn_then_lateral()
    seq = Sequential(pipe.context)
    verdicts = [seq.step(s) for s in _samples(pipe, m)]
    named = {v.isolated for v in verdicts if v.isolated}
    assert named == {(7,)}
    _e, _se, glr = seq.estimates()
    scale, _offset = seq.excess()
    # the plain GLR would have pointed at x, whose error lies inside the healthy band
    assert int(np.argmax(glr)) == 0
    assert int(np.argmax(scale)) == 7
    assert scale[0] == 0.0


def test_excess_statistics_follow_their_definitions() -> None:
    pipe, m = _burn_then_lateral()
    seq = Sequential(pipe.context)
    for s in _samples(pipe, m[:5000]):
        seq.step(s)
    st = seq.state
    e, se, _glr = seq.estimates()
    scale, offset = seq.excess()
    e0 = seq.e0
    # ((|e| - e0)+ / se)^2, with e = A / B and se = sqrt(B2) / B
    np.testing.assert_allclose(scale, np.maximum(np.abs(e) - e0, 0.0) ** 2 / se**2, rtol=1e-9)
    # offset: b_hat = sigma Ab / Bb with standard error sigma sqrt(B2b) / Bb; the band is the
    # mean |u| a healthy scale error e0 turns into an apparent offset
    b_hat = SIGMA * st[5] / st[7]
    b_se = SIGMA * np.sqrt(st[6]) / st[7]
    band = e0 * st[8] / st[7]
    expected = np.maximum(np.abs(b_hat) - band, 0.0) ** 2 / b_se**2
    np.testing.assert_allclose(offset, expected, rtol=1e-9, atol=1e-12)
    assert (offset >= 0.0).all() and (scale >= 0.0).all()


@pytest.mark.parametrize("decimate", [1, 4])
def test_step_and_scan_keep_the_same_band_sums(decimate: int) -> None:
    from fdir.methods.base import Block

    pipe, m = _burn_then_lateral()
    one = Sequential(pipe.context, {"decimate": decimate})
    for s in _samples(pipe, m[:3000]):
        one.step(s)
    two = Sequential(pipe.context, {"decimate": decimate})
    geo = pipe.geometry.get(pipe.geometry.full_mask)
    count = 3000
    t = np.arange(count) / RATE
    block = Block.from_stack(t, m[:count], np.ones(9, dtype=bool), geo, m[:count] @ geo.stack.T)
    q, verdict = two.scan(block)
    assert q == count and verdict is None
    np.testing.assert_allclose(two.state, one.state, rtol=1e-9, atol=1e-12)


def test_window_flags_follow_their_definition() -> None:
    pipe, _m = _burn_then_lateral()
    seq = Sequential(pipe.context)
    rng = np.random.default_rng(2)
    n = 9
    b = rng.uniform(1e6, 1e9, n)
    b2 = b * rng.uniform(0.5, 1.0, n)
    a = b * rng.uniform(-3e-3, 3e-3, n)
    lk = b * rng.uniform(0.0, 2.0, n)
    b[0] = 0.0  # no information: never flagged
    flags = seq._window_flags(a, b, b2, lk)
    e1, e0 = seq.e1, seq.e0
    for j in range(n):
        if b[j] <= 0.0:
            assert not flags[j]
            continue
        e = abs(a[j]) / b[j]
        se = np.sqrt(b2[j]) / b[j]
        leak = e0 * lk[j] / b[j]
        expected = se <= (e1 - e0) / 8 and e - leak > max(0.5 * (e0 + e1), seq.z_window * se)
        assert bool(flags[j]) == expected
    # rows of windows give the same answer row by row
    rows = seq._window_flags(
        np.vstack([a, a]), np.vstack([b, b]), np.vstack([b2, b2]), np.vstack([lk, lk])
    )
    assert (rows == flags).all()


def test_a_fault_seen_only_by_the_window_is_named_on_five_or_more_sensors() -> None:
    # seed-9: 20 s at 1 g along (1, 1, 1) / sqrt 3, S3 with a scale error of 1.5e-3; every
    # sensor is excited, so the CUSUM's worst-case leak bound adds nothing for most of them
    array = SensorArray.preset("seed-9")
    pipe = Pipeline(array, noise_sigma=SIGMA, rate_hz=RATE)
    rng = np.random.default_rng(4)
    a = np.tile(np.array([1.0, 1.0, 1.0]) * 9.81 / np.sqrt(3.0), (int(20 * RATE), 1))
    gain = np.ones(array.n)
    gain[8] += 1.5e-3
    m = (a @ array.H.T) * gain + rng.normal(0.0, SIGMA, (a.shape[0], array.n))
    seq = Sequential(pipe.context)
    verdicts = [seq.step(s) for s in _samples(pipe, m)]
    named = {v.isolated for v in verdicts if v.isolated}
    assert named == {(8,)}
