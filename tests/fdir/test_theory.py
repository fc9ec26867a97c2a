"""The statistical limit (fdir.theory) against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, stats

from fdir import theory
from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.parity import parity_matrix


def _cone(n: int, half_angle_deg: float) -> SensorArray:
    az = np.radians(360.0 * np.arange(n) / n)
    c = math.radians(half_angle_deg)
    axes = np.column_stack([np.sin(c) * np.cos(az), np.sin(c) * np.sin(az), np.full(n, np.cos(c))])
    return SensorArray([f"c{i}" for i in range(n)], axes, name=f"cone-{n}")


def _dodecahedron() -> SensorArray:
    # Six axes normal to the faces of a dodecahedron: the cyclic permutations of (0, 1, phi).
    phi = (1.0 + math.sqrt(5.0)) / 2.0
    v = np.array(
        [[0, 1, phi], [0, -1, phi], [1, phi, 0], [-1, phi, 0], [phi, 0, 1], [phi, 0, -1]],
        dtype=float,
    )
    return SensorArray.from_vectors([f"d{i}" for i in range(6)], v, name="dodecahedron")


def test_per_sample_false_alarm_spends_the_budget() -> None:
    p = theory.per_sample_false_alarm(1.0, 200.0)
    assert p == pytest.approx(1.0 / 720_000.0, rel=1e-15)
    assert theory.false_alarms_per_hour(p, 200.0) == pytest.approx(1.0, rel=1e-12)
    assert theory.per_sample_false_alarm(36.0, 100.0) == pytest.approx(1e-4)


@pytest.mark.parametrize(
    ("budget", "rate"), [(0.0, 200.0), (-1.0, 200.0), (1.0, 0.0), (math.nan, 200.0), (1e9, 1.0)]
)
def test_per_sample_false_alarm_rejects_bad_input(budget: float, rate: float) -> None:
    with pytest.raises(ConfigurationError, match=r"budget_per_hour|rate_hz"):
        theory.per_sample_false_alarm(budget, rate)


def test_threshold_is_the_chi2_quantile() -> None:
    # Independent: for 2 dof the chi-square is exponential with mean 2, so t = -2 ln(P_FA).
    assert theory.chi2_threshold(1e-6, 2) == pytest.approx(-2.0 * math.log(1e-6), rel=1e-10)
    # For 1 dof the chi-square is a squared standard normal: t = z_{P/2}^2.
    z = stats.norm.isf(0.5e-5)
    assert theory.chi2_threshold(1e-5, 1) == pytest.approx(z * z, rel=1e-10)
    with pytest.raises(ConfigurationError, match="dof"):
        theory.chi2_threshold(1e-3, 0)
    with pytest.raises(ConfigurationError, match="p_fa"):
        theory.chi2_threshold(1.5, 3)


def test_detection_probability_one_dof_matches_the_normal_identity() -> None:
    # With one degree of freedom D = (z + sqrt(lambda))^2: P(D > t) is two normal tails.
    t = theory.chi2_threshold(1e-4, 1)
    w = 0.25
    sizes = np.array([0.0, 2.0, 6.0, 10.0, 14.0, 20.0])
    expected = stats.norm.sf(math.sqrt(t) - sizes * math.sqrt(w)) + stats.norm.cdf(
        -math.sqrt(t) - sizes * math.sqrt(w)
    )
    got = theory.detection_probability(sizes, w, 1, 1e-4)
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-12)
    assert got[0] == pytest.approx(1e-4, rel=1e-8)
    assert np.all(np.diff(got) > 0.0)


def test_detection_probability_against_monte_carlo_of_the_parity_test() -> None:
    # Brute force: simulate m = H a + b e_j + noise, form p = V m, count D > t.
    array = SensorArray.preset("seed-9")
    v = parity_matrix(array.H)
    rng = np.random.default_rng(20261212)
    sigma, samples, p_fa = 2e-3, 40_000, 1e-3
    t = theory.chi2_threshold(p_fa, array.n - 3)
    w = np.diag(v.T @ v)
    for j, size in [(0, 3.0), (6, 4.5), (8, 6.0)]:
        a = rng.normal(0.0, 5.0, size=(samples, 3))
        m = a @ array.H.T + rng.normal(0.0, sigma, size=(samples, array.n))
        m[:, j] += size * sigma
        p = m @ v.T
        d = np.einsum("ij,ij->i", p, p) / sigma**2
        empirical = float(np.mean(d > t))
        expected = float(theory.detection_probability([size], w[j], array.n - 3, p_fa)[0])
        assert abs(empirical - expected) <= theory.binomial_halfwidth(expected, samples) + 1e-4


def test_noncentrality_is_the_squared_parity_shift() -> None:
    array = SensorArray.preset("seed-7")
    v = parity_matrix(array.H)
    for j in range(array.n):
        shift = v[:, j] * 3.5  # p for a bias of 3.5 sigma on sensor j, in sigma units
        lam = theory.noncentrality([3.5], float(v[:, j] @ v[:, j]))[0]
        assert lam == pytest.approx(float(shift @ shift), rel=1e-12)
    with pytest.raises(ConfigurationError, match="w_jj"):
        theory.noncentrality([1.0], 1.5)


def test_minimum_detectable_bias_reference_values() -> None:
    # The independently computed references of docs/analysis.md (P_MD = 1e-3; P_FA = 1e-3,
    # 1e-5, 1e-7).
    cone = _cone(4, 54.7356103172)
    dodeca = _dodecahedron()
    for array, expected in [(cone, (12.8, 15.0, 16.8)), (dodeca, (9.8, 11.4, 12.6))]:
        w = np.diag(np.eye(array.n) - array.H @ np.linalg.solve(array.H.T @ array.H, array.H.T))
        assert np.allclose(w, w[0])  # symmetric layouts: every sensor alike
        got = [
            theory.minimum_detectable_bias(float(w[0]), array.n - 3, p, 1e-3)
            for p in (1e-3, 1e-5, 1e-7)
        ]
        np.testing.assert_allclose(got, expected, atol=0.06)


def test_required_noncentrality_solves_its_equation() -> None:
    for dof in (1, 2, 6):
        lam = theory.required_noncentrality(dof, 1e-5, 1e-2)
        t = theory.chi2_threshold(1e-5, dof)
        assert float(stats.ncx2.sf(t, dof, lam)) == pytest.approx(0.99, abs=1e-9)
    assert theory.minimum_detectable_bias(0.0, 1, 1e-3, 1e-3) == math.inf


def _scipy_required_noncentrality(dof: int, p_fa: float, p_md: float) -> float:
    """The solve as fdir.theory did it with scipy before fdir.chi2 (same tolerances)."""
    t = float(stats.chi2.isf(p_fa, dof))

    def gap(lam: float) -> float:
        return float(stats.ncx2.sf(t, dof, lam)) - (1.0 - p_md)

    hi = max(1.0, t)
    while gap(hi) < 0.0:
        hi *= 2.0
    return float(optimize.brentq(gap, 1e-12, hi, xtol=1e-12, rtol=1e-12))


@pytest.mark.parametrize("dof", range(1, 18))
def test_minimum_detectable_biases_agree_with_the_scipy_solve(dof: int) -> None:
    # every dof `accelgw analyze` meets (n = 4..20) at its three false-alarm probabilities:
    # equal well beyond the digits it prints (scipy's root is itself good to about 1e-12)
    for p_fa in (1e-3, 1e-5, 1e-7):
        assert theory.chi2_threshold(p_fa, dof) == pytest.approx(
            float(stats.chi2.isf(p_fa, dof)), rel=1e-13
        )
        want = _scipy_required_noncentrality(dof, p_fa, 1e-3)
        assert theory.required_noncentrality(dof, p_fa, 1e-3) == pytest.approx(want, rel=1e-11)


def test_scale_factor_noncentrality() -> None:
    u = np.full(200, 10.0)  # 1 g on the axis for one second at 200 Hz
    lam = theory.scale_factor_noncentrality(1e-3, u, 0.5, 2e-3)
    assert lam == pytest.approx((1e-3 * 10.0 / 2e-3) ** 2 * 0.5 * 200, rel=1e-12)


def test_detection_curve_per_layout() -> None:
    array = SensorArray.preset("seed-9")
    sizes = [0.0, 4.0, 8.0]
    curve = theory.detection_curve(array, sizes, 1e-5)
    assert curve.per_sensor.shape == (9, 3)
    assert curve.dof == 6
    w = np.diag(np.eye(9) - array.H @ np.linalg.solve(array.H.T @ array.H, array.H.T))
    np.testing.assert_allclose(curve.w_diag, w, atol=1e-12)
    np.testing.assert_allclose(curve.mean, curve.per_sensor.mean(axis=0))
    # A sensor with a larger w_jj is easier to detect.
    order = np.argsort(curve.w_diag)
    assert curve.per_sensor[order[-1], 2] >= curve.per_sensor[order[0], 2]
    sub = theory.detection_curve(array, sizes, 1e-5, sensors=[0])
    np.testing.assert_allclose(sub.mean, curve.per_sensor[0])
    with pytest.raises(ConfigurationError, match="sizes_sigma"):
        theory.detection_curve(array, [-1.0], 1e-5)
    with pytest.raises(ConfigurationError, match="sensors"):
        theory.detection_curve(array, [1.0], 1e-5, sensors=[9])
    three = SensorArray(["x", "y", "z"], np.eye(3))
    with pytest.raises(ConfigurationError, match="at least 4"):
        theory.detection_curve(three, [1.0], 1e-5)


def test_trial_budget_helpers() -> None:
    n = theory.trials_for_halfwidth(0.03, z=4.0)
    assert theory.binomial_halfwidth(0.5, n, z=4.0) <= 0.03
    assert theory.binomial_halfwidth(0.5, n - 100, z=4.0) > 0.03
