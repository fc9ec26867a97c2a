"""Continuous array calibration (fdir.arraycal) against brute force and on synthetic flights."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir.arraycal import ArrayCalConfig, ArrayCalibrator, ScaleFactorProposal
from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.parity import parity_matrix
from tests.fdir.helpers import RATE, SIGMA, burn_flight

ARRAY = SensorArray.preset("seed-9")
X_GROUP = [0, 1, 6, 8]  # x, x', S1, S3: the sensors that see the main-engine burns


def _long_cycle_flight(
    seconds: float, seed: int, burn: float = 20.0, lateral: float = 1.0
) -> np.ndarray:
    """(N, 3) specific force: 40 s x burns every 120 s, +-y and +-z pulses, gimbal wobble."""
    return burn_flight(
        seconds,
        seed,
        burn,
        lateral,
        period_s=120.0,
        burn_s=40.0,
        gates=((30.0, 0.8), (37.0, 0.8)),  # each lateral axis gated on a sine of its own
    )


def _measure(
    a: np.ndarray,
    seed: int,
    e0: np.ndarray,
    drift_per_s: np.ndarray | None = None,
    bias: np.ndarray | None = None,
    sigma: float | np.ndarray = SIGMA,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t (N,), m (N, n) = (1 + e(t)) H a + b + noise, and the true e(t) (N, n)."""
    rng = np.random.default_rng(seed)
    t = np.arange(a.shape[0]) / RATE
    e = np.broadcast_to(e0, (t.size, ARRAY.n)).copy()
    if drift_per_s is not None:
        e += t[:, None] * drift_per_s
    m = (1.0 + e) * (a @ ARRAY.H.T) + rng.normal(0.0, 1.0, (t.size, ARRAY.n)) * sigma
    if bias is not None:
        m += bias
    return t, m, e


def _anchored(e: np.ndarray, anchor: list[int] | None = None) -> np.ndarray:
    idx = list(range(e.shape[-1])) if anchor is None else anchor
    out: np.ndarray = e - np.mean(e[..., idx], axis=-1, keepdims=True)
    return out


# -- the maths against an independent batch solution ------------------------------------------


def test_filter_equals_batch_least_squares_with_the_prior() -> None:
    # No process noise, negligible drift prior: the Kalman filter must give the batch weighted
    # least squares of eq. (1) with the prior, built here from explicit V and diag(u) matrices.
    rng = np.random.default_rng(2)
    sigma = rng.uniform(1.5e-3, 3e-3, ARRAY.n)
    a = _long_cycle_flight(6.0, 3)[::1]
    e_true = rng.normal(0.0, 2e-4, ARRAY.n)
    b_true = rng.normal(0.0, 2e-3, ARRAY.n)
    t, m, _ = _measure(a, 4, e_true, bias=b_true, sigma=sigma)
    cfg = ArrayCalConfig(
        block_s=0.5,
        delay_blocks=0,
        prior_scale_std=1e-3,
        prior_drift_std=1e-15,
        prior_bias_std=1e-2,
        scale_noise=0.0,
        drift_noise=0.0,
        bias_noise=0.0,
        gate_z=1e6,
    )
    cal = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), sigma, cfg)
    cal.update_many(t, m)
    assert cal.blocks_used == 12
    # Batch: whitened H~, V~, u~ = H~ a_hat, C_t = [V~ diag(u~), V~ diag(1/sigma)].
    hw = ARRAY.H / sigma[:, None]
    v = parity_matrix(hw)
    mw = m / sigma
    a_hat = np.linalg.lstsq(hw, mw.T, rcond=None)[0].T
    uw = a_hat @ hw.T
    n = ARRAY.n
    info = np.diag(np.r_[np.full(n, 1e-3**-2), np.full(n, 1e-2**-2)])
    vec = np.zeros(2 * n)
    for k in range(t.size):
        c = np.hstack([v * uw[k], v / sigma])
        info += c.T @ c
        vec += c.T @ (v @ mw[k])
    x = np.linalg.solve(info, vec)
    cov = np.linalg.inv(info)
    proj = np.eye(n) - 1.0 / n
    est = cal.estimate()
    np.testing.assert_allclose(est.scale_error, proj @ x[:n], rtol=1e-6, atol=1e-10)
    std = np.sqrt(np.diag(proj @ cov[:n, :n] @ proj))
    np.testing.assert_allclose(est.scale_std, std, rtol=1e-6)
    np.testing.assert_allclose(est.bias, x[n:], rtol=1e-6, atol=1e-9)
    # and it found the truth (common mode removed) within its own standard deviation
    assert np.all(np.abs(est.scale_error - _anchored(e_true)) < 5 * est.scale_std)


