"""Eq. 6 self-calibration (fdir.selfcal) against brute-force least squares and statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.selfcal import (
    CalibrationRefused,
    CalibrationWindow,
    SelfCalConfig,
    SelfCalibrator,
    reference_row,
)
from tests.fdir.helpers import RATE, SIGMA, burn_flight


def _data(
    array: SensorArray,
    a: np.ndarray,
    k_true: np.ndarray,
    kh: np.ndarray,
    seed: int,
    bias: np.ndarray | None = None,
) -> np.ndarray:
    """Measurements m = f / Kh with f = K (H a) + K b + K n, shape (N, n)."""
    rng = np.random.default_rng(seed)
    f = (a @ array.H.T + rng.normal(0.0, SIGMA, (a.shape[0], array.n))) * k_true
    if bias is not None:
        f += bias * k_true
    out: np.ndarray = f / kh
    return out


def _u_f(array: SensorArray, m: np.ndarray, kh: np.ndarray, j: int) -> tuple[np.ndarray, float]:
    healthy = [i for i in range(array.n) if i != j]
    g, sigma_u = reference_row(array.H, healthy, j, SIGMA)
    return m @ g, sigma_u


def _setup(
    seed: int,
    seconds: float = 30.0,
    j: int = 0,
    step: float = 5e-3,
    **flight: float,
) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """u, raw f of sensor j, sigma_u, Kh_j, true K_j for a seed-9 flight."""
    array = SensorArray.preset("seed-9")
    rng = np.random.default_rng(seed + 1000)
    kh = rng.uniform(0.5, 2.0, array.n)
    k_true = kh * (1.0 + rng.normal(0.0, 0.0, array.n))
    k_true[j] *= 1.0 + step
    a = burn_flight(seconds, seed, **flight)
    m = _data(array, a, k_true, kh, seed)
    u, sigma_u = _u_f(array, m, kh, j)
    return u, m[:, j] * kh[j], sigma_u, float(kh[j]), float(k_true[j])


# -- the reference row -------------------------------------------------------------------


def test_reference_row_is_the_healthy_least_squares_projection() -> None:
    array = SensorArray.preset("seed-9")
    rng = np.random.default_rng(1)
    sigma = rng.uniform(1e-3, 3e-3, array.n)
    healthy = [0, 1, 3, 4, 5, 6, 8]
    g, sigma_u = reference_row(array.H, healthy, 2, sigma)
    m = rng.normal(size=(50, array.n))
    # Independent: weighted least squares by lstsq on the scaled rows.
    hg = array.H[healthy] / sigma[healthy, None]
    a_hat = np.linalg.lstsq(hg, (m[:, healthy] / sigma[healthy]).T, rcond=None)[0].T
    np.testing.assert_allclose(m @ g, a_hat @ array.H[2], rtol=1e-12, atol=1e-12)
    assert np.all(g[[2, 7]] == 0.0)
    # Monte Carlo noise of u against the reported sigma_u.
    noise = rng.normal(size=(40_000, array.n)) * sigma
    assert np.std(noise @ g) == pytest.approx(sigma_u, rel=0.02)


def test_reference_row_accepts_a_mask_and_rejects_bad_sets() -> None:
    array = SensorArray.preset("seed-9")
    mask = np.ones(array.n, dtype=bool)
    mask[4] = False
    g1, s1 = reference_row(array.H, mask, 4)
    g2, s2 = reference_row(array.H, [i for i in range(9) if i != 4], 4)
    np.testing.assert_array_equal(g1, g2)
    assert s1 == s2
    with pytest.raises(ConfigurationError, match="contains the sensor"):
        reference_row(array.H, mask, 0)
    with pytest.raises(ConfigurationError, match="do not span 3-D"):
        reference_row(array.H, [0, 1], 4)
    with pytest.raises(ConfigurationError, match="do not span 3-D"):
        reference_row(array.H, [0, 1, 6], 4)  # x, x', S1: all in the XY plane
    with pytest.raises(ConfigurationError, match="sensor: 9 outside"):
        reference_row(array.H, [0, 1, 2], 9)
    with pytest.raises(ConfigurationError, match="sigma"):
        reference_row(array.H, [0, 2, 4], 1, sigma=-1.0)
    with pytest.raises(ConfigurationError, match="healthy: expected 9 flags"):
        reference_row(array.H, np.ones(3, dtype=bool), 1)


# -- the fit against brute force -----------------------------------------------------------


@pytest.mark.parametrize("fit_bias", [False, True])
def test_fit_equals_lstsq_without_eiv(fit_bias: bool) -> None:
    u, f, sigma_u, kh, _k = _setup(seed=3)
    model = "scale+bias" if fit_bias else "scale"
    cfg = SelfCalConfig(model=model, correct_eiv=False, assumed_bias=0.0, max_window_s=1000.0)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u, cfg)
    assert cal.add_many(u, f) == u.size
    res = cal.result()
    design = np.column_stack([u, np.ones_like(u)]) if fit_bias else u[:, None]
    coef, rss, *_ = np.linalg.lstsq(design, f, rcond=None)
    assert res.k == pytest.approx(coef[0], rel=1e-11)
    expected_bias = coef[1] / coef[0] if fit_bias else 0.0
    assert res.bias == pytest.approx(expected_bias, abs=1e-11)
    dof = u.size - design.shape[1]
    s2 = rss[0] / dof
    s2_pred = coef[0] ** 2 * (SIGMA**2 + sigma_u**2)
    uu = np.sum((u - u.mean()) ** 2) if fit_bias else np.sum(u**2)
    assert res.noise_ratio == pytest.approx(math.sqrt(s2 / s2_pred), rel=1e-8)
    assert res.std_error == pytest.approx(math.sqrt(max(s2, s2_pred) / uu), rel=1e-8)
    assert res.samples == u.size
    assert res.excitation == pytest.approx(uu / RATE, rel=1e-10)


def test_eiv_correction_matches_its_formula() -> None:
    u, f, sigma_u, kh, _k = _setup(seed=4)
    cfg = SelfCalConfig(model="scale+bias", max_window_s=1000.0)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u, cfg)
    cal.add_many(u, f)
    res = cal.result()
    n = u.size
    uc, fc = u - u.mean(), f - f.mean()
    k_expected = np.sum(fc * uc) / (np.sum(uc**2) - (n - 1) * sigma_u**2)
    assert res.k == pytest.approx(k_expected, rel=1e-11)


def test_eiv_correction_removes_the_attenuation_at_low_excitation() -> None:
    # Weak excitation (rms 0.05 m/s^2) and a very noisy reference: the plain fit is biased
    # towards zero by sigma_u^2 / rms^2; the corrected one is not.
    rng = np.random.default_rng(7)
    k_true, sigma_u, n = 1.0, 0.02, 4000
    plain: list[float] = []
    corrected: list[float] = []
    for _ in range(200):
        u_true = 0.05 * np.sign(rng.normal(size=n))
        u = u_true + rng.normal(0, sigma_u, n)
        f = k_true * u_true + rng.normal(0, SIGMA, n)
        for eiv, out in ((False, plain), (True, corrected)):
            cfg = SelfCalConfig(model="scale+bias", correct_eiv=eiv)
            cal = SelfCalibrator(0, 1.0, SIGMA, sigma_u, cfg)
            cal.add_many(u, f)
            out.append(cal.result().k)
    attenuation = sigma_u**2 / (0.05**2 + sigma_u**2)
    assert np.mean(plain) == pytest.approx(1.0 - attenuation, abs=0.01)
    assert abs(np.mean(corrected) - 1.0) < 4 * np.std(corrected) / math.sqrt(200)


def test_reported_standard_error_is_honest() -> None:
    # 300 independent short windows: the z-scores of K against the truth have unit spread.
    rng = np.random.default_rng(11)
    z = []
    sigma_u = 1.2e-3
    for _ in range(300):
        u_true = rng.uniform(-1.0, 1.0, 600)
        u = u_true + rng.normal(0, sigma_u, u_true.size)
        f = 1.3 * (u_true + 0.01 + rng.normal(0, SIGMA, u_true.size))
        cal = SelfCalibrator(0, 1.3 * 0.995, SIGMA, sigma_u, SelfCalConfig(model="scale+bias"))
        cal.add_many(u, f)
        res = cal.result()
        z.append((res.k - 1.3) / res.std_error)
    assert abs(np.mean(z)) < 0.2
    assert 0.85 < np.std(z) < 1.15


def test_auto_model_takes_the_plain_fit_on_a_steady_burn() -> None:
    # u constant (a steady 20 m/s^2 burn): the bias term cannot be separated, the plain fit
    # can, with the leak of an assumed 2e-4 m/s^2 offset in its standard error.
    rng = np.random.default_rng(12)
    sigma_u = 1.2e-3
    u_true = np.full(2000, 20.0)
    u = u_true + rng.normal(0, sigma_u, u_true.size)
    f = 1.005 * (u_true + 1e-4 + rng.normal(0, SIGMA, u_true.size))
    cal = SelfCalibrator(0, 1.0, SIGMA, sigma_u)
    cal.add_many(u, f)
    res = cal.result()
    assert res.accepted and res.model == "scale"
    assert res.k == pytest.approx(1.005, abs=20e-6)
    base = cal._fit(False)  # the same fit, its leak term recomputed here by hand
    uu = np.sum(u**2) - u.size * sigma_u**2
    leak = 2e-4 * abs(np.sum(u)) / uu
    noise = math.sqrt(max(base.noise_ratio**2, 1.0) * (SIGMA**2 + sigma_u**2) / uu)
    assert res.rel_std == pytest.approx(math.hypot(noise, leak), rel=1e-6)
    assert not cal._fit(True).accepted
    # Zero-mean lateral excitation with an offset: the bias fit is the one that passes.
    u_true = 1.5 * np.sign(np.sin(np.arange(40_000) / 50.0))
    u = u_true + rng.normal(0, sigma_u, u_true.size)
    f = 1.005 * (u_true + 5e-3 + rng.normal(0, SIGMA, u_true.size))
    cal = SelfCalibrator(0, 1.0, SIGMA, sigma_u)
    cal.add_many(u, f)
    res = cal.result()
    assert res.accepted and res.model == "scale+bias"
    assert res.bias == pytest.approx(5e-3, abs=1e-4)


# -- the window ----------------------------------------------------------------------------


def test_window_is_bounded_and_forgets() -> None:
    cfg = SelfCalConfig(max_window_s=10.0, min_samples=100)  # 2000 samples, banks of 1000
    cal = SelfCalibrator(0, 1.0, SIGMA, 1e-3, cfg)
    rng = np.random.default_rng(5)
    u = 5.0 * np.sin(np.arange(5000) / 30.0)
    f1 = 1.002 * u + rng.normal(0, SIGMA, u.size)
    f2 = 1.004 * u + rng.normal(0, SIGMA, u.size)
    cal.add_many(u, f1)
    assert 1000 <= cal.samples <= 2000
    assert cal.result().k == pytest.approx(1.002, abs=1e-4)
    cal.add_many(u[:2000], f2[:2000])  # two banks later only the new scale factor remains
    assert cal.result().k == pytest.approx(1.004, abs=1e-4)
    assert 1000 <= cal.samples <= 2000
    cal.reset()
    assert cal.samples == 0


@pytest.mark.parametrize("longest_s", [10.0, 3600.0])
def test_a_scarcely_excited_axis_keeps_every_bank_until_together_they_are_enough(
    longest_s: float,
) -> None:
    # banks of 1000 samples at 1.2 m/s^2 rms: one bank gives about 59 ppm against the 25 ppm
    # limit; six of them are enough. A window that forgets (longest = the plain window) never is
    cfg = SelfCalConfig(max_window_s=10.0, min_samples=100, longest_window_s=longest_s)
    cal = SelfCalibrator(0, 1.0, SIGMA, 1e-3, cfg)
    rng = np.random.default_rng(8)
    u = 1.2 * np.sqrt(2.0) * np.sin(np.arange(9000) / 30.0)
    cal.add_many(u, 1.003 * u + rng.normal(0, SIGMA, u.size))
    res = cal.result()
    if longest_s == 3600.0:
        assert cal.samples == 9000
        assert res.accepted, res.reason
        assert res.k == pytest.approx(1.003, abs=1e-4)
    else:
        assert cal.samples <= 3000
        assert not res.accepted and res.reason.startswith("standard error")


def test_a_window_longer_than_the_longest_is_refused_with_the_limit() -> None:
    with pytest.raises(
        ConfigurationError, match=r"longest_window_s: 60.0 s must be >= max_window_s"
    ):
        SelfCalConfig(longest_window_s=60.0)


def test_non_finite_samples_are_skipped() -> None:
    cal = SelfCalibrator(0, 1.0, SIGMA, 1e-3)
    assert not cal.add(math.nan, 1.0)
    assert not cal.add(1.0, math.inf)
    assert cal.add(1.0, 1.0)
    assert cal.rejected_samples == 2 and cal.samples == 1


# -- acceptance ----------------------------------------------------------------------------


def test_scale_factor_step_is_recalibrated_and_accepted() -> None:
    u, f, sigma_u, kh, k_true = _setup(seed=21, seconds=60.0, step=5e-3)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u)
    cal.add_many(u, f)
    res = cal.result()
    assert res.accepted, res.reason
    assert res.reason == ""
    assert abs(res.k / k_true - 1.0) < 4 * res.rel_std
    assert res.rel_change == pytest.approx(5e-3, abs=1e-4)
    assert res.rel_std < 25e-6
    assert 0.9 < res.noise_ratio < 1.1


def test_lateral_sensor_needs_lateral_excitation() -> None:
    # y (index 2) with 1.5 m/s^2 pulses over 60 s: accepted; with x burns only: refused.
    u, f, sigma_u, kh, k_true = _setup(seed=22, seconds=60.0, j=2, lateral=1.5)
    cal = SelfCalibrator(2, kh, SIGMA, sigma_u)
    cal.add_many(u, f)
    res = cal.result()
    assert res.accepted, res.reason
    assert abs(res.k / k_true - 1.0) < 100e-6
    # x burns only, no lateral component at all: y sees nothing but noise.
    array = SensorArray.preset("seed-9")
    a = burn_flight(60.0, 22, lateral=0.0)
    a[:, 1:] = 0.0
    kh_all = np.ones(array.n)
    m = _data(array, a, kh_all, kh_all, 22)
    u, sigma_u = _u_f(array, m, kh_all, 2)
    cal = SelfCalibrator(2, 1.0, SIGMA, sigma_u)
    cal.add_many(u, m[:, 2] * 1.005)
    res = cal.result()
    assert not res.accepted
    assert res.reason.startswith("axis not excited")


def test_stuck_sensor_is_refused() -> None:
    u, _f, sigma_u, kh, _ = _setup(seed=23, seconds=30.0)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u)
    cal.add_many(u, np.full(u.size, 3.7))
    res = cal.result()
    assert not res.accepted and "implausible" in res.reason


def test_dead_sensor_is_refused() -> None:
    u, _f, sigma_u, kh, _ = _setup(seed=23, seconds=30.0)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u)
    cal.add_many(u, np.full(u.size, np.nan))
    res = cal.result()
    assert not res.accepted and res.samples == 0 and "samples" in res.reason


@pytest.mark.parametrize("factor", [3.0, 10.0])
def test_noisy_sensor_is_refused(factor: float) -> None:
    u, f, sigma_u, kh, _ = _setup(seed=24, seconds=30.0)
    rng = np.random.default_rng(0)
    f = f + rng.normal(0.0, factor * SIGMA * kh, f.size)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u)
    cal.add_many(u, f)
    res = cal.result()
    assert not res.accepted
    assert "relations" in res.reason or "standard error" in res.reason


def test_spiking_sensor_is_refused() -> None:
    u, f, sigma_u, kh, _ = _setup(seed=25, seconds=30.0)
    f = f.copy()
    f[::100] += 0.5 * kh  # 1 % of samples 0.5 m/s^2 off
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u)
    cal.add_many(u, f)
    res = cal.result()
    assert not res.accepted and "relations" in res.reason


def test_bias_fault_is_not_a_scale_factor_fault() -> None:
    u, f, sigma_u, kh, _ = _setup(seed=26, seconds=30.0, step=0.0)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u)
    cal.add_many(u, f + 0.05 * kh)
    res = cal.result()
    assert not res.accepted and "bias" in res.reason
    assert res.bias == pytest.approx(0.05, abs=1e-3)


def test_sign_flip_and_large_change_are_implausible() -> None:
    u, f, sigma_u, kh, _ = _setup(seed=27, seconds=30.0, step=0.0)
    for f_bad in (-f, 1.2 * f):
        cal = SelfCalibrator(0, kh, SIGMA, sigma_u)
        cal.add_many(u, f_bad)
        res = cal.result()
        assert not res.accepted and "implausible" in res.reason


def test_short_or_weak_windows_are_refused_with_reasons() -> None:
    u, f, sigma_u, kh, _ = _setup(seed=28, seconds=30.0)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u)
    cal.add_many(u[:100], f[:100])
    assert "only 100 samples" in cal.result().reason
    # A strict standard-error limit cannot be met by 30 s.
    strict = SelfCalConfig(std_fraction=1e-4)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u, strict)
    cal.add_many(u, f)
    assert cal.result().reason.startswith("standard error")
    weak = SelfCalConfig(min_excitation=1e9)
    cal = SelfCalibrator(0, kh, SIGMA, sigma_u, weak)
    cal.add_many(u, f)
    assert cal.result().reason.startswith("not enough excitation")


# -- configuration ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("rate_hz", 0.0),
        ("admissible_error", math.nan),
        ("std_fraction", -1.0),
        ("plausibility", 2.0),
        ("max_bias", 0.0),
        ("max_noise_ratio", 0.5),
        ("min_samples", 3),
        ("min_excitation_rms", -0.1),
        ("min_excitation", math.inf),
        ("max_window_s", 1.0),
        ("longest_window_s", math.nan),
        ("model", "linear"),
        ("assumed_bias", -1.0),
    ],
)
def test_config_rejects_bad_values(field: str, value: float) -> None:
    with pytest.raises(ConfigurationError, match=field):
        SelfCalConfig(**{field: value})  # type: ignore[arg-type]


def test_calibrator_rejects_bad_arguments() -> None:
    with pytest.raises(ConfigurationError, match="k_old"):
        SelfCalibrator(0, 0.0, SIGMA, 1e-3)
    with pytest.raises(ConfigurationError, match="sensor_sigma"):
        SelfCalibrator(0, 1.0, math.nan, 1e-3)
    with pytest.raises(ConfigurationError, match="reference_sigma"):
        SelfCalibrator(0, 1.0, SIGMA, -1.0)
    cal = SelfCalibrator(0, 1.0, SIGMA, 1e-3)
    with pytest.raises(ConfigurationError, match="f: expected shape"):
        cal.add_many(np.zeros(3), np.zeros(4))


# -- the manual window -----------------------------------------------------------------------


def test_manual_window_reports_and_applies_on_request_only() -> None:
    u, f, sigma_u, kh, k_true = _setup(seed=31, seconds=60.0)
    win = CalibrationWindow(SelfCalibrator(0, kh, SIGMA, sigma_u), t_open=100.0, label="x")
    assert win.is_open and win.sensor == 0
    for i in range(200):
        win.add(100.0 + i / RATE, u[i], f[i])
    early = win.report()
    assert not early.accepted
    with pytest.raises(CalibrationRefused, match="sensor x: refused: only 200 samples"):
        win.apply()
    for i in range(200, u.size):
        win.add(100.0 + i / RATE, u[i], f[i])
    assert win.duration == pytest.approx((u.size - 1) / RATE)
    rep = win.report()
    assert rep.accepted and win.is_open  # reporting applies nothing
    res = win.apply()
    assert res.k == rep.k and abs(res.k / k_true - 1) < 100e-6
    assert win.report() is res
    assert win.applied is res
    assert not win.add(1e6, 1.0, 1.0)
    with pytest.raises(CalibrationRefused, match="already applied"):
        win.apply()


def test_manual_window_force_and_no_fit() -> None:
    u, f, sigma_u, kh, _ = _setup(seed=32, seconds=3.0)
    strict = SelfCalConfig(std_fraction=1e-3)  # 1 ppm: out of reach of 3 s
    win = CalibrationWindow(SelfCalibrator(0, kh, SIGMA, sigma_u, strict), t_open=0.0)
    with pytest.raises(CalibrationRefused, match="no usable scale factor"):
        win.apply(force=True)
    for i in range(u.size):
        win.add(i / RATE, u[i], f[i])
    assert not win.report().accepted
    res = win.apply(force=True)
    assert res.k > 0 and not res.accepted
    with pytest.raises(ConfigurationError, match="t_open"):
        CalibrationWindow(SelfCalibrator(0, kh, SIGMA, sigma_u), t_open=math.nan)


# -- the reference check -----------------------------------------------------------------------


def _reference_fit(faulty_reference: bool, axes: int) -> str:
    """eq. 6 on sensor 0 of seed-9 (scale error +0.2 %) against sensors 1..8; the reason of the
    verdict ("" when accepted). ``faulty_reference`` gives sensor 3 a +0.3 % scale error."""
    from fdir.geometry import SensorArray
    from fdir.selfcal import ReferenceCheck, SelfCalConfig, SelfCalibrator, reference_row

    arr = SensorArray.preset("seed-9")
    h = arr.H
    n = arr.n
    sigma = np.full(n, 2e-3)
    ref = np.ones(n, dtype=bool)
    ref[0] = False
    g, sigma_u = reference_row(h, ref, 0, sigma)
    check = ReferenceCheck.build(h, ref, sigma)
    cal = SelfCalibrator(0, 1.0, 2e-3, sigma_u, SelfCalConfig(model="scale"))
    rng = np.random.default_rng(3)
    gain = np.ones(n)
    gain[0] += 2e-3
    if faulty_reference:
        gain[3] += 3e-3
    for k in range(4000):
        a = np.zeros(3)
        a[:axes] = (
            5.0 * np.array([np.sin(0.01 * k), np.cos(0.013 * k), np.sin(0.007 * k + 1)])[:axes]
        )
        a[0] += 12.0
        m = gain * (h @ a) + rng.normal(scale=2e-3, size=n)
        cal.add(float(g @ m), float(m[0]), check.sample(h, m))
    return cal.result().reason


def test_a_healthy_reference_under_three_axis_excitation_is_trusted() -> None:
    assert _reference_fit(False, 3) == ""


def test_a_reference_holding_a_second_fault_is_refused() -> None:
    assert "the reference set holds a fault" in _reference_fit(True, 3)


def test_a_reference_seen_along_one_axis_only_cannot_be_checked() -> None:
    assert "cannot be checked yet" in _reference_fit(True, 1)
    assert "cannot be checked yet" in _reference_fit(False, 1)


def test_reference_settings_are_validated() -> None:
    from fdir.selfcal import SelfCalConfig

    with pytest.raises(ConfigurationError, match="reference_z"):
        SelfCalConfig(reference_z=0.0)
    with pytest.raises(
        ConfigurationError, match=r"healthy_error: 0\.7 must be finite, >= 0 and < 0\.5"
    ):
        SelfCalConfig(healthy_error=0.7)
