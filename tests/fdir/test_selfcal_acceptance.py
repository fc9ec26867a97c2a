"""Issue 4's acceptance on seeded fdir.scenario flights through the Pipeline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.geometry import SensorArray
from fdir.pipeline import Pipeline
from fdir.scenario import ErrorModel, Fault, Scenario
from fdir.selfcal import CalibrationRefused, SelfCalConfig, SelfCalibration
from tests.fdir.helpers import RATE, SIGMA


def _burn_profile(start: float = 10.0, burn: float = 62.0, tail: float = 20.0) -> FlightProfile:
    """A 3 g burn along x with a 5 % gimbal, throttled by +-3 m/s^2 steps, and +-y / +-z
    translation pulses of 1.5 m/s^2, all every 5 s during the burn: the axis inputs vary, which
    is what tells a scale-factor fault from an offset and what calibrates a scale factor."""
    segs = [Segment("burn", start, burn, (1.0, 0.0, 0.0), 3 * GRAVITY, lateral=0.05, ramp=1.0)]
    for k in range(int(burn // 5.0)):
        sgn = 1.0 if k % 2 == 0 else -1.0
        t0 = start + 5.0 * k
        segs.append(Segment("translation", t0 + 1.0, 3.0, (sgn, 0.0, 0.0), 3.0, ramp=0.2))
        segs.append(Segment("translation", t0, 4.0, (0.0, sgn, 0.0), 1.5, ramp=0.2))
        segs.append(Segment("translation", t0 + 2.5, 4.0, (0.0, 0.0, -sgn), 1.5, ramp=0.2))
    return FlightProfile(segs, start + burn + tail)


def _alternating(t0: float, length: float, axis: int, size: float) -> list[Segment]:
    """Translation pulses along +-axis, 2.5 s each, over ``length`` seconds from t0."""
    out = []
    for k in range(int(length // 2.5)):
        d = [0.0, 0.0, 0.0]
        d[axis] = 1.0 if k % 2 == 0 else -1.0
        out.append(Segment("translation", t0 + 2.5 * k, 2.5, (d[0], d[1], d[2]), size, ramp=0.2))
    return out


def _sequenced(cycles: int, period: float = 60.0) -> FlightProfile:
    """One axis at a time, ``cycles`` times: a 15 m/s^2 x burn throttled by +-3 m/s^2, then
    +-3 m/s^2 pulses along y, then along z (each 15-20 s)."""
    segs: list[Segment] = []
    for k in range(cycles):
        o = k * period
        segs.append(Segment("burn", o + 1.0, 20.0, (1.0, 0.0, 0.0), 15.0, lateral=0.03))
        segs += _alternating(o + 1.0, 20.0, 0, 3.0)
        segs += _alternating(o + 23.0, 15.0, 1, 3.0)
        segs += _alternating(o + 40.0, 15.0, 2, 3.0)
    return FlightProfile(segs, cycles * period)


def _flights(profile: FlightProfile, count: int) -> FlightProfile:
    """The same profile ``count`` times in a row."""
    segs = [
        Segment(
            s.kind,
            s.start + k * profile.duration,
            s.duration,
            s.direction,
            s.magnitude,
            s.lateral,
            s.ramp,
            s.phase,
        )
        for k in range(count)
        for s in profile.segments
    ]
    return FlightProfile(segs, count * profile.duration)


def _true_k(scen: Scenario, j: int, t: float, steps: float) -> float:
    """The true scale factor of sensor j at time t with a total injected step ``steps``."""
    return float(scen.scale_factors[j] * (1.0 + scen.scale_error[j] + scen.drift[j] * t + steps))


def _recalibrate(array: SensorArray, scen: Scenario) -> tuple[Pipeline, object]:
    pipe = Pipeline(array, scen.scale_factors, SIGMA, RATE, recovery=SelfCalibration())
    res = pipe.run(scen.t, scen.raw, scen.present)
    return pipe, res


@pytest.mark.parametrize("sensor", ["x", "y", "z'", "S1", "S2"])
def test_scale_step_during_a_burn_is_recalibrated_within_100_ppm(sensor: str) -> None:
    array = SensorArray.preset("seed-9")
    j = array.index(sensor)
    t0 = 12.0
    scen = Scenario(array, seed=5, profile=_burn_profile(), faults=[Fault.scale_step(j, t0, 5e-3)])
    pipe, res = _recalibrate(array, scen)
    recal = res.events_of("recalibrated", j)
    assert len(recal) == 1, res.events_of("confirmed")
    ev = recal[0]
    assert ev.t - t0 <= 60.0 + 0.5  # at most 60 s of excitation
    assert abs(ev.new / _true_k(scen, j, ev.t, 5e-3) - 1.0) < 100e-6
    assert ev.old == scen.scale_factors[j]
    assert 0.99 < ev.confidence < 1.0 and "samples" in ev.detail
    # FAILED -> CALIBRATING -> OK, and the redundancy is back
    path = ("isolated", "confirmed", "calibrating", "recalibrated", "cleared", "excluded")
    kinds = [e.kind for e in res.events if e.sensor == j and e.kind in path]
    assert kinds[-3:] == ["confirmed", "calibrating", "recalibrated"]
    assert pipe.status[j] == "OK"
    assert res.fault_tolerance[-1] == res.fault_tolerance[0] == 1
    assert res.bases[-1] == res.bases[0]
    assert pipe.scale_factors[j] == ev.new
    assert res.valid[-1]


@pytest.mark.parametrize("layout", ["seed-7", "seed-8", "seed-9"])
def test_two_simultaneous_scale_faults_are_both_recalibrated(layout: str) -> None:
    array = SensorArray.preset(layout)
    a, b = 0, 2  # x and y
    faults = [Fault.scale_step(a, 12.0, 5e-3), Fault.scale_step(b, 12.0, -8e-3)]
    scen = Scenario(array, seed=6, profile=_burn_profile(), faults=faults)
    pipe, res = _recalibrate(array, scen)
    for j, step in ((a, 5e-3), (b, -8e-3)):
        recal = res.events_of("recalibrated", j)
        assert len(recal) == 1, (layout, j, [(e.kind, e.sensor) for e in res.events][:20])
        assert abs(recal[0].new / _true_k(scen, j, recal[0].t, step) - 1.0) < 100e-6
    assert pipe.status == ("OK",) * array.n


@pytest.mark.slow
@pytest.mark.parametrize(
    ("layout", "labels", "spacing"),
    [
        ("seed-6", ("x", "y", "z"), 2),
        ("seed-5", ("x", "y", "z"), 2),
        ("seed-4", ("x", "y", "x"), 3),
    ],
)
def test_successive_single_faults_keep_the_module_working(
    layout: str, labels: tuple[str, str, str], spacing: int
) -> None:
    # One fault every ``spacing`` cycles, each while its axis is excited; each must be
    # recalibrated before the next. On seed-4 a failed sensor leaves no redundancy: a lateral
    # sensor is calibrated against a three-sensor reference whose noise is 2.45 sigma, which
    # takes about two minutes of these pulses. (A fault on S during an x burn would look
    # exactly like one on x there, since S sees x / sqrt(3): the burn cannot tell them apart.)
    array = SensorArray.preset(layout)
    sensors = [array.index(label) for label in labels]
    offsets = {"x": 5.0, "y": 25.0, "z": 42.0}
    starts = [60.0 * spacing * k + offsets[label] for k, label in enumerate(labels)]
    faults = [Fault.scale_step(j, t0, 5e-3) for j, t0 in zip(sensors, starts, strict=True)]
    scen = Scenario(array, seed=7, profile=_sequenced(3 * spacing), faults=faults)
    pipe, res = _recalibrate(array, scen)
    recal = res.events_of("recalibrated")
    assert [e.sensor for e in recal] == sensors, [(e.kind, e.sensor, e.t) for e in res.events]
    for k, ev in enumerate(recal):
        assert starts[k] < ev.t < (starts[k + 1] if k + 1 < len(starts) else math.inf)
        steps = sum(
            5e-3 for j, t0 in zip(sensors, starts, strict=True) if j == ev.sensor and t0 <= ev.t
        )
        assert abs(ev.new / _true_k(scen, ev.sensor, ev.t, steps) - 1.0) < 100e-6
    assert pipe.status == ("OK",) * array.n
    assert res.valid[-1] and res.fault_tolerance[-1] == res.fault_tolerance[0]


@pytest.mark.parametrize("kind", ["stuck", "dead", "dead-nan", "noise_burst", "bias_step"])
def test_other_faults_are_never_recalibrated(kind: str) -> None:
    array = SensorArray.preset("seed-9")
    j = 0
    fault = {
        "stuck": Fault.stuck(j, 12.0),
        "dead": Fault.dead(j, 12.0),
        "dead-nan": Fault.dead(j, 12.0, mode="nan"),
        "noise_burst": Fault.noise_burst(j, 12.0, math.inf, 0.05),
        "bias_step": Fault.bias_step(j, 12.0, size=0.05),
    }[kind]
    scen = Scenario(array, seed=8, profile=_burn_profile(burn=30.0, tail=10.0), faults=[fault])
    pipe, res = _recalibrate(array, scen)
    assert not res.events_of("recalibrated", j)
    assert pipe.status[j] in ("EXCLUDED", "OFFLINE", "FAILED")
    assert pipe.scale_factors[j] == scen.scale_factors[j]


def test_an_x_only_flight_proposes_nothing_for_what_it_cannot_see() -> None:
    array = SensorArray.preset("seed-9")

    def x_only(burns: int) -> FlightProfile:
        segs = [
            Segment("burn", 10.0 + 60.0 * k, 30.0, (1.0, 0.0, 0.0), 2 * GRAVITY, ramp=1.0)
            for k in range(burns)
        ]
        return FlightProfile(segs, 60.0 * burns, drag=0.0)

    errors = ErrorModel(scale_sigma=150e-6)  # large errors: proposals would be due if seen
    scen = Scenario(array, seed=9, profile=x_only(5), errors=errors)
    cal = SelfCalibration()
    pipe = Pipeline(array, scen.scale_factors, SIGMA, RATE, recovery=cal)
    res = pipe.run(scen.t, scen.raw, scen.present)
    lateral = [array.index(s) for s in ("y", "y'", "z", "z'", "S2")]
    assert not [e for e in res.events_of("proposed") if e.sensor in lateral]
    obs = cal.status.observability
    assert obs is not None
    for j in lateral:
        assert not obs.sensors[j].observable
        assert obs.sensors[j].reason.startswith("axis not excited")
    # and the estimates say why: the lateral sensors keep their prior
    est = cal.status.array
    assert est is not None and np.all(est.scale_std[lateral] > 80e-6)
    # the operator's manual window on a lateral sensor says why it cannot succeed
    pipe.open_calibration(2, t=float(scen.t[-1]))
    more = Scenario(array, seed=10, profile=x_only(1), errors=errors)
    pipe.run(more.t + scen.t[-1] + 1.0 / RATE, more.raw, more.present)
    report = pipe.calibration_report(2)
    assert not report.accepted and report.reason.startswith("axis not excited")
    with pytest.raises(CalibrationRefused, match="axis not excited"):
        pipe.apply_calibration(2)
    assert pipe.scale_factors[2] == scen.scale_factors[2]
    pipe.close_calibration(2)
    with pytest.raises(CalibrationRefused, match="no calibration window is open"):
        pipe.calibration_report(2)


@pytest.mark.slow
def test_manual_window_applies_only_on_request() -> None:
    array = SensorArray.preset("seed-9")
    scen = Scenario(
        array, seed=11, profile=_burn_profile(), faults=[Fault.scale_step(6, 12.0, 2e-4)]
    )
    cal = SelfCalibration()
    pipe = Pipeline(array, scen.scale_factors, SIGMA, RATE, recovery=cal)
    half = len(scen) // 2
    pipe.run(scen.t[:10], scen.raw[:10], scen.present[:10])
    pipe.open_calibration(6, t=float(scen.t[9]))
    pipe.run(scen.t[10:half], scen.raw[10:half], scen.present[10:half])
    report = pipe.calibration_report(6)
    assert report.samples > 0
    assert pipe.scale_factors[6] == scen.scale_factors[6]  # nothing applied yet
    res = pipe.run(scen.t[half:], scen.raw[half:], scen.present[half:])
    report = pipe.calibration_report(6)
    assert report.accepted, report.reason
    event = pipe.apply_calibration(6, t=float(scen.t[-1]))
    assert event.kind == "recalibrated" and event.new == report.k
    assert "manual" in event.detail
    assert abs(report.k / _true_k(scen, 6, float(scen.t[-1]), 2e-4) - 1.0) < 100e-6
    assert pipe.scale_factors[6] == report.k
    assert not res.events_of("recalibrated")  # 200 ppm is below the admissible error


@pytest.mark.slow
def test_continuous_calibration_over_a_60_minute_flight() -> None:
    # The error model of docs/fdir-runtime.md (50 ppm, drifts up to 100 ppm/h) on seed-9 over
    # 60 minutes of the standard profile (burns along x, translation pulses on +-y and +-z).
    array = SensorArray.preset("seed-9")
    scen = Scenario(array, seed=9, duration=3600.0)
    cal = SelfCalibration()
    pipe = Pipeline(array, scen.scale_factors, SIGMA, RATE, recovery=cal)
    res = pipe.run(scen.t, scen.raw, scen.present)
    assert not res.events_of("confirmed"), "a false fault"
    assert pipe.status == ("OK",) * array.n
    est = cal.status.array
    assert est is not None
    truth = scen.scale_error + scen.drift * float(scen.t[-1])
    truth -= truth.mean()
    err = est.scale_error - truth
    assert np.all(np.abs(err) < 3.0 * est.scale_std), (err * 1e6, est.scale_std * 1e6)
    burn_sensors = [array.index(s) for s in ("x", "x'", "S1", "S3")]
    assert np.all(np.abs(err[burn_sensors]) < 20e-6)


@pytest.mark.parametrize("longest_s", [10.0, 600.0])
def test_a_scarcely_excited_sensor_is_recalibrated_once_its_passes_add_up(longest_s: float) -> None:
    # y under +-1 m/s^2 pulses needs about 50 s of them for the 25 ppm limit; the window is
    # 10 s while the excitation would be enough. Merging the banks that were not enough keeps
    # every pass (up to longest_window_s); a window that forgets them never gets there
    segs: list[Segment] = []
    for k in range(int(150 // 2.5)):
        sgn = 1.0 if k % 2 == 0 else -1.0
        segs.append(Segment("translation", 2.5 * k, 2.5, (0.0, sgn, 0.0), 1.0, ramp=0.2))
        segs.append(Segment("translation", 2.5 * k + 0.6, 1.2, (sgn, 0.0, 0.0), 1.0, ramp=0.2))
        segs.append(Segment("translation", 2.5 * k + 1.2, 1.2, (0.0, 0.0, sgn), 1.0, ramp=0.2))
    array = SensorArray.preset("seed-9")
    j = array.index("y")
    scen = Scenario(
        array, seed=4, profile=FlightProfile(segs, 150.0), faults=[Fault.scale_step(j, 10.0, 5e-3)]
    )
    cfg = SelfCalConfig(max_window_s=10.0, min_samples=1000, longest_window_s=longest_s)
    pipe = Pipeline(array, scen.scale_factors, SIGMA, RATE, recovery=SelfCalibration(cfg))
    res = pipe.run(scen.t, scen.raw, scen.present)
    assert [e.sensor for e in res.events_of("confirmed")] == [j]
    recal = res.events_of("recalibrated", j)
    if longest_s == 10.0:
        assert recal == [] and pipe.status[j] == "CALIBRATING"
        return
    assert len(recal) == 1 and pipe.status[j] == "OK"
    assert recal[0].t - 10.0 > 30.0  # more than three plain windows of pulses were needed
    assert abs(recal[0].new / _true_k(scen, j, recal[0].t, 5e-3) - 1.0) < 100e-6