def test_update_and_update_many_agree_exactly() -> None:
    a = _long_cycle_flight(40.0, 5)
    t, m, _ = _measure(a, 6, np.zeros(ARRAY.n))
    healthy = np.ones((t.size, ARRAY.n), dtype=bool)
    healthy[3000:4500, 4] = False  # z out of the set for a while
    gate = np.ones(t.size, dtype=bool)
    gate[5000:5100] = False
    m[3000:4500, 4] = np.nan  # values outside the set are ignored
    one = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    many = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    for k in range(t.size):
        one.update(float(t[k]), m[k], healthy[k], bool(gate[k]))
    many.update_many(t, m, healthy, gate)
    e1, e2 = one.estimate(), many.estimate()
    assert e1.blocks_used == e2.blocks_used > 30
    np.testing.assert_array_equal(e1.scale_error, e2.scale_error)
    np.testing.assert_array_equal(e1.scale_std, e2.scale_std)


def test_common_mode_is_invisible() -> None:
    a = _long_cycle_flight(60.0, 7)
    rng = np.random.default_rng(8)
    e = rng.normal(0.0, 1e-4, ARRAY.n)
    results = []
    for common in (0.0, 2e-3):
        t, m, _ = _measure(a, 9, e + common)
        cal = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
        cal.update_many(t, m)
        results.append(cal.estimate().scale_error)
    # The relative errors are ratios: (1 + e_i + c) / (1 + c) - 1 = e_i / (1 + c). What is left
    # of a 2000 ppm common mode is below 0.2 ppm.
    np.testing.assert_allclose(results[0], results[1] * (1.0 + 2e-3), atol=2e-7)


# -- honesty on flights ---------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12])
def test_drifting_array_is_tracked_with_honest_confidence(seed: int) -> None:
    # 30 minutes: initial errors 50 ppm, drifts up to 100 ppm/h, offsets 1 mm/s^2 (0.5 sigma).
    rng = np.random.default_rng(seed)
    e0 = rng.normal(0.0, 50e-6, ARRAY.n)
    drift = rng.uniform(-100e-6, 100e-6, ARRAY.n) / 3600.0
    bias = rng.normal(0.0, 1e-3, ARRAY.n)
    t, m, e = _measure(_long_cycle_flight(1800.0, seed), seed + 100, e0, drift, bias)
    cal = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    proposals = cal.update_many(t, m)
    est = cal.estimate()
    err = est.scale_error - _anchored(e[-1])
    assert np.all(np.abs(err) < 3 * est.scale_std), (err * 1e6, est.scale_std * 1e6)
    assert np.all(np.abs(err[X_GROUP]) < 20e-6)
    assert np.all(est.scale_std[X_GROUP] < 10e-6)
    assert est.blocks_rejected <= 1  # the tests are 5.5 sigma: a false rejection is rare
    # proposals only ever name a sensor whose error was significant then
    for prop in proposals:
        k = round(prop.t * RATE)
        truth = _anchored(e[min(k, t.size - 1)])[prop.sensor]
        assert abs(prop.rel_change - truth) < 4 * prop.rel_std + 5e-6


