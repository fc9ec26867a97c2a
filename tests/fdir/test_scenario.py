"""The scenario generator: determinism, the error model, every fault type, the flight profile."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir import Scenario, SensorArray
from fdir.errors import ConfigurationError, GeometryError
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.scenario import FAULT_TYPES, ErrorModel, Fault

ARRAY = SensorArray.preset("seed-9")
CONST = FlightProfile.constant(10.0, 12.0, (0.8, 0.5, 0.3))


def test_same_seed_same_arrays_other_seed_other_arrays() -> None:
    a = Scenario(ARRAY, seed=3, duration=120.0)
    b = Scenario(ARRAY, seed=3, duration=120.0)
    c = Scenario(ARRAY, seed=4, duration=120.0)
    for name in ("t", "specific_force", "raw", "present"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.raw, c.raw)
    assert a.t.shape == (24_000,) and a.raw.shape == (24_000, 9)
    assert a.specific_force.shape == (24_000, 3) and a.present.dtype == np.bool_


@pytest.mark.slow
def test_default_flight_lasts_40_to_60_minutes_at_200_hz() -> None:
    durations = [Scenario(ARRAY, seed=s).t[-1] for s in range(3)]
    assert all(2400.0 - 0.01 <= d <= 3600.0 for d in durations)
    sc = Scenario(ARRAY, seed=0)
    np.testing.assert_allclose(np.diff(sc.t[:10]), 1 / 200.0)


def test_raw_follows_the_error_model() -> None:
    kh = np.linspace(0.5, 2.0, 9)
    model = ErrorModel(
        noise_sigma=0.0,
        scale_mean=1e-4,
        scale_sigma=5e-5,
        drift_max=1e-4,
        bias_mean=1e-3,
        bias_sigma=1e-4,
    )
    sc = Scenario(ARRAY, seed=1, profile=CONST, errors=model, scale_factors=kh)
    proj = sc.specific_force @ ARRAY.H.T
    # f = Kh ((1 + e + d t) h . a + b), computed here term by term
    expected = kh * ((1.0 + sc.scale_error + np.outer(sc.t, sc.drift)) * proj + sc.offset)
    np.testing.assert_allclose(sc.raw, expected, rtol=1e-13)
    assert np.all(np.abs(sc.drift * 3600.0) <= 1e-4)
    np.testing.assert_array_equal(sc.scale_factors, kh)


def test_noise_statistics_match_the_model() -> None:
    sc = Scenario(ARRAY, seed=2, profile=CONST, errors=ErrorModel.ideal(2e-3))
    resid = sc.raw - sc.ideal_raw()
    assert abs(resid.std() / 2e-3 - 1.0) < 0.02
    assert abs(resid.mean()) < 1e-4
    # white: neighbouring samples uncorrelated
    r = resid[:, 0]
    assert abs(np.corrcoef(r[1:], r[:-1])[0, 1]) < 0.05


def test_population_of_scale_errors_matches_N_mp_sp() -> None:
    model = ErrorModel(scale_mean=2e-4, scale_sigma=5e-5)
    short = FlightProfile.constant(0.01, 1.0)
    e = np.concatenate(
        [Scenario(ARRAY, seed=s, profile=short, errors=model).scale_error for s in range(300)]
    )
    assert abs(e.mean() - 2e-4) < 5e-6
    assert abs(e.std() / 5e-5 - 1.0) < 0.06


def quiet(faults: list[Fault], profile: FlightProfile = CONST) -> tuple[Scenario, Scenario]:
    model = ErrorModel.ideal(0.0)
    return (
        Scenario(ARRAY, seed=5, profile=profile, errors=model, faults=faults),
        Scenario(ARRAY, seed=5, profile=profile, errors=model),
    )


def window(sc: Scenario, t0: float, t1: float = math.inf) -> np.ndarray:
    return (sc.t >= t0) & (sc.t < t1)


def test_scale_step_and_ramp() -> None:
    f, g = quiet(
        [Fault.scale_step(1, 2.0, 5e-3, end=6.0), Fault.scale_ramp("S1", 3.0, 1e-3, 600.0)]
    )
    w = window(f, 2.0, 6.0)
    np.testing.assert_allclose(f.raw[w, 1], g.raw[w, 1] * 1.005, rtol=1e-12)
    np.testing.assert_array_equal(f.raw[~w, 1], g.raw[~w, 1])
    k = window(f, 3.0)
    gain = f.raw[k, 6] / g.raw[k, 6] - 1.0
    np.testing.assert_allclose(gain, 1e-3 * (f.t[k] - 3.0) / 600.0, atol=1e-12)
    others = [0, 2, 3, 4, 5, 7, 8]
    np.testing.assert_array_equal(f.raw[:, others], g.raw[:, others])


def test_bias_stuck_dead_sign() -> None:
    f, g = quiet(
        [
            Fault.bias_step(0, 1.0, 0.05),
            Fault.stuck(2, 2.0),
            Fault.stuck(3, 2.0, value=7.5),
            Fault.dead(4, 3.0, "absent"),
            Fault.dead(5, 3.0, "nan", end=4.0),
            Fault.sign_flip(8, 5.0),
        ]
    )
    np.testing.assert_allclose(f.raw[window(f, 1.0), 0] - g.raw[window(f, 1.0), 0], 0.05)
    k = f.index_at(2.0)
    assert (f.raw[k:, 2] == g.raw[k - 1, 2]).all()
    assert (f.raw[k:, 3] == 7.5).all()
    assert not f.present[window(f, 3.0), 4].any() and f.present[~window(f, 3.0), 4].all()
    assert np.isnan(f.raw[window(f, 3.0, 4.0), 5]).all()
    assert np.isfinite(f.raw[~window(f, 3.0, 4.0), 5]).all()
    np.testing.assert_array_equal(f.raw[window(f, 5.0), 8], -g.raw[window(f, 5.0), 8])


def test_noise_burst_and_spikes() -> None:
    f, g = quiet([Fault.noise_burst(6, 2.0, 8.0, 0.1), Fault.spikes(7, 1.0, 9.0, 0.4, 5.0)])
    d = f.raw[:, 6] - g.raw[:, 6]
    w = window(f, 2.0, 8.0)
    assert abs(d[w].std() / 0.1 - 1.0) < 0.05 and (d[~w] == 0).all()
    s = f.raw[:, 7] - g.raw[:, 7]
    hits = np.flatnonzero(s != 0.0)
    assert np.allclose(np.abs(s[hits]), 0.4)
    assert abs(hits.size - 5.0 * 8.0) < 4.0 * math.sqrt(40.0)
    assert (f.t[hits] >= 1.0).all() and (f.t[hits] < 9.0).all()


def test_fault_log_and_mask() -> None:
    faults = [Fault.scale_step("x'", 1.0, 1e-3, end=2.0), Fault.dead(8, 3.0)]
    sc = Scenario(ARRAY, seed=0, profile=CONST, faults=faults)
    assert [f.sensor for f in sc.faults] == [1, 8]
    assert sc.faults[0].is_scale_factor and not sc.faults[1].is_scale_factor
    mask = sc.fault_mask()
    assert mask[:, 1].sum() == 200 and mask[:, 8].sum() == len(sc) - 600
    assert not mask[:, [0, 2, 3, 4, 5, 6, 7]].any()


def test_a_fault_leaves_the_noise_of_the_scenario_unchanged() -> None:
    a = Scenario(ARRAY, seed=9, profile=CONST)
    b = Scenario(ARRAY, seed=9, profile=CONST, faults=[Fault.noise_burst(0, 1.0, 2.0, 0.1)])
    np.testing.assert_array_equal(a.raw[:, 1:], b.raw[:, 1:])


def test_every_fault_type_has_a_builder() -> None:
    built = {
        Fault.scale_step(0, 0.0, 1e-3).kind,
        Fault.scale_ramp(0, 0.0, 1e-3, 60.0).kind,
        Fault.bias_step(0, 0.0, 0.1).kind,
        Fault.stuck(0, 0.0).kind,
        Fault.dead(0, 0.0).kind,
        Fault.noise_burst(0, 0.0, 1.0, 0.1).kind,
        Fault.spikes(0, 0.0, 1.0, 0.1, 1.0).kind,
        Fault.sign_flip(0, 0.0).kind,
    }
    assert built == set(FAULT_TYPES)


# -- the flight profile -----------------------------------------------------------------------


def test_standard_profile_has_the_documents_phases() -> None:
    sc = Scenario(ARRAY, seed=7, duration=3000.0)
    kinds = {s.kind for s in sc.profile.segments}
    assert kinds == {"burn", "translation", "attitude"}
    a = sc.specific_force
    burns = [s for s in sc.profile.segments if s.kind == "burn"]
    for s in burns:
        assert 0.5 * GRAVITY <= s.magnitude <= 3.0 * GRAVITY
        assert s.direction == (1.0, 0.0, 0.0)
        assert 0.01 <= s.lateral <= 0.05
        mid = sc.index_at(s.start + s.duration / 2)
        lateral = np.hypot(a[mid, 1], a[mid, 2]) / a[mid, 0]
        assert lateral <= 0.05 + 1e-9
    for s in sc.profile.segments:
        if s.kind == "translation":
            assert s.direction[0] == 0.0 and abs(sum(s.direction)) == 1.0
            assert 0.05 <= s.magnitude <= 0.5
    coasting = np.linalg.norm(a, axis=1) < 0.05
    assert 0.3 < coasting.mean() < 0.95


def test_lever_arm_acceleration_of_an_attitude_manoeuvre() -> None:
    axis = np.array([0.2, -0.4, 1.0]) / np.linalg.norm([0.2, -0.4, 1.0])
    w_max, length = math.radians(5.0), 20.0
    arm = np.array([0.4, 0.1, -0.15])
    prof = FlightProfile(
        [Segment("attitude", 1.0, length, tuple(axis), w_max)], 25.0, lever_arm=arm, drag=0.0
    )
    t = np.linspace(0.0, 25.0, 501)
    a = prof.specific_force(t)

    # independent: angle theta(t) of a rotation about a fixed axis; the point r fixed in the
    # body has acceleration d2/dt2 of R(theta) r, evaluated by central differences and rotated
    # back into body axes
    def theta(tt: np.ndarray) -> np.ndarray:
        tau = np.clip(tt - 1.0, 0.0, length)
        return w_max * length / math.pi * (1.0 - np.cos(math.pi * tau / length))

    def rotate(th: float, v: np.ndarray) -> np.ndarray:
        k = axis
        return v * math.cos(th) + np.cross(k, v) * math.sin(th) + k * (k @ v) * (1.0 - math.cos(th))

    dt = 1e-4
    for i in range(30, 470, 37):
        ti = t[i]
        pos = [rotate(float(theta(np.array(x))), arm) for x in (ti - dt, ti, ti + dt)]
        acc_inertial = (pos[0] - 2 * pos[1] + pos[2]) / dt**2
        acc_body = rotate(-float(theta(np.array(ti))), acc_inertial)
        np.testing.assert_allclose(a[i], acc_body, atol=2e-6)


def test_constant_profile() -> None:
    prof = FlightProfile.constant(3.0, 9.0, (0.0, 3.0, 4.0))
    a = prof.specific_force(np.arange(0.0, 3.0, 0.01))
    np.testing.assert_allclose(a, np.tile([0.0, 9.0 * 0.6, 9.0 * 0.8], (300, 1)), atol=1e-12)


# -- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda: Scenario(ARRAY, seed=-1), ["seed", "-1"]),
        (lambda: Scenario(ARRAY, seed=1.5), ["seed", "1.5"]),  # type: ignore[arg-type]
        (lambda: Scenario(ARRAY, rate_hz=0.0), ["rate_hz", "0.0"]),
        (lambda: Scenario(ARRAY, duration=-3.0), ["duration", "-3.0"]),
        (lambda: Scenario(ARRAY.H), ["array"]),  # type: ignore[arg-type]
        (lambda: Scenario(ARRAY, scale_factors=[1.0] * 3), ["scale_factors", "9"]),
        (
            lambda: Scenario(ARRAY, faults=[Fault.bias_step(12, 0.0, 1.0)], profile=CONST),
            ["sensor", "12", "0..8"],
        ),
        (lambda: Fault("melt", 0, 0.0), ["kind", "melt"]),
        (lambda: Fault.scale_step(0, -1.0, 1e-3), ["start", "-1.0"]),
        (lambda: Fault.noise_burst(0, 5.0, 4.0, 0.1), ["end", "4.0"]),
        (lambda: Fault.dead(0, 0.0, "gone"), ["mode", "gone"]),
        (lambda: Fault.spikes(0, 0.0, 1.0, 0.1, 0.0), ["rate_hz", "0.0"]),
        (lambda: ErrorModel(noise_sigma=-1.0), ["noise_sigma", "-1.0"]),
        (lambda: Segment("hover", 0.0, 1.0), ["segment kind", "hover"]),
        (lambda: Segment("burn", 0.0, 0.0), ["duration", "0.0"]),
        (lambda: FlightProfile.constant(1.0, direction=(0.0, 0.0, 0.0)), ["zero length"]),
    ],
)
def test_bad_input_is_rejected_with_the_field_and_value(make, words: list[str]) -> None:
    with pytest.raises(ConfigurationError) as info:
        make()
    for word in words:
        assert word in str(info.value), (word, str(info.value))


def test_unknown_sensor_label_is_a_geometry_error() -> None:
    with pytest.raises(GeometryError, match="'q'"):
        Scenario(ARRAY, profile=CONST, faults=[Fault.bias_step("q", 0.0, 1.0)])
