"""fdir.chi2 against scipy.stats, closed forms and seeded Monte Carlo draws."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, stats

from fdir import chi2
from fdir.errors import ConfigurationError

DOFS = range(1, 9)
PROBABILITIES = (1e-9, 1e-7, 1e-5, 1e-3, 1e-2, 0.1, 0.3, 0.5)
NONCENTRALITIES = (0.0, 1e-3, 0.5, 2.0, 10.0, 40.0, 100.0, 200.0, 400.0)
#: The accuracy the module promises over these grids (relative).
RTOL = 1e-12


def _close(got: float, want: float, rtol: float = RTOL) -> bool:
    return abs(got - want) <= rtol * abs(want)


@pytest.mark.parametrize("dof", DOFS)
def test_central_quantiles_match_scipy(dof: int) -> None:
    for p in PROBABILITIES:
        assert _close(chi2.chi2_isf(p, dof), float(stats.chi2.isf(p, dof))), p
        assert _close(chi2.chi2_ppf(p, dof), float(stats.chi2.ppf(p, dof))), p


@pytest.mark.parametrize("dof", DOFS)
def test_central_tails_match_scipy(dof: int) -> None:
    # from deep in the lower tail to an upper tail of about 1e-60
    for x in np.geomspace(1e-6, 300.0, 45):
        assert _close(chi2.chi2_sf(x, dof), float(stats.chi2.sf(x, dof))), x
        assert _close(chi2.chi2_cdf(x, dof), float(stats.chi2.cdf(x, dof))), x


@pytest.mark.parametrize("dof", DOFS)
def test_noncentral_tails_match_scipy(dof: int) -> None:
    for lam in NONCENTRALITIES:
        for p in PROBABILITIES:
            # both tails at the points where each has probability p
            for x in (stats.ncx2.isf(p, dof, lam), stats.ncx2.ppf(p, dof, lam)):
                want_sf = float(stats.ncx2.sf(x, dof, lam))
                want_cdf = float(stats.ncx2.cdf(x, dof, lam))
                assert _close(chi2.ncx2_sf(x, dof, lam), want_sf), (lam, p, x)
                assert _close(chi2.ncx2_cdf(x, dof, lam), want_cdf), (lam, p, x)


def test_noncentrality_zero_is_the_central_distribution() -> None:
    for dof in DOFS:
        for x in (0.3, 4.0, 25.0):
            assert chi2.ncx2_sf(x, dof, 0.0) == chi2.chi2_sf(x, dof)
            assert chi2.ncx2_cdf(x, dof, 0.0) == chi2.chi2_cdf(x, dof)


def test_closed_forms_of_one_and_two_degrees_of_freedom() -> None:
    for x in (1e-4, 0.7, 3.0, 30.0, 200.0):
        assert _close(chi2.chi2_sf(x, 2), math.exp(-x / 2.0))
        assert _close(chi2.chi2_sf(x, 1), math.erfc(math.sqrt(x / 2.0)))
    # one dof: D = (z + m)^2 with m = sqrt(lambda); D > x when z > s - m or z < -s - m
    root2 = math.sqrt(2.0)
    for lam in (0.5, 9.0, 90.0, 400.0):
        m = math.sqrt(lam)
        for s in (m + 0.5, m + 3.0, m + 7.0):
            want = 0.5 * math.erfc((s - m) / root2) + 0.5 * math.erfc((s + m) / root2)
            assert _close(chi2.ncx2_sf(s * s, 1, lam), want), (lam, s)


@pytest.mark.parametrize(("dof", "lam"), [(1, 0.0), (3, 5.0), (6, 20.0)])
def test_tails_against_seeded_monte_carlo(dof: int, lam: float) -> None:
    rng = np.random.default_rng(16 + dof)
    trials = 200_000
    shift = np.zeros(dof)
    shift[0] = math.sqrt(lam)
    draws = np.sum((rng.standard_normal((trials, dof)) + shift) ** 2, axis=1)
    for x in (0.5 * (dof + lam), dof + lam, 2.0 * (dof + lam) + 4.0):
        p = chi2.ncx2_sf(x, dof, lam)
        halfwidth = 4.5 * math.sqrt(p * (1.0 - p) / trials)
        assert abs(float(np.mean(draws > x)) - p) < halfwidth, x
        assert chi2.ncx2_cdf(x, dof, lam) == pytest.approx(1.0 - p, rel=1e-12)


def _scipy_miss_gap(lam: float, t: float, dof: int, p_miss: float) -> float:
    return float(stats.ncx2.cdf(t, dof, lam)) - p_miss


@pytest.mark.parametrize("dof", DOFS)
def test_noncentrality_for_miss_solves_its_equation(dof: int) -> None:
    for p_fa in (1e-3, 1e-5, 1e-7):
        t = chi2.chi2_isf(p_fa, dof)
        for p_miss in (1e-3, 1e-2, 0.2):
            lam = chi2.noncentrality_for_miss(t, dof, p_miss)
            assert _close(chi2.ncx2_cdf(t, dof, lam), p_miss)
            # the same root from scipy, to the tolerance its root finder is given
            want = optimize.brentq(
                _scipy_miss_gap,
                1e-9,
                4.0 * t + 100.0,
                args=(t, dof, p_miss),
                xtol=1e-14,
                rtol=1e-13,
            )
            assert _close(lam, want, 1e-11), (p_fa, p_miss)


def test_noncentrality_for_miss_is_zero_when_the_central_test_detects() -> None:
    # at threshold 1 with one dof the central test already exceeds it with probability 0.32
    assert chi2.noncentrality_for_miss(1.0, 1, 0.9) == 0.0
    assert chi2.noncentrality_for_miss(1.0, 1, 0.6) > 0.0


def test_far_tails_use_logarithms_without_losing_accuracy() -> None:
    # x / 2 above 700, where e^(-x/2) is near the smallest double
    assert _close(chi2.chi2_sf(1450.0, 200), float(stats.chi2.sf(1450.0, 200)), 1e-11)
    assert _close(chi2.ncx2_sf(1500.0, 8, 900.0), float(stats.ncx2.sf(1500.0, 8, 900.0)), 1e-11)
    assert chi2.chi2_sf(math.inf, 3) == 0.0
    assert chi2.chi2_cdf(-1.0, 3) == 0.0
    assert chi2.ncx2_sf(0.0, 3, 4.0) == 1.0


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: chi2.chi2_sf(1.0, 0), "dof: 0"),
        (lambda: chi2.chi2_sf(1.0, chi2.MAX_DOF + 1), f"dof: {chi2.MAX_DOF + 1}"),
        (lambda: chi2.chi2_cdf(1.0, 2.5), "dof: 2.5"),  # type: ignore[arg-type]
        (lambda: chi2.chi2_sf(math.nan, 2), "x: nan"),
        (lambda: chi2.chi2_sf("a lot", 2), "x: 'a lot' is not a number"),  # type: ignore[arg-type]
        (lambda: chi2.chi2_sf(1.0, math.nan), "dof: nan"),  # type: ignore[arg-type]
        (lambda: chi2.ncx2_sf(1.0, 2, -1.0), "noncentrality: -1.0"),
        (lambda: chi2.ncx2_cdf(1.0, 2, 2e3), "noncentrality: 2000.0"),
        (lambda: chi2.chi2_isf(0.0, 2), "p: 0.0"),
        (lambda: chi2.chi2_ppf(1.0, 2), "q: 1.0"),
        (lambda: chi2.noncentrality_for_miss(0.0, 2, 1e-3), "threshold: 0.0"),
        (lambda: chi2.noncentrality_for_miss(5.0, 2, 1.5), "p_miss: 1.5"),
        (lambda: chi2.noncentrality_for_miss(5.0, 2, 1e-300), "above the limit"),
    ],
)
def test_bad_input_names_the_field_and_the_limit(call: object, field: str) -> None:
    with pytest.raises(ConfigurationError, match=field.replace(".", r"\.").replace("(", r"\(")):
        call()  # type: ignore[operator]