def test_x_only_flight_cannot_observe_the_lateral_sensors() -> None:
    a = _long_cycle_flight(600.0, 13, lateral=0.0)
    a[:, 1:] = 0.0
    rng = np.random.default_rng(14)
    e0 = rng.normal(0.0, 300e-6, ARRAY.n)  # large errors: proposals would be due if observable
    t, m, _ = _measure(a, 15, e0)
    cal = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA, ArrayCalConfig(propose_interval_s=0.0))
    proposals = cal.update_many(t, m)
    # Nothing is proposed: the lateral sensors are unseen, and so is the level of the x group
    # against them, which the anchor (mean over all nine) needs.
    assert not proposals
    est = cal.estimate()
    lateral = [2, 3, 4, 5, 7]
    assert np.all(est.scale_std[lateral] > 80e-6)  # the prior, 100 ppm * sqrt(8/9)
    assert np.all(est.scale_std[X_GROUP] > 30e-6)
    # Within the x group the relative errors are seen: a recalibration there could succeed.
    within = est.scale_error[X_GROUP] - est.scale_error[X_GROUP].mean()
    truth = e0[X_GROUP] - e0[X_GROUP].mean()
    assert np.all(np.abs(within - truth) < 10e-6)
    report = cal.observability()
    assert report.reference == tuple(X_GROUP)
    assert report.observable.tolist() == [i in X_GROUP for i in range(ARRAY.n)]
    for s in report.sensors:
        if s.sensor in lateral:
            assert s.reason.startswith("axis not excited"), s.reason
        else:
            assert s.recent_std < 5e-6


# -- faults, gating and consistency ---------------------------------------------------------


def test_scale_step_is_refused_as_a_jump_and_the_gate_protects() -> None:
    a = _long_cycle_flight(240.0, 16)
    rng = np.random.default_rng(17)
    e0 = rng.normal(0.0, 50e-6, ARRAY.n)
    t, m, _ = _measure(a, 18, e0)
    k0 = int(100.0 * RATE)
    while a[k0, 0] < 15.0:  # start the fault in a burn
        k0 += 1
    m_fault = m.copy()
    m_fault[k0:, 3] *= 1.005
    free = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    free.update_many(t, m_fault)
    assert free.blocks_rejected > 0
    assert any("jump" in r.reason for r in free.rejections)
    # With the gate closed from the step for 1 s and the sensor out of the set afterwards
    # the others are estimated as well as without the fault.
    healthy = np.ones((t.size, ARRAY.n), dtype=bool)
    healthy[k0:, 3] = False
    gate = np.ones(t.size, dtype=bool)
    gate[k0 : k0 + int(RATE)] = False
    gated = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    gated.update_many(t, m_fault, healthy, gate)
    clean = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    clean.update_many(t, m, healthy, gate)
    np.testing.assert_allclose(gated.estimate().scale_error, clean.estimate().scale_error)
    assert gated.estimate().anchor == (0, 1, 2, 4, 5, 6, 7, 8)


def test_samples_just_before_a_detection_never_reach_the_filter() -> None:
    # The fault starts 1.5 s before the gate closes: the delayed blocks hold those samples and
    # are thrown away with the gate.
    a = _long_cycle_flight(200.0, 19)
    t, m, _ = _measure(a, 20, np.zeros(ARRAY.n))
    k0 = int(150.0 * RATE)
    m_fault = m.copy()
    m_fault[k0:, 0] *= 1.002
    healthy = np.ones((t.size, ARRAY.n), dtype=bool)
    k1 = k0 + int(1.5 * RATE)
    healthy[k1:, 0] = False
    gate = np.ones(t.size, dtype=bool)
    gate[k1] = False
    cfg = ArrayCalConfig(gate_z=1e6)  # the consistency tests off: only the gate protects
    with_fault = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA, cfg)
    with_fault.update_many(t, m_fault, healthy, gate)
    without = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA, cfg)
    without.update_many(t, m, healthy, gate)
    np.testing.assert_allclose(with_fault.estimate().scale_error, without.estimate().scale_error)


