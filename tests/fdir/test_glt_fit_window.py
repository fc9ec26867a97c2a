"""The GLT names a culprit only while its hypothesis fits the episode's window of samples.

Two of structural-9's three y sensors with offsets of 10 and 15 sigma: in one sample the third
y sensor, off by the opposite of their mean, explains the parity nearly as well, and the
per-sample test (which accepts a single fault when the remainder passes the detection
threshold) blames it. Over 40 samples the remainder of that wrong hypothesis, about 12.5 per
sample, cannot hide: the sensor is never confirmed and the fault is reported unisolated.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir import Pipeline, Scenario, SensorArray
from fdir.errors import ConfigurationError
from fdir.flight_profile import FlightProfile
from fdir.methods.base import ParitySample
from fdir.methods.glt import GLT
from fdir.scenario import ErrorModel, Fault
from tests.fdir.helpers import SIGMA


def _coast(preset: str, faults: list[Fault], seed: int, duration: float = 4.0) -> Scenario:
    return Scenario(
        SensorArray.preset(preset),
        seed=seed,
        profile=FlightProfile([], duration),
        faults=faults,
        errors=ErrorModel.ideal(SIGMA),
    )


def _confirmed(sc: Scenario, fit_samples: int, mean_samples: int = 100) -> list[tuple[int, float]]:
    options = {"fit_samples": fit_samples, "mean_samples": mean_samples}
    pipe = Pipeline(sc.array, noise_sigma=SIGMA, method="glt", method_options=options)
    res = pipe.run(sc.t, sc.raw, sc.present)
    return [(e.sensor, e.t) for e in res.events if e.kind == "confirmed"]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_double_fault_is_not_blamed_on_a_third_sensor(seed: int) -> None:
    faults = [Fault.bias_step("y'", 1.0, 10 * SIGMA), Fault.bias_step("y''", 1.0, 15 * SIGMA)]
    sc = _coast("structural-9", faults, seed)
    # the per-sample test alone blames y (sensor 3), which is healthy
    assert 3 in [j for j, _t in _confirmed(sc, fit_samples=1, mean_samples=1)]
    assert 3 not in [j for j, _t in _confirmed(sc, fit_samples=40, mean_samples=1)]
    assert 3 not in [j for j, _t in _confirmed(sc, fit_samples=40)]


@pytest.mark.parametrize("preset", ["seed-9", "structural-9", "opt-6"])
def test_a_single_fault_is_confirmed_once_the_window_has_tested_it(preset: str) -> None:
    sc = _coast(preset, [Fault.bias_step(2, 1.0, 12 * SIGMA)], 7)
    confirmed = _confirmed(sc, fit_samples=40)
    assert [j for j, _t in confirmed] == [2]
    delay = confirmed[0][1] - 1.0
    # not before the episode's 100th sample (99 intervals after its first, at 200 Hz: the
    # mean test's `mean_samples`), and soon after it
    assert 99 / 200.0 - 1e-9 <= delay < 1.0


def test_fit_window_options_are_validated() -> None:
    ctx = Pipeline(SensorArray.preset("seed-9")).context
    with pytest.raises(ConfigurationError, match="fit_samples: 0 is below the minimum 1"):
        GLT(ctx, {"fit_samples": 0})
    with pytest.raises(ConfigurationError, match=r"fit_level: 0\.9 is above the maximum 0\.5"):
        GLT(ctx, {"fit_level": 0.9})


@pytest.mark.parametrize("sensor", [0, 2, 4])
def test_an_offset_at_the_admissible_error_is_named_from_the_window_mean(sensor: int) -> None:
    # 5 sigma on seed-5: one sample rarely exceeds the threshold, and when it does it cannot
    # tell the culprit; the mean parity of 40 samples can
    sc = _coast("seed-5", [Fault.bias_step(sensor, 1.0, 5 * SIGMA)], 3 + sensor, 30.0)
    pipe = Pipeline(sc.array, noise_sigma=SIGMA, method="glt")
    res = pipe.run(sc.t, sc.raw, sc.present)
    confirmed = [e for e in res.events if e.kind == "confirmed"]
    assert [e.sensor for e in confirmed] == [sensor]
    # named from the window: the size is the window's mean leave-one-out offset
    assert confirmed[0].size == pytest.approx(5 * SIGMA, rel=0.3)
    # and in samples whose own statistic stayed under the threshold
    blamed = res.status[:, sensor] != 0
    quiet = res.statistic <= res.threshold
    assert (blamed & quiet).any()


def test_the_window_mean_statistics_match_a_direct_computation() -> None:
    sc = _coast("seed-6", [Fault.bias_step(1, 0.5, 6 * SIGMA)], 9)
    pipe = Pipeline(sc.array, noise_sigma=SIGMA, method="glt")
    glt = pipe.method
    assert isinstance(glt, GLT)
    geo = pipe.geometry.get(pipe.geometry.full_mask)
    start = sc.index_at(0.5)
    pipe.run(sc.t[:start], sc.raw[:start], sc.present[:start])
    k = start
    while not glt.active:
        pipe.step(sc.t[k], sc.raw[k], sc.present[k])
        k += 1
    first = k - 1
    for _ in range(39):
        pipe.step(sc.t[k], sc.raw[k], sc.present[k])
        k += 1
    n = sc.array.n
    y = (sc.raw[first:k] / pipe.scale_factors) @ geo.stack.T
    p = y[:, 3 + n : 3 + n + geo.dof]
    z = y[:, 3 + n + geo.dof :]
    pm, zs = glt._fit.means()
    np.testing.assert_allclose(pm, p.mean(axis=0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(zs, z.sum(axis=0), rtol=1e-9, atol=1e-12)
    # v_j . P = sum z_j, so |P|^2 / N >= (sum z_j)^2 / (N w_jj) (Cauchy-Schwarz)
    d_win = float(pm @ pm) * 40
    assert np.all(zs * zs * geo.inv_w / 40 <= d_win + 1e-9)


def _offset_samples(pipe: Pipeline, sizes: list[float]) -> list[bool]:
    """Noise-free samples with sensor 4 off by ``sizes[k]``; True where a quiet one blames 4."""
    glt = pipe.method
    assert isinstance(glt, GLT)
    geo = pipe.geometry.get(pipe.geometry.full_mask)
    thr = pipe.thresholds.chi2_value(geo.dof)
    out = []
    for k, b in enumerate(sizes):
        m = np.zeros(pipe.n)
        m[4] = b
        s = ParitySample.from_measurements(geo, m, k / 200.0)
        v = glt.step(s)
        quiet = bool(thr >= s.D)
        out.append(quiet and v.isolated == (4,))
    return out


def test_the_window_mean_needs_a_constant_offset_not_two_spikes() -> None:
    pipe = Pipeline(SensorArray.preset("seed-5"), noise_sigma=SIGMA, method="glt")
    w4 = float(pipe.geometry.get(pipe.geometry.full_mask).w[4])

    def per_sample(d: float) -> float:
        return SIGMA * math.sqrt(d / w4)  # the offset whose D is d

    # two spikes of D = 900 twenty samples apart: their mean over 40 samples is D_win = 90,
    # far above the threshold (36), but the samples do not scatter like noise around it
    spikes = [0.0] * 60
    spikes[0] = spikes[20] = per_sample(900.0)
    assert not any(_offset_samples(pipe, spikes))
    # a constant offset (D = 4 per sample, under the threshold) after one alarm: named by the
    # window mean in quiet samples once the window is full
    pipe.reset()
    offset = [per_sample(40.0)] + [per_sample(4.0)] * 59
    named = _offset_samples(pipe, offset)
    assert not any(named[:39]) and all(named[39:])


def test_mean_test_options_are_validated() -> None:
    ctx = Pipeline(SensorArray.preset("seed-9")).context
    with pytest.raises(ConfigurationError, match="mean_samples: 0 is below the minimum 1"):
        GLT(ctx, {"mean_samples": 0})
    with pytest.raises(ConfigurationError, match=r"mean_level: 0\.9 is above the maximum 0\.5"):
        GLT(ctx, {"mean_level": 0.9})
