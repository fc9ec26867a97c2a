"""The SelfCalibration component inside the Pipeline: API, events, Estimate, step == run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.pipeline import Pipeline
from fdir.scenario import Fault, Scenario
from fdir.selfcal import CalibrationRefused, CalibrationStatus, SelfCalConfig, SelfCalibration
from tests.fdir.helpers import RATE, SIGMA, pulsed_burn_profile

ARRAY = SensorArray.preset("seed-9")


def test_without_a_component_the_calibration_api_says_so() -> None:
    pipe = Pipeline(ARRAY, ARRAY.scale_factors, SIGMA, RATE)
    with pytest.raises(ConfigurationError, match="no recovery component"):
        pipe.open_calibration(0)
    with pytest.raises(ConfigurationError, match="no recovery component"):
        pipe.calibration_report(0)
    est = pipe.step(0.0, np.ones(ARRAY.n))
    assert est.calibration is None


def test_bad_options_and_sensors_are_rejected() -> None:
    with pytest.raises(ConfigurationError, match="check_every_s"):
        SelfCalibration(check_every_s=0.0)
    with pytest.raises(ConfigurationError, match="continuous"):
        SelfCalibration(continuous=1)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="self-calibration: not attached"):
        SelfCalibration().open_window(0)
    pipe = Pipeline(ARRAY, ARRAY.scale_factors, SIGMA, RATE, recovery=SelfCalibration())
    with pytest.raises(ConfigurationError, match="sensor: 9 outside"):
        pipe.open_calibration(9)
    with pytest.raises(CalibrationRefused, match="no calibration window is open"):
        pipe.apply_calibration(0)


def test_estimate_carries_the_calibration_status_and_events() -> None:
    scen = Scenario(ARRAY, seed=21, profile=pulsed_burn_profile())
    cal = SelfCalibration()
    pipe = Pipeline(ARRAY, scen.scale_factors, SIGMA, RATE, recovery=cal)
    events = []
    last = None
    for k in range(len(scen)):
        last = pipe.step(float(scen.t[k]), scen.raw[k], scen.present[k])
        events.extend(last.events)
    assert last is not None and isinstance(last.calibration, CalibrationStatus)
    status = last.calibration
    assert status.array is not None and status.observability is not None
    assert status.array.blocks_used > 40
    # every sensor's axis is excited by this flight: each becomes observable, once, in an event
    obs = [e for e in events if e.kind == "observability"]
    assert sorted(e.sensor for e in obs) == list(range(ARRAY.n))
    assert all(e.detail == "observable" for e in obs)
    assert status.observability.observable.all()


def test_step_and_run_give_the_same_calibration() -> None:
    scen = Scenario(
        ARRAY, seed=22, profile=pulsed_burn_profile(), faults=[Fault.scale_step(6, 20.0, 5e-3)]
    )
    one = SelfCalibration()
    p1 = Pipeline(ARRAY, scen.scale_factors, SIGMA, RATE, recovery=one)
    events = []
    for k in range(len(scen)):
        events.extend(p1.step(float(scen.t[k]), scen.raw[k], scen.present[k]).events)
    two = SelfCalibration()
    p2 = Pipeline(ARRAY, scen.scale_factors, SIGMA, RATE, recovery=two)
    res = p2.run(scen.t, scen.raw, scen.present)
    # the module's "mode" events included: after a recalibration the vectorised path reports
    # the mode change with the next sample, as step() does
    assert [(e.kind, e.sensor, e.t, e.detail) for e in events] == [
        (e.kind, e.sensor, e.t, e.detail) for e in res.events
    ]
    assert ("mode", "NOMINAL") in [(e.kind, e.detail) for e in res.events]
    assert res.events_of("recalibrated", 6)
    np.testing.assert_array_equal(p1.scale_factors, p2.scale_factors)
    a1, a2 = one.status.array, two.status.array
    assert a1 is not None and a2 is not None
    np.testing.assert_allclose(a1.scale_error, a2.scale_error, rtol=1e-9, atol=1e-12)


def test_proposals_are_events_or_applied() -> None:
    # x is 200 ppm off (below what the diagnosis calls a fault): the continuous calibration
    # proposes it (and the others their share of the anchor); with apply_proposals the
    # Pipeline adopts them ("recalibrated").
    scen = Scenario(ARRAY, seed=23, profile=pulsed_burn_profile(120.0))
    raw = scen.raw.copy()
    raw[:, 0] *= 1.0 + 200e-6
    e = scen.scale_error.copy()
    e[0] += 200e-6
    for apply in (False, True):
        cal = SelfCalibration(apply_proposals=apply)
        pipe = Pipeline(ARRAY, scen.scale_factors, SIGMA, RATE, recovery=cal)
        res = pipe.run(scen.t, raw, scen.present)
        assert not res.events_of("confirmed")
        kind = "recalibrated" if apply else "proposed"
        got = res.events_of(kind, 0)
        assert got, [(ev.kind, ev.sensor) for ev in res.events]
        first = got[0]
        truth = e + scen.drift * first.t
        truth -= truth.mean()
        std = 1.0 - first.confidence
        assert first.new / first.old - 1.0 == pytest.approx(truth[0], abs=4 * std + 5e-6)
        assert "continuous calibration" in first.detail
        if apply:
            assert pipe.scale_factors[0] == got[-1].new
            assert not res.events_of("proposed")
        else:
            assert first.size == pytest.approx(first.new / first.old - 1.0)
            assert pipe.scale_factors[0] == scen.scale_factors[0]


def test_continuous_off_still_recalibrates_failed_sensors() -> None:
    scen = Scenario(
        ARRAY, seed=24, profile=pulsed_burn_profile(), faults=[Fault.scale_step(0, 20.0, 5e-3)]
    )
    cal = SelfCalibration(continuous=False, config=SelfCalConfig(std_fraction=0.02))
    pipe = Pipeline(ARRAY, scen.scale_factors, SIGMA, RATE, recovery=cal)
    res = pipe.run(scen.t, scen.raw, scen.present)
    assert cal.array_cal is None and cal.status.array is None
    ev = res.events_of("recalibrated", 0)
    assert len(ev) == 1 and math.isfinite(ev[0].confidence)
    assert 1.0 - ev[0].confidence <= 20e-6


def test_dropouts_of_a_calibrating_sensor_are_skipped() -> None:
    # S1 fails at 20 s and drops out for 0.1 s while its window collects: the absent samples
    # (raw 0) must not enter the fit, which would then fail its relations test for minutes.
    faults = [Fault.scale_step(6, 20.0, 5e-3), Fault.dead(6, 25.0, mode="absent", end=25.1)]
    scen = Scenario(ARRAY, seed=25, profile=pulsed_burn_profile(), faults=faults)
    pipe = Pipeline(ARRAY, scen.scale_factors, SIGMA, RATE, recovery=SelfCalibration())
    res = pipe.run(scen.t, scen.raw, scen.present)
    ev = res.events_of("recalibrated", 6)
    assert len(ev) == 1 and ev[0].t < 45.0
    truth = scen.scale_factors[6] * (1.0 + scen.scale_error[6] + scen.drift[6] * ev[0].t + 5e-3)
    assert abs(ev[0].new / truth - 1.0) < 100e-6


def test_pipeline_reset_makes_the_component_forget_its_windows() -> None:
    scen = Scenario(
        ARRAY, seed=22, profile=pulsed_burn_profile(), faults=[Fault.scale_step(6, 20.0, 5e-3)]
    )
    cal = SelfCalibration()
    pipe = Pipeline(ARRAY, scen.scale_factors, SIGMA, RATE, recovery=cal)
    first = pipe.run(scen.t, scen.raw, scen.present)
    assert first.events_of("recalibrated", 6)
    # a second flight from the start, with the believed scale factors restored by hand
    pipe.set_scale_factor(6, float(scen.scale_factors[6]))
    pipe.reset()
    assert cal.pipeline is pipe
    assert cal.status.array is None and cal.status.fits == ()
    second = pipe.run(scen.t, scen.raw, scen.present)
    fresh = Pipeline(ARRAY, scen.scale_factors, SIGMA, RATE, recovery=SelfCalibration()).run(
        scen.t, scen.raw, scen.present
    )
    assert [(e.kind, e.sensor, e.t) for e in second.events] == [
        (e.kind, e.sensor, e.t) for e in fresh.events
    ]