def test_noise_burst_blocks_are_rejected() -> None:
    a = _long_cycle_flight(60.0, 21)
    t, m, _ = _measure(a, 22, np.zeros(ARRAY.n))
    rng = np.random.default_rng(23)
    m[4000:5000, 5] += rng.normal(0.0, 10 * SIGMA, 1000)
    cal = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    cal.update_many(t, m)
    # The five blocks that hold burst samples (20-25 s), by one test or the other.
    assert cal.blocks_rejected == 5
    assert [round(r.t) for r in cal.rejections] == [20, 21, 22, 23, 24]
    assert all("do not fit" in r.reason or "jump" in r.reason for r in cal.rejections)


def test_non_finite_values_in_the_set_reject_the_block() -> None:
    a = _long_cycle_flight(10.0, 24)
    t, m, _ = _measure(a, 25, np.zeros(ARRAY.n))
    m[500, 2] = np.inf
    cal = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    cal.update_many(t, m)
    assert cal.blocks_rejected == 1
    assert "non-finite" in cal.rejections[0].reason
    est = cal.estimate()
    assert np.all(np.isfinite(est.scale_error)) and np.all(np.isfinite(est.scale_std))


def test_too_small_a_set_learns_nothing() -> None:
    a = _long_cycle_flight(10.0, 26)
    t, m, _ = _measure(a, 27, np.zeros(ARRAY.n))
    healthy = np.zeros(ARRAY.n, dtype=bool)
    healthy[[0, 2, 4]] = True  # three sensors: no parity
    cal = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    cal.update_many(t, m, healthy)
    assert cal.blocks_used == 0


# -- proposals and changes of belief --------------------------------------------------------


@pytest.mark.slow
def test_proposal_rebase_and_rate_limit() -> None:
    # Sensor x drifted by 400 ppm. Against the anchor (mean zero over the nine) that is
    # +356 ppm for x and -44 ppm for each other sensor: the proposals say exactly that, so
    # that applying them all leaves the mean scale factor of the set where it was.
    a = _long_cycle_flight(900.0, 28)
    e0 = np.zeros(ARRAY.n)
    e0[0] = 400e-6
    t, m, _ = _measure(a, 29, e0)
    cal = ArrayCalibrator(ARRAY, np.full(ARRAY.n, 2.0), SIGMA)
    half = t.size // 2
    proposals = cal.update_many(t[:half], m[:half])
    truth = _anchored(e0)
    first: dict[int, ScaleFactorProposal] = {}
    for prop in proposals:
        assert prop.rel_change == pytest.approx(truth[prop.sensor], abs=4 * prop.rel_std + 5e-6)
        assert prop.k_new == pytest.approx(2.0 * (1.0 + prop.rel_change), rel=1e-15)
        assert prop.rel_std <= 20e-6 and abs(prop.rel_change) >= 30e-6
        if prop.sensor in first:  # rate limit: five minutes between two proposals
            assert prop.t - first[prop.sensor].t >= 300.0
        else:
            first[prop.sensor] = prop
    assert 0 in first and first[0].rel_change > 300e-6
    # The caller applies them: the raw outputs now carry the new beliefs; the estimate follows.
    ratio = np.ones(ARRAY.n)
    before = cal.estimate()
    for j, prop in first.items():
        cal.rebase(j, prop.k_new)
        ratio[j] = 2.0 / prop.k_new
    # The belief about the true scale factors is unchanged (to second order in e).
    implied = (1.0 + cal.estimate().scale_error) * cal.scale_factors / 2.0 - 1.0
    np.testing.assert_allclose(_anchored(implied), before.scale_error, atol=1e-8)
    assert cal.scale_factors.tolist() == [first[j].k_new if j in first else 2.0 for j in range(9)]
    later = cal.update_many(t[half:], m[half:] * ratio)
    assert all(abs(p.rel_change) < 60e-6 for p in later)
    est = cal.estimate()
    residual = _anchored((1.0 + e0) * 2.0 / cal.scale_factors - 1.0)
    assert np.all(np.abs(est.scale_error - residual) < 3 * est.scale_std + 1e-6)


