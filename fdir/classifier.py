"""`FaultClassifier`: what kind of fault a suspected or failed sensor has, from its residual.

For every sensor the pipeline tracks (SUSPECT inside the set in service, FAILED outside it)
the classifier keeps the sufficient statistics of its residual ``r`` (normalised to unit
noise variance) against its axis reading ``u = h . a_hat`` (normalised the same way), and
decides between the models

- ``r = e u`` (a scale-factor error: the residual follows the sensor's own axis reading),
- ``r = beta`` (a bias: the residual is constant),
- ``r = beta + e u`` (both), whose residual sum of squares, per sample, beyond
  ``noisy_ratio`` says "noisy" (the residual scatters far beyond the noise).

Pure computation: arrays in, a fault-type name out; no state but the sums.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from fdir.geometry import FloatArray
from fdir.health import SCALE_KIND
from fdir.reconstruction import SubsetGeometry

__all__ = ["MIN_CLASSIFY_SAMPLES", "FaultClassifier"]

BoolArray = npt.NDArray[np.bool_]

#: Samples of a sensor's residual below which no type is named.
MIN_CLASSIFY_SAMPLES = 20

#: Rows of `FaultClassifier.sums`.
_COUNT, _SUM_R, _SUM_U, _SUM_UU, _SUM_RU, _SUM_RR, _SUM_VAR_U = range(7)


class FaultClassifier:
    """Sufficient statistics of each tracked sensor's residual, and the type they show.

    Parameters
    ----------
    noise_sigma : ndarray, shape (n,)
        Noise sigma of each measurement, m/s^2.
    full_scale : float
        Largest plausible |m|, m/s^2; beyond it a value is not added.
    noisy_ratio : float
        Residual scatter per sample, in units of its expected variance, that says "noisy".
    isolation_margin : float
        Least drop of the residual sum of squares (noise units) by which one model must beat
        the other (`fdir.thresholds.ThresholdSet.isolation_margin`).

    Attributes
    ----------
    sums : ndarray, shape (7, n)
        Per sensor: count, sum r, sum u, sum u^2, sum r u, sum r^2 and the sum of the
        variance of the noise of u relative to r's (``u`` carries the estimate's noise).
    """

    def __init__(
        self,
        noise_sigma: FloatArray,
        full_scale: float,
        noisy_ratio: float,
        isolation_margin: float,
    ) -> None:
        self.noise_sigma = noise_sigma
        self.full_scale = full_scale
        self.noisy_ratio = noisy_ratio
        self.isolation_margin = isolation_margin
        self.sums: FloatArray = np.zeros((7, noise_sigma.shape[0]))

    def reset(self) -> None:
        """Forget every sensor's sums."""
        self.sums[:] = 0.0

    def forget(self, j: int) -> None:
        """Forget sensor j's sums (its residual is about to mean something else)."""
        self.sums[:, j] = 0.0

    def count(self, j: int) -> int:
        """Samples summed for sensor j."""
        return int(self.sums[_COUNT, j])

    def add(
        self,
        m: FloatArray,
        u: FloatArray,
        z: FloatArray,
        geo: SubsetGeometry,
        usable: BoolArray,
        suspect: BoolArray,
        failed: BoolArray,
    ) -> None:
        """Add one sample's residual of every SUSPECT sensor inside ``geo`` and FAILED outside.

        Parameters
        ----------
        m, u, z : ndarray, shape (n,)
            Measurements, axis readings ``H a_hat`` and parity projections ``V^T p`` of the
            set ``geo`` in use.
        geo : SubsetGeometry
            The set the estimate came from.
        usable : ndarray of bool, shape (n,)
            Sensors whose value this sample may be added.
        suspect, failed : ndarray of bool, shape (n,)
            The statuses of the sensors.
        """
        sig = self.noise_sigma
        inside = (geo.w > 0.0) & usable
        # leave-one-out residual inside the set (var sigma^2 / w), m - h.a_hat outside it
        # (var sigma^2 + u_var); both normalised to unit variance
        r_in = z * np.sqrt(geo.inv_w)
        sd_out = np.sqrt(sig * sig + geo.u_var)
        r_out = (m - u) / sd_out
        r = np.where(inside, r_in, r_out)
        uu = np.where(inside, u * np.sqrt(geo.w) / sig, u / sd_out)
        # SUSPECT sensors inside the set, FAILED ones outside it (one normalisation each)
        track = (suspect & inside) | (failed & ~inside)
        want = track & usable & (np.abs(m) <= self.full_scale) & np.isfinite(r)
        if not want.any():
            return
        acc = self.sums
        # zero the unwanted entries first: an absent sensor's garbage must not even be squared
        r = np.where(want, r, 0.0)
        uu = np.where(want, uu, 0.0)
        acc[_COUNT] += want
        acc[_SUM_R] += r
        acc[_SUM_U] += uu
        acc[_SUM_UU] += uu * uu
        acc[_SUM_RU] += r * uu
        acc[_SUM_RR] += r * r
        acc[_SUM_VAR_U] += np.where(want & ~inside, geo.u_var / (sd_out * sd_out), 0.0)

    def add_block(
        self,
        mb: FloatArray,
        ub: FloatArray,
        geo: SubsetGeometry,
        present: BoolArray,
        failed: BoolArray,
    ) -> None:
        """`add` over a block of samples (B, n), for FAILED sensors (outside the set ``geo``)."""
        sig = self.noise_sigma
        sd = np.sqrt(sig * sig + geo.u_var)
        r = (mb - ub) / sd
        uu = ub / sd
        ok = np.isfinite(r) & failed & present & (np.abs(mb) <= self.full_scale)
        r = np.where(ok, r, 0.0)
        uu = np.where(ok, uu, 0.0)
        acc = self.sums
        acc[_COUNT] += ok.sum(axis=0)
        acc[_SUM_R] += r.sum(axis=0)
        acc[_SUM_U] += uu.sum(axis=0)
        acc[_SUM_UU] += (uu * uu).sum(axis=0)
        acc[_SUM_RU] += (r * uu).sum(axis=0)
        acc[_SUM_RR] += (r * r).sum(axis=0)
        acc[_SUM_VAR_U] += ok.sum(axis=0) * (geo.u_var / (sd * sd))

    def classify(self, j: int) -> str:
        """Fault type of sensor j from its sums: "scale", "sign", "bias", "noisy" or "".

        "" when the sums cannot tell yet (fewer than `MIN_CLASSIFY_SAMPLES` samples, or
        neither model wins by the margin: not enough change of the excitation).
        """
        cnt, sr, su, suu, sru, srr, svu = (float(v) for v in self.sums[:, j])
        if cnt < MIN_CLASSIFY_SAMPLES:
            return ""
        # fits of r = e u (scale), r = beta (bias), r = beta + e u (both); RSS in noise units
        rss_scale = srr - sru * sru / suu if suu > 0 else srr
        rss_bias = srr - sr * sr / cnt
        det = cnt * suu - su * su
        if det > 1e-9 * max(cnt * suu, 1e-300):
            beta = (suu * sr - su * sru) / det
            e = (cnt * sru - su * sr) / det
            rss_both = srr - beta * sr - e * sru
        else:
            rss_both = min(rss_scale, rss_bias)
        if rss_both / cnt > self.noisy_ratio:
            return "noisy"
        # u = h . a_hat carries the estimate's noise, which also enters r = m - u with the
        # opposite sign (errors in variables): that costs the scale model about
        # 2 |e| sum var(u noise) even for a pure scale fault under steady excitation, so the
        # margin grows by that much
        e_scale = sru / suu if suu > 0 else 0.0
        margin = self.isolation_margin + 4.0 * abs(e_scale) * svu
        if rss_bias - rss_scale > margin and rss_scale / cnt < 2.0:
            # a gain below 0.5 of the believed one, or reversed, is no drift to recalibrate
            return SCALE_KIND if e_scale > -0.5 else "sign"
        if rss_scale - rss_bias > margin and rss_bias / cnt < 2.0:
            return "bias"
        return ""
