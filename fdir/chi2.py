"""Central and non-central chi-square distribution functions in plain Python (no scipy).

`accelgw analyze` prints minimum detectable biases, which need the chi-square quantile and the
non-centrality at which the non-central chi-square reaches a miss probability. Loading
scipy.stats for those few numbers takes several times longer than the rest of the command,
so they are computed here with the standard library's ``math`` only.

Method
------
Write ``a = dof / 2`` and ``y = x / 2``; the chi-square tail ``sf(x; dof)`` is the regularised
upper incomplete gamma function ``Q(a, y)`` and the distribution function ``cdf = P(a, y)``.

- Central, integer degrees of freedom: ``Q`` is a finite sum of positive terms. For even dof,
  ``Q(m, y) = e^-y sum_{i<m} y^i / i!``; for odd dof, ``Q(m + 1/2, y) = erfc(sqrt y) +
  e^-y sum_{i<m} y^(i+1/2) / Gamma(i + 3/2)``. No cancellation, so the tail is accurate to a
  few rounding errors however small it is. The lower tail ``P`` is taken from its power series
  ``P(a, y) = y^a e^-y / Gamma(a + 1) sum_n y^n / ((a + 1) ... (a + n))`` where it is below
  about one half (``y < a + 1``), and as ``1 - Q`` elsewhere.
- Non-central, non-centrality ``lambda``: the Poisson mixture ``sum_j w_j F(x; dof + 2j)`` with
  ``w_j = e^-mu mu^j / j!``, ``mu = lambda / 2``. Along j the central terms follow
  ``Q(a + j + 1, y) = Q(a + j, y) + g_j`` with ``g_j = y^(a+j) e^-y / Gamma(a + j + 1)``, so the
  upper tail is summed upward from j = 0 (each step adds a positive term) and the lower tail
  downward from a last index J (each step adds a positive term again). The sum stops where a
  bound on everything left out is below 1e-17 of the sum: ``sum_{i>J} w_i <= w_(J+1) /
  (1 - mu / (J + 2))`` (the weights fall faster than a geometric series past the mode), and the
  left-out central factors are at most 1 (upper tail) or at most the last one (lower tail,
  which falls with j). The tail on the far side of the mean ``dof + lambda`` from x is summed
  (the upper one for x beyond the mean), and the other is its complement.
- Quantiles and the non-centrality solve: a bracketing root finder (Brent's method: inverse
  quadratic or secant steps, falling back to bisection whenever a step leaves the bracket or
  shrinks it too slowly) on the logarithm of the relevant tail, run to a bracket of a few units
  in the last place.

Accuracy: tests/fdir/test_chi2.py holds every function to 1e-12 relative of scipy.stats for
dof 1..8, non-centralities 0..400 and both tails at probabilities 1e-9..0.5 (the largest
difference there is about 5e-14), and to closed forms for one and two degrees of freedom.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from fdir.errors import ConfigurationError

#: Largest degrees of freedom accepted (the finite sums have dof / 2 terms).
MAX_DOF = 200
#: Largest non-centrality accepted: ``e^-(lambda/2)`` stays a normal double and the mixture
#: sums a few hundred terms at most.
MAX_NONCENTRALITY = 1000.0
#: Above this half-argument ``e^-y`` approaches the smallest double, so terms are formed in
#: logarithms instead (a little less accurate: the exponent's rounding error grows with y).
_LOG_FORM_ABOVE = 700.0
#: Logarithm of the smallest positive double (a tail that underflowed).
_LOG_TINY = math.log(5e-324)
#: A truncated sum stops when what it leaves out is below this fraction of it.
_TRUNCATION = 1e-17
#: Iterations of the root finder: far more than the ~60 bisections a double can take.
_MAX_ITERATIONS = 200


# -- input checks ------------------------------------------------------------------------------


def _as_float(name: str, value: float) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name}: {value!r} is not a number") from None


def _check_dof(dof: int) -> int:
    v = _as_float("dof", dof)
    if isinstance(dof, bool) or not v.is_integer() or not 1 <= v <= MAX_DOF:
        raise ConfigurationError(f"dof: {dof!r} must be an integer in 1..{MAX_DOF}")
    return int(v)


def _check_x(x: float) -> float:
    v = _as_float("x", x)
    if math.isnan(v) or v == -math.inf:
        raise ConfigurationError(f"x: {x!r} must be a number > -inf (the chi-square argument)")
    return v


def _check_noncentrality(nc: float) -> float:
    v = _as_float("noncentrality", nc)
    if not math.isfinite(v) or not 0.0 <= v <= MAX_NONCENTRALITY:
        raise ConfigurationError(f"noncentrality: {nc!r} must lie in [0, {MAX_NONCENTRALITY:g}]")
    return v


def _check_probability(name: str, p: float) -> float:
    v = _as_float(name, p)
    if not math.isfinite(v) or not 0.0 < v < 1.0:
        raise ConfigurationError(f"{name}: {p!r} must be a probability in (0, 1)")
    return v


# -- the regularised incomplete gamma function for half-integer shapes --------------------------


def _gamma_term(a: float, y: float) -> float:
    """``y^a e^-y / Gamma(a + 1)``: the step from ``Q(a, y)`` to ``Q(a + 1, y)``."""
    if y <= 0.0:
        return 0.0
    if y < _LOG_FORM_ABOVE and a <= 170.0:
        return math.exp(-y) * math.pow(y, a) / math.gamma(a + 1.0)
    return math.exp(a * math.log(y) - y - math.lgamma(a + 1.0))


def _upper_gamma(dof: int, y: float) -> float:
    """``Q(dof / 2, y)`` by its finite sum (positive terms only)."""
    if y <= 0.0:
        return 1.0
    half, odd = divmod(dof, 2)
    if odd:
        total = math.erfc(math.sqrt(y))
        shape = 0.5  # terms y^(i + 1/2) e^-y / Gamma(i + 3/2), i < half
        count = half
    else:
        total = 0.0
        shape = 0.0  # terms y^i e^-y / i!, i < half
        count = half
    if count == 0:
        return total
    if y < _LOG_FORM_ABOVE:
        term = _gamma_term(shape, y)
        for i in range(count):
            total += term
            term *= y / (shape + i + 1.0)
        return total
    for i in range(count):
        total += _gamma_term(shape + i, y)
    return total


def _lower_gamma_series(a: float, y: float, prefactor: float) -> float:
    """``P(a, y) = prefactor * sum_n y^n / ((a + 1) ... (a + n))``, prefactor ``y^a e^-y /
    Gamma(a + 1)``; converges for every y, quickly when ``y`` is below ``a + 1``."""
    if prefactor == 0.0:
        return 0.0
    total = 0.0
    term = 1.0
    n = 0
    while True:
        total += term
        n += 1
        ratio = y / (a + n)
        term *= ratio
        # the terms past this one fall at least geometrically with ratio y / (a + n + 1)
        next_ratio = y / (a + n + 1.0)
        if next_ratio < 1.0 and term / (1.0 - next_ratio) <= _TRUNCATION * total:
            total += term
            break
    return prefactor * total


def _lower_gamma(dof: int, y: float) -> float:
    """``P(dof / 2, y)``: the series below the bulk, the complement of ``Q`` above it."""
    if y <= 0.0:
        return 0.0
    a = dof / 2.0
    if y < a + 1.0:
        return _lower_gamma_series(a, y, _gamma_term(a, y))
    return 1.0 - _upper_gamma(dof, y)


# -- central chi-square ------------------------------------------------------------------------


def chi2_sf(x: float, dof: int) -> float:
    """Upper tail ``P(chi2(dof) > x)``.

    Parameters
    ----------
    x : float
        Argument (values <= 0 give 1).
    dof : int
        Degrees of freedom, 1..MAX_DOF.
    """
    k = _check_dof(dof)
    v = _check_x(x)
    if v == math.inf:
        return 0.0
    return _upper_gamma(k, v / 2.0)


def chi2_cdf(x: float, dof: int) -> float:
    """Distribution function ``P(chi2(dof) <= x)`` (values <= 0 give 0)."""
    k = _check_dof(dof)
    v = _check_x(x)
    if v == math.inf:
        return 1.0
    return _lower_gamma(k, v / 2.0)


def _quantile(dof: int, lower: float, upper: float) -> float:
    """x with ``cdf(x) = lower`` and ``sf(x) = upper`` (``lower + upper = 1``; the smaller one is
    the one solved for, on a logarithmic scale where the tail is nearly linear in x)."""
    if upper <= 0.5:
        target = math.log(upper)

        def gap(x: float) -> float:
            return _log(_upper_gamma(dof, x / 2.0)) - target  # falls with x

    else:
        target = math.log(lower)

        def gap(x: float) -> float:
            return target - _log(_lower_gamma(dof, x / 2.0))  # falls with x

    # a bracket from the mean outward, so that neither end sits where a tail is exactly 0 or 1
    lo = hi = float(dof)
    if gap(lo) > 0.0:
        hi = 2.0 * lo
        while gap(hi) > 0.0:
            lo, hi = hi, 2.0 * hi
    else:
        lo = hi / 2.0
        while gap(lo) <= 0.0:
            lo, hi = lo / 2.0, lo
    return _bracketed_root(gap, lo, hi)


def chi2_isf(p: float, dof: int) -> float:
    """x with ``P(chi2(dof) > x) = p``: the threshold of a test with false-alarm probability p.

    Parameters
    ----------
    p : float
        Upper-tail probability in (0, 1).
    dof : int
        Degrees of freedom, 1..MAX_DOF.
    """
    k = _check_dof(dof)
    q = _check_probability("p", p)
    return _quantile(k, 1.0 - q, q)


def chi2_ppf(q: float, dof: int) -> float:
    """x with ``P(chi2(dof) <= x) = q`` (the inverse of `chi2_cdf`)."""
    k = _check_dof(dof)
    v = _check_probability("q", q)
    return _quantile(k, v, 1.0 - v)


# -- non-central chi-square --------------------------------------------------------------------


def _poisson_tail_bound(weight_next: float, mu: float, j_next: int) -> float:
    """Bound on ``sum_{i >= j_next} w_i`` given ``w_(j_next)``, valid once ``j_next > mu``:
    each weight is at most ``mu / (j_next + 1)`` times the one before."""
    ratio = mu / (j_next + 1.0)
    return weight_next / (1.0 - ratio)


def _gamma_steps(a: float, y: float, count: int) -> list[float]:
    """``g_j = y^(a+j) e^-y / Gamma(a + j + 1)`` for j < count."""
    if y < _LOG_FORM_ABOVE and a <= 170.0:
        out = []
        g = _gamma_term(a, y)
        for j in range(count):
            out.append(g)
            g *= y / (a + j + 1.0)
        return out
    return [_gamma_term(a + j, y) for j in range(count)]


def _nc_upper(dof: int, y: float, mu: float) -> float:
    """``sum_j w_j Q(a + j, y)``, upward from j = 0 until the left-out weight is negligible."""
    a = dof / 2.0
    upper = _upper_gamma(dof, y)
    log_form = y >= _LOG_FORM_ABOVE
    weight = math.exp(-mu)
    step = _gamma_term(a, y)
    total = 0.0
    j = 0
    while True:
        total += weight * upper
        upper += step
        weight *= mu / (j + 1.0)
        j += 1
        step = _gamma_term(a + j, y) if log_form else step * y / (a + j)
        if j > mu and _poisson_tail_bound(weight, mu, j) <= _TRUNCATION * total:
            return min(total, 1.0)
        if weight == 0.0:
            return min(total, 1.0)


def _nc_lower(dof: int, y: float, mu: float) -> float:
    """``sum_j w_j P(a + j, y)``, downward from an index J past which the rest is negligible."""
    a = dof / 2.0
    last = int(mu + 10.0 * math.sqrt(mu) + 20.0)
    while True:
        weights = [math.exp(-mu)]
        for j in range(last + 1):
            weights.append(weights[-1] * mu / (j + 1.0))
        steps = _gamma_steps(a, y, last + 1)
        lower = _lower_gamma_series(a + last, y, steps[last])
        left_out = lower * _poisson_tail_bound(weights[last + 1], mu, last + 1)
        total = 0.0
        for j in range(last, -1, -1):
            total += weights[j] * lower
            if j > 0:
                lower += steps[j - 1]
        if left_out <= _TRUNCATION * total or left_out == 0.0:
            return min(total, 1.0)
        last *= 2


def ncx2_sf(x: float, dof: int, noncentrality: float) -> float:
    """Upper tail ``P(chi2'(dof, lambda) > x)`` of the non-central chi-square.

    Parameters
    ----------
    x : float
        Argument (values <= 0 give 1).
    dof : int
        Degrees of freedom, 1..MAX_DOF.
    noncentrality : float
        ``lambda`` in [0, MAX_NONCENTRALITY]; 0 is the central distribution.
    """
    k = _check_dof(dof)
    v = _check_x(x)
    lam = _check_noncentrality(noncentrality)
    if v <= 0.0:
        return 1.0
    if v == math.inf:
        return 0.0
    if lam == 0.0:
        return _upper_gamma(k, v / 2.0)
    if v > k + lam:  # beyond the mean: the upper tail is the smaller one
        return _nc_upper(k, v / 2.0, lam / 2.0)
    return 1.0 - _nc_lower(k, v / 2.0, lam / 2.0)


def ncx2_cdf(x: float, dof: int, noncentrality: float) -> float:
    """Distribution function ``P(chi2'(dof, lambda) <= x)`` (see `ncx2_sf`)."""
    k = _check_dof(dof)
    v = _check_x(x)
    lam = _check_noncentrality(noncentrality)
    if v <= 0.0:
        return 0.0
    if v == math.inf:
        return 1.0
    if lam == 0.0:
        return _lower_gamma(k, v / 2.0)
    if v > k + lam:
        return 1.0 - _nc_upper(k, v / 2.0, lam / 2.0)
    return _nc_lower(k, v / 2.0, lam / 2.0)


def noncentrality_for_miss(threshold: float, dof: int, p_miss: float) -> float:
    """Smallest ``lambda`` with ``P(chi2'(dof, lambda) <= threshold) <= p_miss``.

    The test ``D > threshold`` then detects with probability ``1 - p_miss``. Zero when the
    central distribution already misses no more often than that.

    Parameters
    ----------
    threshold : float
        Test threshold, > 0.
    dof : int
        Degrees of freedom, 1..MAX_DOF.
    p_miss : float
        Missed-detection probability in (0, 1).

    Raises
    ------
    ConfigurationError
        For bad input, or when the answer exceeds MAX_NONCENTRALITY.
    """
    k = _check_dof(dof)
    t = _as_float("threshold", threshold)
    if not math.isfinite(t) or t <= 0.0:
        raise ConfigurationError(f"threshold: {threshold!r} must be finite and > 0")
    miss = _check_probability("p_miss", p_miss)
    target = math.log(miss)

    def gap(lam: float) -> float:
        # the miss probability falls as lambda grows
        return _log(ncx2_cdf(t, k, lam)) - target

    if gap(0.0) <= 0.0:
        return 0.0
    lo, hi = 0.0, min(max(1.0, t), MAX_NONCENTRALITY)
    while gap(hi) > 0.0:
        if hi >= MAX_NONCENTRALITY:
            raise ConfigurationError(
                f"p_miss: {p_miss!r} at threshold {t:g} with {k} dof needs a non-centrality "
                f"above the limit {MAX_NONCENTRALITY:g}"
            )
        lo, hi = hi, min(2.0 * hi, MAX_NONCENTRALITY)
    return _bracketed_root(gap, lo, hi)


# -- the root finder ---------------------------------------------------------------------------


def _log(p: float) -> float:
    """``log p``, with a tail that underflowed to 0 held at the log of the smallest double so
    that the root finder never interpolates through an infinity."""
    return math.log(p) if p > 0.0 else _LOG_TINY


def _bracketed_root(f: Callable[[float], float], lo: float, hi: float) -> float:
    """Root of a falling ``f`` with ``f(lo) > 0 >= f(hi)`` by Brent's method.

    Keeps a bracket ``[b, c]`` with a sign change and the previous iterate; tries inverse
    quadratic interpolation (secant when only two points differ) and takes it only when it
    lands well inside the bracket and shrinks the step at least by half every two steps,
    otherwise bisects. Stops when the bracket is a few units in the last place wide.
    """
    a, fa = lo, f(lo)
    b, fb = hi, f(hi)
    if fb == 0.0:
        return b
    c, fc = a, fa
    step = previous_step = b - a
    for _ in range(_MAX_ITERATIONS):
        if (fb > 0.0) == (fc > 0.0):  # keep the sign change between b and c
            c, fc = a, fa
            step = previous_step = b - a
        if abs(fc) < abs(fb):  # b is the best estimate
            a, b, c = b, c, b
            fa, fb, fc = fb, fc, fb
        tolerance = 2.0 * 2.220446049250313e-16 * abs(b) + 1e-300
        half = (c - b) / 2.0
        if abs(half) <= tolerance or fb == 0.0:
            return b
        if abs(previous_step) >= tolerance and abs(fa) > abs(fb):
            s = fb / fa
            if a == c:  # secant
                p = 2.0 * half * s
                q = 1.0 - s
            else:  # inverse quadratic through a, b, c
                qa = fa / fc
                r = fb / fc
                p = s * (2.0 * half * qa * (qa - r) - (b - a) * (r - 1.0))
                q = (qa - 1.0) * (r - 1.0) * (s - 1.0)
            if p > 0.0:
                q = -q
            else:
                p = -p
            if 2.0 * p < min(3.0 * half * q - abs(tolerance * q), abs(previous_step * q)):
                previous_step, step = step, p / q
            else:
                previous_step = step = half
        else:
            previous_step = step = half
        a, fa = b, fb
        b += step if abs(step) > tolerance else math.copysign(tolerance, half)
        fb = f(b)
    return b
