"""Decision thresholds: the document's minimum-error rule and a false-alarm budget.

The document (section 3) chooses a tolerance by minimising the sum of the probabilities of the
errors of the first kind (false alarm, P_I) and the second kind (missed failure, P_II) for the
admissible error mapped onto the statistic as a mean shift. A threshold chosen that way alone
ignores how many tests run per hour; at 200 Hz a per-sample test with P_I = 1e-3 raises 720
false alarms an hour. So every threshold here is reported with both probabilities, and the
pipeline takes the larger of the minimum-error threshold and the Neyman-Pearson threshold of a
false-alarm budget per hour (``combined_*``): the budget bounds false alarms, the rule keeps the
tolerance from being tighter than the admissible error justifies.

Functions
---------
per_test_false_alarm
    The per-test probability that spends a budget of false alarms per hour.
gaussian_min_error, gaussian_neyman_pearson, gaussian_combined
    Two-sided thresholds on a Gaussian residual ``|r| > t``.
chi2_min_error, chi2_neyman_pearson, chi2_combined
    Thresholds on a chi-square statistic (parity-vector norm).
noncentrality
    The non-centrality a chi-square test detects with given P_I and P_II (minimum detectable
    fault).
cusum_threshold
    The decision level of a log-likelihood CUSUM from its false-alarm budget (Lorden's bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# scipy is imported inside the functions that use it: loading it takes longer than most
# commands' own work (accelgw --help, accelgw analyze), and not every caller needs it
from fdir.errors import ConfigurationError

SECONDS_PER_HOUR = 3600.0

#: ThresholdSet.build's results by argument tuple (oldest dropped beyond the limit).
_BUILT: dict[tuple[object, ...], ThresholdSet] = {}
_BUILT_LIMIT = 64


@dataclass(frozen=True)
class Threshold:
    """A threshold with the probabilities of both kinds of error it gives.

    Attributes
    ----------
    value : float
        The threshold, in the statistic's own units.
    p_false_alarm : float
        P_I: probability that a healthy statistic exceeds ``value`` (per test).
    p_missed : float
        P_II: probability that a statistic at the admissible shift stays at or below
        ``value`` (per test). NaN when no shift was given.
    rule : str
        ``"min-error"`` (the document's rule), ``"neyman-pearson"`` (false-alarm budget) or
        ``"combined"`` (the larger of the two).
    """

    value: float
    p_false_alarm: float
    p_missed: float
    rule: str


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigurationError(f"{name}: {value!r} must be finite and > 0")
    return v


def _probability(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v) or not 0.0 < v < 1.0:
        raise ConfigurationError(f"{name}: {value!r} must lie in the open interval (0, 1)")
    return v


def per_test_false_alarm(
    budget_per_hour: float, rate_hz: float, samples_per_test: float = 1.0
) -> float:
    """Per-test false-alarm probability that spends ``budget_per_hour``.

    ``P_I = budget / (tests per hour)`` with ``tests per hour = 3600 rate / samples_per_test``
    (a windowed test over ``samples_per_test`` samples counts as that many fewer independent
    tests). Raises ConfigurationError when the result would not be a probability.
    """
    budget = _positive("false_alarm_budget", budget_per_hour)
    rate = _positive("rate_hz", rate_hz)
    window = _positive("samples_per_test", samples_per_test)
    tests = SECONDS_PER_HOUR * rate / window
    p = budget / tests
    if p >= 0.5:
        raise ConfigurationError(
            f"false_alarm_budget: {budget_per_hour!r} per hour is {p:.3g} per test "
            f"at {rate:g} Hz, the limit is 0.5"
        )
    return p


# -- Gaussian residual, two-sided test |r| > t ---------------------------------------------


def _gauss_pi(t: float, sigma: float, mu0: float) -> float:
    # P(|r| > t | r ~ N(mu0, sigma))
    from scipy import stats

    return float(stats.norm.sf((t - mu0) / sigma) + stats.norm.cdf((-t - mu0) / sigma))


def _gauss_pii(t: float, sigma: float, mu: float) -> float:
    # P(|r| <= t | r ~ N(mu, sigma))
    from scipy import stats

    return float(stats.norm.cdf((t - mu) / sigma) - stats.norm.cdf((-t - mu) / sigma))


def gaussian_min_error(sigma: float, shift: float, healthy_shift: float = 0.0) -> Threshold:
    """The document's rule on a Gaussian residual.

    Minimises ``P_I(t) + P_II(t) = P(|r| > t | mu0) + P(|r| <= t | mu)`` over t, with
    ``r ~ N(mu0, sigma)`` when healthy and ``r ~ N(mu, sigma)`` at the admissible error.
    For ``sigma << mu - mu0`` the minimiser tends to ``(mu0 + mu) / 2``.

    Parameters
    ----------
    sigma : float
        Standard deviation of the residual.
    shift : float
        Mean shift ``mu`` that the admissible error produces (> healthy_shift).
    healthy_shift : float
        Largest mean a healthy residual may have (``mu0``, default 0).
    """
    from scipy import optimize

    s = _positive("sigma", sigma)
    mu = _positive("shift", shift)
    mu0 = float(healthy_shift)
    if not math.isfinite(mu0) or mu0 < 0.0 or mu0 >= mu:
        raise ConfigurationError(
            f"healthy_shift: {healthy_shift!r} must be finite, >= 0 and < shift {mu:g}"
        )

    def total(t: float) -> float:
        return _gauss_pi(t, s, mu0) + _gauss_pii(t, s, mu)

    res = optimize.minimize_scalar(
        total, bounds=(mu0, mu + 8.0 * s), method="bounded", options={"xatol": 1e-12 * max(mu, s)}
    )
    t = float(res.x)
    return Threshold(t, _gauss_pi(t, s, mu0), _gauss_pii(t, s, mu), "min-error")


def gaussian_neyman_pearson(
    sigma: float, p_false_alarm: float, shift: float | None = None, healthy_shift: float = 0.0
) -> Threshold:
    """Two-sided Gaussian threshold with ``P(|r| > t | mu0) = p_false_alarm``."""
    from scipy import optimize, stats

    s = _positive("sigma", sigma)
    p = _probability("p_false_alarm", p_false_alarm)
    mu0 = float(healthy_shift)
    if mu0 == 0.0:
        t = float(s * stats.norm.isf(p / 2.0))
    else:
        t = float(optimize.brentq(lambda x: _gauss_pi(x, s, mu0) - p, mu0, mu0 + 40.0 * s))
    pii = math.nan if shift is None else _gauss_pii(t, s, _positive("shift", shift))
    return Threshold(t, _gauss_pi(t, s, mu0), pii, "neyman-pearson")


def gaussian_combined(
    sigma: float, shift: float, p_false_alarm: float, healthy_shift: float = 0.0
) -> Threshold:
    """The larger of the minimum-error and the Neyman-Pearson thresholds, both probabilities."""
    a = gaussian_min_error(sigma, shift, healthy_shift)
    b = gaussian_neyman_pearson(sigma, p_false_alarm, shift, healthy_shift)
    t = max(a.value, b.value)
    s = float(sigma)
    return Threshold(t, _gauss_pi(t, s, healthy_shift), _gauss_pii(t, s, shift), "combined")


# -- chi-square statistic -----------------------------------------------------------------


def _dof(dof: int) -> int:
    if isinstance(dof, bool) or int(dof) != dof or dof < 1:
        raise ConfigurationError(f"dof: {dof!r} must be an integer >= 1")
    return int(dof)


def _chi2_pii(t: float, dof: int, nc: float) -> float:
    from scipy import stats

    return float(stats.ncx2.cdf(t, dof, nc)) if nc > 0.0 else float(stats.chi2.cdf(t, dof))


def chi2_neyman_pearson(
    dof: int, p_false_alarm: float, noncentrality_at_admissible: float | None = None
) -> Threshold:
    """``chi2_inv(1 - P_I, dof)``; P_II at the given non-centrality when there is one."""
    from scipy import stats

    k = _dof(dof)
    p = _probability("p_false_alarm", p_false_alarm)
    t = float(stats.chi2.isf(p, k))
    nc = noncentrality_at_admissible
    pii = math.nan if nc is None else _chi2_pii(t, k, _positive("noncentrality", nc))
    return Threshold(t, float(stats.chi2.sf(t, k)), pii, "neyman-pearson")


def chi2_min_error(dof: int, noncentrality_at_admissible: float) -> Threshold:
    """Minimise ``P(chi2_k > t) + P(chi2_k(lambda) <= t)`` over t (the document's rule)."""
    from scipy import optimize, stats

    k = _dof(dof)
    nc = _positive("noncentrality", noncentrality_at_admissible)

    def total(t: float) -> float:
        return float(stats.chi2.sf(t, k)) + _chi2_pii(t, k, nc)

    hi = k + nc + 10.0 * math.sqrt(2.0 * (k + 2.0 * nc))
    res = optimize.minimize_scalar(
        total, bounds=(0.0, hi), method="bounded", options={"xatol": 1e-9 * hi}
    )
    t = float(res.x)
    return Threshold(t, float(stats.chi2.sf(t, k)), _chi2_pii(t, k, nc), "min-error")


def chi2_combined(dof: int, p_false_alarm: float, noncentrality_at_admissible: float) -> Threshold:
    """The larger of the chi-square minimum-error and Neyman-Pearson thresholds."""
    from scipy import stats

    a = chi2_min_error(dof, noncentrality_at_admissible)
    b = chi2_neyman_pearson(dof, p_false_alarm, noncentrality_at_admissible)
    t = max(a.value, b.value)
    k = int(dof)
    nc = float(noncentrality_at_admissible)
    return Threshold(t, float(stats.chi2.sf(t, k)), _chi2_pii(t, k, nc), "combined")


def noncentrality(dof: int, p_false_alarm: float, p_missed: float) -> float:
    """Non-centrality lambda at which ``chi2_k(lambda)`` exceeds ``chi2_inv(1 - P_I, k)``
    with probability ``1 - P_II``: the minimum detectable fault, squared, in noise units."""
    from scipy import optimize, stats

    k = _dof(dof)
    t = float(stats.chi2.isf(_probability("p_false_alarm", p_false_alarm), k))
    pm = _probability("p_missed", p_missed)
    hi = 1.0
    while _chi2_pii(t, k, hi) > pm:
        hi *= 2.0
    return float(optimize.brentq(lambda nc: _chi2_pii(t, k, nc) - pm, 0.0, hi, xtol=1e-10))


def cusum_threshold(budget_per_hour: float, rate_hz: float) -> float:
    """Decision level h of a log-likelihood-ratio CUSUM for a false-alarm budget.

    Lorden's bound: the average run length to a false alarm of the CUSUM
    ``g_k = max(0, g_{k-1} + llr_k)`` with decision ``g > h`` is at least ``exp(h)`` samples,
    so ``h = ln(3600 rate / budget)`` keeps false alarms below the budget per hour.
    """
    budget = _positive("false_alarm_budget", budget_per_hour)
    rate = _positive("rate_hz", rate_hz)
    return math.log(SECONDS_PER_HOUR * rate / budget)


# -- the thresholds of one pipeline ---------------------------------------------------------


@dataclass(frozen=True)
class ThresholdSet:
    """Every threshold a pipeline's tests use, from its budget and admissible errors.

    Build with `ThresholdSet.build`. Attributes
    ----------
    rate_hz, false_alarm_budget : float
        Sample rate and the budget of false alarms per hour the per-sample tests spend.
    admissible_error : float
        Admissible additive error of one sensor (m/s^2): the document's ``eps_adm``.
    admissible_scale_error, healthy_scale_error : float
        Relative scale-factor error at which a sensor has failed (``e1``), and the largest a
        healthy sensor may show (``e0``: instability plus drift over a flight).
    window_s : float
        Time constant of the windowed (sequential) statistics.
    p_sample : float
        Per-sample false-alarm probability (budget spread over 3600 rate samples an hour).
    chi2 : tuple of Threshold
        ``chi2[k]``: threshold of the parity chi-square with k degrees of freedom (index 0
        unused); the larger of the Neyman-Pearson value at ``p_sample`` and the minimum-error
        value at the admissible error, with both probabilities.
    isolation_margin : float
        By how much the best fault hypothesis's statistic must beat the runner-up (chi-square
        units) to name a culprit instead of reporting the fault unisolated.
    cusum_h : float
        Decision level of the scale-factor CUSUM (`cusum_threshold`).
    p_window, z_window : float
        False-alarm probability per window of the windowed scale test and its two-sided
        normal quantile.
    scale_midpoint : Threshold
        The minimum-error threshold on a scale-factor estimate in the limit of a precise
        estimate, ``(e0 + e1) / 2``, with its probabilities at a reference standard error of
        ``(e1 - e0) / 8``.
    """

    rate_hz: float
    false_alarm_budget: float
    admissible_error: float
    admissible_scale_error: float
    healthy_scale_error: float
    window_s: float
    p_sample: float
    chi2: tuple[Threshold, ...]
    isolation_margin: float
    cusum_h: float
    p_window: float
    z_window: float
    scale_midpoint: Threshold

    @classmethod
    def build(
        cls,
        *,
        max_dof: int,
        rate_hz: float,
        false_alarm_budget: float = 0.01,
        admissible_error: float = 0.01,
        admissible_scale_error: float = 1e-3,
        healthy_scale_error: float = 3e-4,
        window_s: float = 20.0,
        isolation_margin: float | None = None,
        noise_sigma: float = 2e-3,
        min_w: float = 0.5,
    ) -> ThresholdSet:
        """Derive every threshold.

        Parameters
        ----------
        max_dof : int
            Largest parity dimension (n - 3); thresholds are made for 1 .. max_dof.
        rate_hz, false_alarm_budget, admissible_error, admissible_scale_error,
        healthy_scale_error, window_s
            See the class attributes.
        isolation_margin : float, optional
            Default: the chi-square(1) quantile at ``1 - 1e-3``.
        noise_sigma, min_w : float
            Reference noise and the smallest ``w_jj`` of the layout, used only to report
            P_II of the chi-square thresholds at the admissible error.

        The result depends on the arguments only and is immutable, so it is kept and handed to
        every later call with equal arguments: deriving the minimum-error thresholds costs a
        hundred milliseconds or more, most of a `Pipeline`'s construction, and the evaluation
        campaign builds thousands of pipelines with the same settings.
        """
        key = (
            max_dof,
            rate_hz,
            false_alarm_budget,
            admissible_error,
            admissible_scale_error,
            healthy_scale_error,
            window_s,
            isolation_margin,
            noise_sigma,
            min_w,
        )
        try:
            built = _BUILT.get(key)
        except TypeError:  # an unhashable argument: the checks of _derive refuse it by name
            return cls._derive(*key)
        if built is None:
            built = cls._derive(*key)
            _BUILT[key] = built
            if len(_BUILT) > _BUILT_LIMIT:
                _BUILT.pop(next(iter(_BUILT)))
        return built

    @classmethod
    def _derive(
        cls,
        max_dof: int,
        rate_hz: float,
        false_alarm_budget: float,
        admissible_error: float,
        admissible_scale_error: float,
        healthy_scale_error: float,
        window_s: float,
        isolation_margin: float | None,
        noise_sigma: float,
        min_w: float,
    ) -> ThresholdSet:
        """`build` without the memory: every threshold derived from the arguments."""
        from scipy import stats

        rate = _positive("rate_hz", rate_hz)
        e1 = _positive("admissible_scale_error", admissible_scale_error)
        e0 = float(healthy_scale_error)
        if not math.isfinite(e0) or e0 < 0.0 or e0 >= e1:
            raise ConfigurationError(
                f"healthy_scale_error: {healthy_scale_error!r} must be >= 0 and below "
                f"admissible_scale_error {e1:g}"
            )
        eps = _positive("admissible_error", admissible_error)
        window = _positive("window_s", window_s)
        p_sample = per_test_false_alarm(false_alarm_budget, rate)
        nc = eps**2 * _positive("min_w", min_w) / _positive("noise_sigma", noise_sigma) ** 2
        dof_max = max(int(max_dof), 0)
        chi2: list[Threshold] = [Threshold(math.nan, math.nan, math.nan, "none")]
        chi2 += [chi2_combined(k, p_sample, nc) for k in range(1, dof_max + 1)]
        if isolation_margin is None:
            margin = float(stats.chi2.isf(1e-3, 1))
        else:
            margin = _positive("isolation_margin", isolation_margin)
        p_window = per_test_false_alarm(false_alarm_budget, rate, window * rate)
        z_window = float(stats.norm.isf(p_window / 2.0))
        ref = (e1 - e0) / 8.0
        mid = 0.5 * (e0 + e1)
        scale_mid = Threshold(mid, _gauss_pi(mid, ref, e0), _gauss_pii(mid, ref, e1), "min-error")
        return cls(
            rate_hz=rate,
            false_alarm_budget=float(false_alarm_budget),
            admissible_error=eps,
            admissible_scale_error=e1,
            healthy_scale_error=e0,
            window_s=window,
            p_sample=p_sample,
            chi2=tuple(chi2),
            isolation_margin=margin,
            cusum_h=cusum_threshold(false_alarm_budget, rate),
            p_window=p_window,
            z_window=z_window,
            scale_midpoint=scale_mid,
        )

    def chi2_value(self, dof: int) -> float:
        """Threshold of the parity chi-square with ``dof`` degrees of freedom (NaN for 0)."""
        return self.chi2[dof].value if 0 < dof < len(self.chi2) else math.nan
