"""The statistical limit of the parity-space tests: what no implementation can beat.

For n sensors with white Gaussian noise of standard deviation sigma (acceleration units), the
parity vector ``p = V m`` is free of the specific force. Healthy, ``D = p.p / sigma^2`` is
chi-square with ``n - 3`` degrees of freedom. A bias ``b`` on sensor j shifts the mean of p by
``b v_j``, so D becomes non-central chi-square with non-centrality

    lambda = |b v_j|^2 / sigma^2 = b^2 w_jj / sigma^2        (w_jj = |v_j|^2)

and the per-sample detection probability at threshold ``t = chi2_inv(1 - P_FA, n - 3)`` is

    P_D(b) = P(chi2'(n - 3, lambda) > t) = ncx2.sf(t, n - 3, lambda).

The per-sample false-alarm probability comes from a budget of false alarms per hour: at
``rate_hz`` samples per second an hour holds ``3600 rate_hz`` independent samples, so the
expected count per hour is ``P_FA * 3600 * rate_hz``.

For a scale-factor error ``e`` on sensor j the windowed GLR (docs/fdir-runtime.md, sequential),
``GLR_j = (sum_t u_j v_j.p)^2 / (sigma^2 w_jj sum_t u_j^2)``, is chi-square with one degree of
freedom when healthy and non-central with ``lambda = e^2 w_jj sum_t u_j^2 / sigma^2`` under the
fault (``u_j = h_j . a``, the true input of sensor j).

The evaluation campaign draws these curves beside the empirical ones (evaluation.runner).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

# scipy is imported inside the one function that uses it (the evaluation campaign's curve):
# loading it takes longer than most commands' own work; the quantile and the non-centrality
# solve that `accelgw analyze` prints come from fdir.chi2 instead
from fdir import chi2
from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray, SensorArray
from fdir.parity import projector

logger = logging.getLogger(__name__)

SECONDS_PER_HOUR = 3600.0


def _check_probability(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v) or not 0.0 < v < 1.0:
        raise ConfigurationError(f"{name}: {value!r} must be a probability in (0, 1)")
    return v


def _check_positive(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigurationError(f"{name}: {value!r} must be finite and > 0")
    return v


def _check_dof(dof: int) -> int:
    if int(dof) != dof or dof < 1:
        raise ConfigurationError(f"dof: {dof!r} must be an integer >= 1 (n - 3 spare sensors)")
    return int(dof)


def per_sample_false_alarm(budget_per_hour: float, rate_hz: float) -> float:
    """Per-sample false-alarm probability that spends ``budget_per_hour`` alarms per hour.

    ``P_FA = budget / (3600 rate_hz)``: the expected number of exceedances in an hour of
    independent samples equals the budget.

    Parameters
    ----------
    budget_per_hour : float
        Admissible false alarms per hour, > 0.
    rate_hz : float
        Sample rate, > 0.
    """
    budget = _check_positive("budget_per_hour", budget_per_hour)
    rate = _check_positive("rate_hz", rate_hz)
    p = budget / (SECONDS_PER_HOUR * rate)
    if p >= 1.0:
        raise ConfigurationError(
            f"budget_per_hour: {budget_per_hour!r} at {rate_hz!r} Hz gives a per-sample "
            f"probability {p:g}, the limit is < 1 (at most {SECONDS_PER_HOUR * rate:g} per hour)"
        )
    return p


def false_alarms_per_hour(p_fa: float, rate_hz: float) -> float:
    """Expected false alarms per hour of a per-sample test: ``P_FA * 3600 rate_hz``."""
    return _check_probability("p_fa", p_fa) * SECONDS_PER_HOUR * _check_positive("rate_hz", rate_hz)


def chi2_threshold(p_fa: float, dof: int) -> float:
    """Threshold of the chi-square test: ``chi2_inv(1 - P_FA, dof)`` (fdir.chi2)."""
    p = _check_probability("p_fa", p_fa)
    return chi2.chi2_isf(p, _check_dof(dof))


def noncentrality(bias_sigma: npt.ArrayLike, w_jj: float) -> FloatArray:
    """``lambda = (b / sigma)^2 w_jj`` for biases given in units of the noise sigma.

    Parameters
    ----------
    bias_sigma : array_like, shape (k,)
        Bias sizes ``b / sigma``.
    w_jj : float
        Diagonal element of the parity projector for the faulty sensor, in [0, 1].
    """
    w = float(w_jj)
    if not math.isfinite(w) or not 0.0 <= w <= 1.0 + 1e-12:
        raise ConfigurationError(f"w_jj: {w_jj!r} must lie in [0, 1] (a projector diagonal)")
    b = np.asarray(bias_sigma, dtype=np.float64)
    out: FloatArray = b * b * w
    return out


def detection_probability(
    bias_sigma: npt.ArrayLike, w_jj: float, dof: int, p_fa: float
) -> FloatArray:
    """Per-sample probability that the chi-square test fires for a bias on one sensor.

    ``P_D = ncx2.sf(chi2_inv(1 - P_FA, dof), dof, (b/sigma)^2 w_jj)``; at zero bias this is
    ``P_FA`` itself.

    Parameters
    ----------
    bias_sigma : array_like, shape (k,)
        Bias sizes in units of the noise sigma.
    w_jj : float
        Projector diagonal of the faulty sensor.
    dof : int
        Degrees of freedom, ``n - 3``.
    p_fa : float
        Per-sample false-alarm probability.

    Returns
    -------
    ndarray, shape (k,)
    """
    d = _check_dof(dof)
    return detection_at_threshold(bias_sigma, w_jj, d, chi2_threshold(p_fa, d))


def detection_at_threshold(
    bias_sigma: npt.ArrayLike, w_jj: float, dof: int, threshold: float
) -> FloatArray:
    """``P(chi2'(dof, (b/sigma)^2 w_jj) > threshold)`` for a threshold given directly.

    For tests whose threshold is not the Neyman-Pearson quantile (e.g. the larger of it and
    the document's minimum-error value).
    """
    # still scipy's ncx2: the evaluation campaign records these values, and its JSON must stay
    # the same to the last digit (fdir.chi2 agrees to about 1e-13, not bit for bit)
    from scipy import stats

    d = _check_dof(dof)
    t = _check_positive("threshold", threshold)
    lam = noncentrality(bias_sigma, w_jj)
    # scipy's ncx2 needs lambda > 0; at lambda = 0 the central chi-square is exact.
    central = float(stats.chi2.sf(t, d))
    safe = np.where(lam > 0.0, lam, 1.0)
    pd: FloatArray = np.where(lam > 0.0, stats.ncx2.sf(t, d, safe), central)
    return pd


def required_noncentrality(dof: int, p_fa: float, p_md: float) -> float:
    """Non-centrality at which the test detects with probability ``1 - P_MD``.

    Solves ``ncx2.cdf(chi2_inv(1 - P_FA, dof), dof, lambda) = P_MD`` for lambda
    (`fdir.chi2.noncentrality_for_miss`; 0 when the central test already detects that often).
    """
    d = _check_dof(dof)
    p_miss = _check_probability("p_md", p_md)
    return chi2.noncentrality_for_miss(chi2_threshold(p_fa, d), d, p_miss)


def minimum_detectable_bias(w_jj: float, dof: int, p_fa: float, p_md: float) -> float:
    """Smallest bias (units of sigma) detected with probability ``1 - P_MD`` per sample.

    ``MDB / sigma = sqrt(lambda(P_FA, P_MD, dof) / w_jj)``. Infinite when ``w_jj = 0`` (a
    sensor no relation covers).
    """
    lam = required_noncentrality(dof, p_fa, p_md)
    w = float(w_jj)
    if not math.isfinite(w) or not 0.0 <= w <= 1.0 + 1e-12:
        raise ConfigurationError(f"w_jj: {w_jj!r} must lie in [0, 1] (a projector diagonal)")
    if w <= 1e-12:
        return math.inf
    return math.sqrt(lam / w)


def scale_factor_noncentrality(error: float, u: npt.ArrayLike, w_jj: float, sigma: float) -> float:
    """Non-centrality of the windowed scale-factor GLR: ``e^2 w_jj sum_t u_t^2 / sigma^2``.

    Parameters
    ----------
    error : float
        Relative scale-factor error ``e`` of the faulty sensor.
    u : array_like, shape (N,)
        True input of the faulty sensor over the window, ``h_j . a(t)``.
    w_jj : float
        Projector diagonal of the faulty sensor.
    sigma : float
        Noise standard deviation per sample (same units as u).
    """
    s = _check_positive("sigma", sigma)
    uu = np.asarray(u, dtype=np.float64).reshape(-1)
    return float(noncentrality([float(error) * math.sqrt(float(uu @ uu)) / s], w_jj)[0])


@dataclass(frozen=True)
class DetectionCurve:
    """Theoretical per-sample detection probability of the chi-square test for one layout.

    Attributes
    ----------
    layout : str
        Layout name.
    sizes_sigma : ndarray, shape (k,)
        Bias sizes in units of sigma.
    per_sensor : ndarray, shape (n, k)
        ``P_D`` for a bias on each sensor.
    mean : ndarray, shape (k,)
        Average over the sensors (a fault on a sensor drawn uniformly).
    w_diag : ndarray, shape (n,)
        Projector diagonal ``w_jj``.
    dof : int
        ``n - 3``.
    p_fa : float
        Per-sample false-alarm probability.
    threshold : float
        ``chi2_inv(1 - P_FA, dof)``.
    """

    layout: str
    sizes_sigma: FloatArray
    per_sensor: FloatArray
    mean: FloatArray
    w_diag: FloatArray
    dof: int
    p_fa: float
    threshold: float


def detection_curve(
    array: SensorArray,
    sizes_sigma: Sequence[float] | npt.ArrayLike,
    p_fa: float,
    sensors: Sequence[int] | None = None,
) -> DetectionCurve:
    """Theoretical curve ``P_D(b)`` of a layout, per sensor and averaged over ``sensors``.

    Parameters
    ----------
    array : SensorArray
        The layout (n >= 4).
    sizes_sigma : array_like, shape (k,)
        Bias sizes in units of sigma, each >= 0.
    p_fa : float
        Per-sample false-alarm probability.
    sensors : sequence of int, optional
        Sensors over which the mean is taken (all by default).
    """
    if array.n < 4:
        raise ConfigurationError(
            f"array: {array.name} has {array.n} sensors; detection needs at least 4"
        )
    sizes = np.asarray(sizes_sigma, dtype=np.float64).reshape(-1)
    if sizes.size == 0 or not np.all(np.isfinite(sizes)) or np.any(sizes < 0.0):
        raise ConfigurationError(f"sizes_sigma: {sizes.tolist()} must be finite values >= 0")
    idx = list(range(array.n)) if sensors is None else [int(s) for s in sensors]
    for s in idx:
        if not 0 <= s < array.n:
            raise ConfigurationError(f"sensors: index {s} outside 0..{array.n - 1}")
    if not idx:
        raise ConfigurationError("sensors: at least one sensor is needed")
    dof = array.n - 3
    w_diag = np.clip(np.diag(projector(array.H)), 0.0, 1.0)
    per_sensor = np.vstack([detection_probability(sizes, w, dof, p_fa) for w in w_diag])
    mean = per_sensor[idx].mean(axis=0)
    return DetectionCurve(
        layout=array.name,
        sizes_sigma=sizes,
        per_sensor=per_sensor,
        mean=mean,
        w_diag=w_diag,
        dof=dof,
        p_fa=float(p_fa),
        threshold=chi2_threshold(p_fa, dof),
    )


def binomial_halfwidth(p: float, trials: int, z: float = 4.0) -> float:
    """``z`` standard errors of an empirical proportion: ``z sqrt(p (1 - p) / trials)``.

    Used to size Monte Carlo checks honestly (a tolerance that a correct implementation
    passes with overwhelming probability and a wrong one fails).
    """
    if trials < 1:
        raise ConfigurationError(f"trials: {trials!r} must be >= 1")
    q = min(max(float(p), 0.0), 1.0)
    return float(z * math.sqrt(q * (1.0 - q) / trials))


def trials_for_halfwidth(halfwidth: float, z: float = 4.0) -> int:
    """Trials that keep ``z`` standard errors below ``halfwidth`` at the worst case p = 1/2."""
    h = _check_positive("halfwidth", halfwidth)
    return math.ceil((z * 0.5 / h) ** 2)
