"""Thresholds against brute-force minimisation, closed forms and Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from fdir.errors import ConfigurationError
from fdir.thresholds import (
    ThresholdSet,
    chi2_combined,
    chi2_min_error,
    chi2_neyman_pearson,
    cusum_threshold,
    gaussian_combined,
    gaussian_min_error,
    gaussian_neyman_pearson,
    noncentrality,
    per_test_false_alarm,
)


def two_sided_errors(t: np.ndarray, sigma: float, mu0: float, mu: float) -> np.ndarray:
    n = stats.norm
    p1 = n.sf((t - mu0) / sigma) + n.cdf((-t - mu0) / sigma)
    p2 = n.cdf((t - mu) / sigma) - n.cdf((-t - mu) / sigma)
    return np.asarray(p1 + p2)


@pytest.mark.parametrize(
    ("sigma", "mu", "mu0"), [(1.0, 3.0, 0.0), (0.5, 1.0, 0.0), (2e-3, 1e-2, 0.0), (1.0, 5.0, 1.5)]
)
def test_min_error_threshold_is_the_grid_minimum(sigma: float, mu: float, mu0: float) -> None:
    th = gaussian_min_error(sigma, mu, mu0)
    grid = np.linspace(mu0, mu + 6 * sigma, 200_001)
    total = two_sided_errors(grid, sigma, mu0, mu)
    assert th.p_false_alarm + th.p_missed <= total.min() + 1e-12
    assert abs(th.value - grid[np.argmin(total)]) <= 2e-4 * (mu + 6 * sigma)
    assert th.rule == "min-error"


def test_min_error_threshold_tends_to_the_midpoint_for_precise_residuals() -> None:
    th = gaussian_min_error(0.01, 1.0, 0.3)
    assert th.value == pytest.approx(0.65, abs=1e-3)
    assert th.p_false_alarm < 1e-100 or th.p_false_alarm == pytest.approx(th.p_missed, rel=1e-3)


def test_neyman_pearson_meets_its_false_alarm_probability_by_monte_carlo() -> None:
    th = gaussian_neyman_pearson(2.0, 1e-2)
    assert th.value == pytest.approx(2.0 * stats.norm.isf(5e-3))
    r = np.random.default_rng(0).normal(0.0, 2.0, 400_000)
    assert abs(np.mean(np.abs(r) > th.value) / 1e-2 - 1.0) < 0.05
    shifted = gaussian_neyman_pearson(1.0, 1e-3, shift=4.0, healthy_shift=1.0)
    r = np.random.default_rng(1).normal(1.0, 1.0, 2_000_000)
    assert abs(np.mean(np.abs(r) > shifted.value) / 1e-3 - 1.0) < 0.1
    assert math.isnan(th.p_missed)


def test_combined_takes_the_larger_and_reports_both_probabilities() -> None:
    a = gaussian_min_error(1.0, 4.0)
    b = gaussian_neyman_pearson(1.0, 1e-9)
    c = gaussian_combined(1.0, 4.0, 1e-9)
    assert c.value == max(a.value, b.value) == b.value
    assert c.p_false_alarm == pytest.approx(1e-9, rel=1e-6)
    assert c.p_missed == pytest.approx(
        two_sided_errors(np.array([c.value]), 1, 0, 4)[0] - 1e-9, rel=1e-6
    )
    loose = gaussian_combined(1.0, 20.0, 0.2)
    assert loose.value == pytest.approx(gaussian_min_error(1.0, 20.0).value)


def test_chi2_thresholds() -> None:
    th = chi2_neyman_pearson(6, 1e-6, 30.0)
    assert th.value == pytest.approx(stats.chi2.isf(1e-6, 6))
    assert th.p_missed == pytest.approx(stats.ncx2.cdf(th.value, 6, 30.0))
    me = chi2_min_error(3, 25.0)
    grid = np.linspace(0.0, 80.0, 80_001)
    total = stats.chi2.sf(grid, 3) + stats.ncx2.cdf(grid, 3, 25.0)
    assert me.p_false_alarm + me.p_missed <= total.min() + 1e-9
    both = chi2_combined(3, 1e-8, 25.0)
    assert both.value == pytest.approx(max(me.value, stats.chi2.isf(1e-8, 3)))


def test_noncentrality_for_one_dof_is_the_two_sided_normal_shift() -> None:
    # chi2(1) with non-centrality lambda is (Z + sqrt(lambda))^2: solve the normal form directly
    lam = noncentrality(1, 1e-3, 1e-3)
    t = stats.chi2.isf(1e-3, 1)
    s = math.sqrt(lam)
    missed = stats.norm.cdf(math.sqrt(t) - s) - stats.norm.cdf(-math.sqrt(t) - s)
    assert missed == pytest.approx(1e-3, rel=1e-6)
    # The references of docs/analysis.md (P_MD = 1e-3): a 4-sensor cone (one parity dimension,
    # w_jj = 1/4) and a 6-sensor dodecahedron (three, w_jj = 1/2); the reference rounds 11.35
    # to 11.4
    for dof, w, expected in [(1, 0.25, (12.8, 15.0, 16.8)), (3, 0.5, (9.8, 11.4, 12.6))]:
        got = [math.sqrt(noncentrality(dof, p, 1e-3) / w) for p in (1e-3, 1e-5, 1e-7)]
        np.testing.assert_allclose(got, expected, atol=0.06)


def test_budget_per_hour_and_cusum_level() -> None:
    assert per_test_false_alarm(0.01, 200.0) == pytest.approx(0.01 / 720_000)
    assert per_test_false_alarm(0.01, 200.0, 4000.0) == pytest.approx(0.01 / 180)
    assert cusum_threshold(0.01, 200.0) == pytest.approx(math.log(7.2e7))


def test_cusum_level_keeps_false_alarms_under_the_budget_by_simulation() -> None:
    # LLR CUSUM for a mean shift of 1 sigma on N(0, 1): increments x - 1/2
    h = cusum_threshold(3600.0 * 200.0 / 2000.0, 200.0)  # ARL bound of 2000 samples
    rng = np.random.default_rng(7)
    paths = 400
    g = np.zeros(paths)
    alarm_at = np.full(paths, -1)
    k = 0
    while (alarm_at < 0).any() and k < 200_000:
        k += 1
        g = np.maximum(0.0, g + rng.normal(size=paths) - 0.5)
        fresh = (g > h) & (alarm_at < 0)
        alarm_at[fresh] = k
    assert (alarm_at > 0).all()
    assert alarm_at.mean() >= 2000.0


def test_threshold_set() -> None:
    th = ThresholdSet.build(max_dof=6, rate_hz=200.0)
    assert len(th.chi2) == 7 and math.isnan(th.chi2_value(0))
    for k in range(1, 7):
        assert th.chi2_value(k) == pytest.approx(stats.chi2.isf(th.p_sample, k))
        assert 0.0 < th.chi2[k].p_missed < 1.0
    assert th.scale_midpoint.value == pytest.approx(6.5e-4)
    assert th.isolation_margin == pytest.approx(stats.chi2.isf(1e-3, 1))
    assert th.z_window == pytest.approx(stats.norm.isf(th.p_window / 2))


@pytest.mark.parametrize(
    ("call", "words"),
    [
        (lambda: gaussian_min_error(0.0, 1.0), ["sigma", "0.0"]),
        (lambda: gaussian_min_error(1.0, 1.0, 2.0), ["healthy_shift", "2.0"]),
        (lambda: gaussian_neyman_pearson(1.0, 1.5), ["p_false_alarm", "1.5"]),
        (lambda: chi2_neyman_pearson(0, 1e-3), ["dof", "0"]),
        (lambda: per_test_false_alarm(-1.0, 200.0), ["false_alarm_budget", "-1.0"]),
        (lambda: per_test_false_alarm(1e9, 200.0), ["false_alarm_budget", "0.5"]),
        (
            lambda: ThresholdSet.build(max_dof=6, rate_hz=200.0, healthy_scale_error=1e-2),
            ["healthy_scale_error"],
        ),
        (lambda: ThresholdSet.build(max_dof=6, rate_hz=200.0, window_s=-1.0), ["window_s"]),
    ],
)
def test_bad_arguments(call, words: list[str]) -> None:
    with pytest.raises(ConfigurationError) as info:
        call()
    for w in words:
        assert w in str(info.value)