def test_reset_sensor_returns_it_to_the_prior() -> None:
    a = _long_cycle_flight(120.0, 30)
    t, m, _ = _measure(a, 31, np.zeros(ARRAY.n))
    cal = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    cal.update_many(t, m)
    before = cal.estimate()
    assert before.scale_std[0] < 20e-6
    cal.reset_sensor(0, 1.01, scale_std=30e-6)
    after = cal.estimate()
    assert cal.scale_factors[0] == 1.01
    # e_0 - mean(e) with e_0 known to 30 ppm and the others to a few ppm: (8/9) 30 ppm.
    assert after.scale_std[0] == pytest.approx(8.0 / 9.0 * 30e-6, rel=0.05)
    assert after.scale_error[0] == pytest.approx(0.0, abs=1e-12)


def test_reset_with_reference_weights_ties_the_sensor_to_its_reference() -> None:
    # After a recalibration against x' alone (weights 1 on x'), e_x must equal e_x' plus the
    # fit's noise: their difference has the fit's spread only.
    a = _long_cycle_flight(120.0, 32)
    t, m, _ = _measure(a, 33, np.zeros(ARRAY.n))
    cal = ArrayCalibrator(ARRAY, np.ones(ARRAY.n), SIGMA)
    cal.update_many(t, m)
    weights = np.zeros(ARRAY.n)
    weights[1] = 2.0  # normalised to 1
    cal.reset_sensor(0, 1.0, scale_std=5e-6, weights=weights)
    est = cal.estimate()
    cov01 = est.scale_correlation[0, 1] * est.scale_std[0] * est.scale_std[1]
    var_diff = est.scale_std[0] ** 2 + est.scale_std[1] ** 2 - 2.0 * cov01
    assert math.sqrt(var_diff) == pytest.approx(5e-6, rel=0.05)
    assert est.scale_error[0] == pytest.approx(est.scale_error[1], abs=1e-9)
    with pytest.raises(ConfigurationError, match="weights: expected 9"):
        cal.reset_sensor(0, 1.0, weights=np.ones(3))
    with pytest.raises(ConfigurationError, match="sum to zero"):
        cal.reset_sensor(0, 1.0, weights=np.eye(9)[0])


def test_bad_input_is_rejected() -> None:
    with pytest.raises(ConfigurationError, match="scale_factors: expected 9"):
        ArrayCalibrator(ARRAY, np.ones(3), SIGMA)
    with pytest.raises(ConfigurationError, match="scale_factors"):
        ArrayCalibrator(ARRAY, -np.ones(9), SIGMA)
    with pytest.raises(ConfigurationError, match="noise_sigma"):
        ArrayCalibrator(ARRAY, np.ones(9), 0.0)
    with pytest.raises(ConfigurationError, match="block_s"):
        ArrayCalConfig(block_s=0.01)
    with pytest.raises(ConfigurationError, match="delay_blocks"):
        ArrayCalConfig(delay_blocks=-1)
    with pytest.raises(ConfigurationError, match="prior_scale_std"):
        ArrayCalConfig(prior_scale_std=math.nan)
    with pytest.raises(ConfigurationError, match="gate_z"):
        ArrayCalConfig(gate_z=0.0)
    cal = ArrayCalibrator(ARRAY, np.ones(9), SIGMA)
    with pytest.raises(ConfigurationError, match=r"m: expected shape \(2, 9\)"):
        cal.update_many([0.0, 0.005], np.zeros((2, 8)))
    with pytest.raises(ConfigurationError, match="gate: expected shape"):
        cal.update_many([0.0], np.zeros((1, 9)), gate=[True, False])
    with pytest.raises(ConfigurationError, match="sensor: 9 outside"):
        cal.rebase(9, 1.0)
    with pytest.raises(ConfigurationError, match="k_new"):
        cal.rebase(0, 0.0)
    with pytest.raises(ConfigurationError, match="scale_std"):
        cal.reset_sensor(0, 1.0, scale_std=-1.0)
