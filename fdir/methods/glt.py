"""``glt``: per-sample parity chi-square detection and generalised likelihood test isolation.

On the whitened parity vector p (r = |G| - 3 components, unit variance when healthy):

- detection: ``D = p . p`` against ``chi2_inv(1 - P_I, r)``, P_I per sample from the budget;
  a sample over it that names no culprit raises an alarm only beyond what the healthy scale
  errors may add under this sample's input (`detection_threshold`: ``(sqrt(thr) +
  sqrt(A))^2``, ``A = sum_i w_ii (e0 u_i / sigma_i)^2``, zero in a coast): a named culprit
  still has its episode fit (with the same allowance) to pass before it is confirmed;
- one fault: ``T_j = (v_j . p)^2 / w_jj`` (the likelihood ratio of "sensor j is off by an
  unknown amount"), culprit ``j = argmax T_j``, size ``b_j = sigma_j (v_j . p) / w_jj`` (m/s^2),
  which is also sensor j's leave-one-out residual ``m_j - h_j . a_hat_{G \\ j}``;
- the single-fault explanation is kept when the remainder ``D - T_j`` passes the chi-square
  test with r - 1 degrees of freedom; otherwise two faults: for each independent pair S,
  ``D_S = z_S^T (V_S^T V_S)^-1 z_S`` with ``z_S = V_S^T p``, best pair kept when ``D - D_S``
  passes with r - 2 degrees of freedom (or r = 2, where every pair fits exactly: unisolated);
- a culprit is named only when its statistic beats every other hypothesis by the isolation
  margin; otherwise the fault is reported unisolated (detected, culprit unknown);
- and only when its hypothesis also fits the episode's mean: over the ``mean_samples`` samples
  or more that a confirmation waits for, the mean parity's part off the sensor's column is
  chi-square with r - 1 degrees of freedom times 1/N when the sensor alone is off by a
  constant amount; a double offset whose parity lies a fraction of a sigma from a third
  sensor's column (every single sample lets it pass) fails here;
- and only when its hypothesis also fits the episode: from the first alarm until
  ``fit_samples`` quiet samples in a row, the test keeps the last ``fit_samples`` samples'
  remainders ``D - T_j`` (and ``D - D_S`` per pair). Under "sensor j alone is faulty, by any
  amount, varying or not" their sum over N samples is chi-square with N (r - 1) degrees of
  freedom, so j is named only while that sum stays below its ``1 - fit_level`` quantile plus
  what healthy scale errors may add (``sum_i w_ii (e0 u_i / sigma_i)^2`` per sample, e0 the
  healthy scale error: zero in a coast, generous under a burn). One sample cannot tell a
  double fault whose parity happens to lie near a third sensor's direction from that sensor's
  own fault; the sum over the window can, because its remainder does not average away. The
  Pipeline asks `confirmable` before it confirms a culprit, and the GLT agrees only once the
  window is full and a hypothesis blaming the sensor fits it then (and fits every sample since
  the episode opened), so a sensor is confirmed failed only on a hypothesis tested on
  ``fit_samples`` samples or more;
- when no sample names a culprit, the full window may: a persistent fault too small for one
  sample (an offset at the admissible error, 5 sigma) stands out of the window's mean parity,
  ``D_win = |sum p_k|^2 / N`` against the same detection threshold, with the culprit, margin
  and fit tests of the single-sample stage on ``T_win_j = (sum z_j)^2 / (N w_jj)``, and only
  when the samples scatter around their mean like noise (an offset is constant; two large
  spikes of other sensors in the window are not). It names the culprit in quiet samples as
  well, and keeps the episode open while it does;
- and, with two parity dimensions (five sensors), only when no pair of scale faults on two
  other sensors, each within ``pair_scale_limit`` under the input of the time, explains the
  parity (sample or window mean) as well: there any two columns span the parity space, and
  such a pair is what two scale faults starting together under a burn along one axis look
  like (`GLT.scale_pair_rivals`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from statistics import NormalDist
from typing import Any

import numpy as np

# scipy is imported inside the functions that use it: loading it takes longer than most
# commands' own work (accelgw --help, accelgw analyze), and not every caller needs it
from fdir.geometry import FloatArray
from fdir.methods import register_method
from fdir.methods.base import Block, DiagnosisMethod, MethodContext, ParitySample, Verdict
from fdir.reconstruction import SubsetGeometry


@register_method("glt")
class GLT(DiagnosisMethod):
    """Chi-square detection with GLT isolation of up to two faults, sample by sample.

    Options
    -------
    isolation_margin : float
        Chi-square units by which the best hypothesis must beat the runner-up (default from
        the ThresholdSet, the chi-square(1) quantile at 1 - 1e-3).
    max_faults : int
        1 or 2 (default 2): the largest fault set one sample may isolate.
    fit_samples : int
        Length of the episode window the named hypothesis must fit (default 40: 0.2 s at
        200 Hz; 1 = the per-sample test alone).
    fit_level : float
        Probability that a true hypothesis fails the episode fit (default 1e-3).
    mean_samples : int
        Samples of an episode before a culprit may be confirmed, so that its mean parity is
        tested (default 100: 0.5 s at 200 Hz; 1 = no mean test).
    mean_level : float
        Probability that a true hypothesis fails the mean test in a given sample (default
        0.01; a failure only delays the confirmation: the test is repeated every sample). On
        100 samples a constant remainder of 0.26 sigma fails it.
    pair_scale_limit : float
        The largest scale-factor error (relative) of each sensor of a rival pair of scale
        faults (default 10 times the ThresholdSet's admissible scale error: 1e-2). With two
        parity dimensions any two columns span the parity space, so a pair of scale faults on
        other sensors explains a single offset's parity exactly; a culprit is not named while
        such a pair, each error within this limit under the input of the time, does (see
        `GLT.scale_pair_rivals`). 0 gives the single-fault preference back.
    """

    def __init__(self, context: MethodContext, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(context, options)
        th = context.thresholds
        self.margin = self.take_option("isolation_margin", th.isolation_margin, minimum=0.0)
        self.max_faults = int(self.take_option("max_faults", 2, minimum=1, maximum=2, integer=True))
        self.fit_samples = int(
            self.take_option("fit_samples", 40, minimum=1, maximum=100_000, integer=True)
        )
        self.fit_level = self.take_option("fit_level", 1e-3, minimum=1e-12, maximum=0.5)
        self.mean_level = self.take_option("mean_level", 0.01, minimum=1e-12, maximum=0.5)
        self.mean_samples = int(
            self.take_option("mean_samples", 100, minimum=1, maximum=100_000, integer=True)
        )
        self.pair_scale_limit = self.take_option(
            "pair_scale_limit", 10.0 * th.admissible_scale_error, minimum=0.0, maximum=1.0
        )
        self.finish_options()
        self._thr: FloatArray = np.array([th.chi2_value(k) for k in range(len(th.chi2))])
        self._inv_thr: FloatArray = np.where(np.isfinite(self._thr), 1.0 / self._thr, 0.0)
        # per-sample allowance of healthy scale errors: sum_i w_ii (e0 u_i / sigma_i)^2
        self._allow_gain: FloatArray = (th.healthy_scale_error / context.sigma) ** 2
        self._quantiles: dict[int, FloatArray] = {}
        self._mean_quantiles: dict[int, float] = {}
        self._mean_limits: dict[tuple[int, int], tuple[float, float]] = {}
        self._fit = _FitWindow(self.fit_samples)
        self._z_fit = _normal_isf(self.fit_level)

    @property
    def active(self) -> bool:
        """An alarm episode is open (the fit window is collecting samples)."""
        return self._fit.active

    def reset(self) -> None:
        self._fit.close()

    def confirmable(self, sensor: int) -> bool:
        """May the Pipeline confirm ``sensor``? Only on a hypothesis the full window fits now.

        A culprit is named in a sample when its hypothesis fits the samples of the episode
        seen so far, which early in the episode are few: a double fault whose parity lies a
        few degrees from a third sensor's direction passes on three samples and fails on 40.
        So the window must be full, and one hypothesis that blames ``sensor`` -- its own
        single fault, a pair this episode named with it, or the window mean of this sample
        -- must fit all of it at the time of confirmation, not only when it was named.
        """
        fit = self._fit
        if sensor not in fit.named:
            return True
        if fit.count < self.fit_samples or fit.seen < self.mean_samples:
            return False
        dof = fit.dof
        single = self._mean_fits(sensor, dof)
        if sensor in fit.window_now and single:
            return True
        if single and self._fits(sensor, False, dof):
            return True
        return any(self._fits(q, True, dof) for q in fit.named_pairs.get(sensor, ()) if dof > 2)

    def _mean_fits(self, sensor: int, dof: int) -> bool:
        """Does "sensor alone is off by a constant amount" fit the episode's mean parity?

        An offset stays where it is, so the mean parity of the episode lies on the sensor's
        column within noise (``N |mean remainder|^2`` is chi-square with r - 1 degrees of
        freedom) plus what healthy scale errors may move it. A double offset whose parity
        lies a fraction of a sigma from a third sensor's column passes every single sample
        and the sums of remainders, but not this once the episode is ``mean_samples`` long.
        A scale fault's or a drift's amount varies, yet its mean lies on the column as well.
        """
        rest = dof - 1
        if rest <= 0 or self.mean_samples <= 1:
            return True
        fit = self._fit
        q = self._mean_quantile(rest)
        if fit.mean_remainder(sensor) > q + fit.mean_allowance():
            return False
        # the calm samples alone: a burn's allowance must not buy back what the coast showed
        if fit.calm_seen < self.mean_samples:
            return True
        return fit.mean_remainder(sensor, True) <= q + fit.mean_allowance(True)

    def _mean_quantile(self, dof: int) -> float:
        """``chi2_inv(1 - mean_level, dof)`` (cached)."""
        from scipy.stats import chi2

        q = self._mean_quantiles.get(dof)
        if q is None:
            q = self._mean_quantiles[dof] = float(chi2.isf(self.mean_level, dof))
        return q

    def _quantile(self, count: int, dof: int) -> float:
        """``chi2_inv(1 - fit_level, count dof)`` for count = 1 .. fit_samples (cached)."""
        from scipy.stats import chi2

        table = self._quantiles.get(dof)
        if table is None:
            k = np.arange(1, self.fit_samples + 1) * max(dof, 1)
            table = np.asarray(chi2.isf(self.fit_level, k), dtype=np.float64)
            self._quantiles[dof] = table
        return float(table[count - 1])

    def _window_limits(self, dof: int, count: int) -> tuple[float, float]:
        """Quantiles of the window-mean fit: chi2(r - 1) and chi2((N - 1) r), cached."""
        from scipy.stats import chi2

        key = (dof, count)
        limits = self._mean_limits.get(key)
        if limits is None:
            limits = (
                float(chi2.isf(self.fit_level, max(dof - 1, 1))),
                float(chi2.isf(self.fit_level, max(count - 1, 1) * dof)),
            )
            self._mean_limits[key] = limits
        return limits

    def _fits(self, column: int, pair: bool, dof: int) -> bool:
        """Does hypothesis ``column`` (a sensor, or a pair's index) fit the episode?

        Both on the window of the last ``fit_samples`` samples and on every sample since the
        episode opened: a persistent misfit (a double fault whose parity lies a few degrees
        from a third sensor's direction) that the coast showed plainly must not pass later
        because a burn's healthy-error allowance grows as large as the misfit, nor because
        the window forgot the samples that rejected it. A one-off misfit (a spike of another
        sensor) is diluted as the episode goes on: the episode quantile grows with its length.
        """
        fit = self._fit
        rest = dof - (2 if pair else 1)
        if rest <= 0:
            return True
        total = float(fit.total(pair)[column])
        if total > self._quantile(fit.count, rest) + fit.allowance():
            return False
        if fit.seen <= fit.count or self.fit_samples <= 1:
            return True  # the window holds the whole episode (or the test is per sample)
        episode = float((fit.episode_pairs if pair else fit.episode_single)[column])
        if episode > _chi2_quantile(self._z_fit, fit.seen * rest) + fit.episode_allow:
            return False
        if fit.calm_seen < self.fit_samples or fit.calm_seen == fit.seen:
            return True
        # the calm samples alone (chosen by the input, not by the data: under the hypothesis
        # their sum is chi-square as well): a burn's allowance, which grows by tens per
        # sample, must not buy back a misfit the coast showed
        calm = float((fit.calm_pairs if pair else fit.calm_single)[column])
        return calm <= _chi2_quantile(self._z_fit, fit.calm_seen * rest) + fit.calm_allow

    def step(self, s: ParitySample) -> Verdict:
        geo = s.geo
        dof = geo.dof
        if dof <= 0:
            return Verdict(math.nan, math.nan)
        thr = float(self._thr[dof])
        d = s.D
        t = s.z * s.z * geo.inv_w
        evidence = t * self._inv_thr[dof]
        fit = self._fit
        if d <= thr and not fit.active:
            return Verdict(d, thr, evidence)  # the common case: nothing more to compute
        allow = float(np.dot(geo.w * self._allow_gain, s.u * s.u))
        if d <= thr:
            return self._quiet(s, t, d, geo, allow, thr, evidence)
        if not fit.active or fit.mask != geo.mask:
            fit.open(geo.mask, self.context.n, int(geo.pair_i.shape[0]), dof, geo.w)
        fit.quiet = 0
        ds = self._remember(s, t, d, geo, allow)
        v = self.isolate(s, t, ds, thr, evidence)
        if v.isolated:
            return v
        w = self._window_verdict(geo, d, thr, evidence)
        if w is not None:
            return w
        # Only where the set can isolate: there a culprit-less alarm in thrust is the healthy
        # errors' doing. A set that cannot isolate (four sensors) names no culprit for any
        # fault, so its alarm costs only validity, never a blame; widening it would keep the
        # estimate of a growing fault valid (a seed-4 ramp: 5.9x the healthy error).
        limit = float(detection_threshold(thr, allow)) if geo.isolable >= 1 else thr
        if d <= limit:
            # over the white-noise threshold but within what the healthy scale errors may add
            # under this input, and nobody to blame: no evidence of a fault (in a coast the
            # limit is the threshold itself)
            fit.quiet += 1
            return Verdict(d, limit, evidence)
        v.threshold = limit
        return v

    def _quiet(
        self,
        s: ParitySample,
        t: FloatArray,
        d: float,
        geo: SubsetGeometry,
        allow: float,
        thr: float,
        evidence: FloatArray,
    ) -> Verdict:
        """A sample under the threshold while an episode is open: into the window."""
        fit = self._fit
        self._remember(s, t, d, geo, allow)
        v = self._window_verdict(geo, d, thr, evidence)
        if v is not None:
            fit.quiet = 0
            return v
        fit.quiet += 1
        if fit.quiet >= self.fit_samples:
            fit.close()
        return Verdict(d, thr, evidence)

    def _window_verdict(
        self, geo: SubsetGeometry, d: float, thr: float, evidence: FloatArray
    ) -> Verdict | None:
        """A culprit named from the mean parity of the full episode window, or None.

        A persistent fault too small for one sample (an offset at the admissible error is
        5 sigma) stands out of the window's mean parity ``P = sum p_k`` over N samples:
        ``D_win = |P|^2 / N`` against the per-sample detection threshold, culprit
        ``j = argmax T_win_j = (v_j . P)^2 / (N w_jj)``, named when it beats every other
        sensor by the isolation margin, the remainder ``D_win - T_win_j`` passes the fit
        test (chi-square, r - 1 degrees of freedom, at ``fit_level``, plus the healthy
        allowance), and the samples scatter around their mean like noise,
        ``sum_k D_k - D_win`` within the chi-square quantile of (N - 1) r degrees of freedom
        (an offset is constant: two spikes of other sensors in the window, or a burst, are
        not). Size ``sigma_j (v_j . P) / (N w_jj)``.
        """
        fit = self._fit
        dof = geo.dof
        if fit.count < self.fit_samples or dof < 2:
            return None
        count = fit.count
        pm, zs = fit.means()
        d_win = float(pm @ pm) * count
        # the mean parity does not average healthy scale errors away (a 3 g burn makes 50 ppm
        # a constant 0.75 sigma): a mean is a detection only beyond what they may add, the
        # same allowance as the fit tests'
        allowance = fit.allowance()
        if d_win <= thr + allowance:
            return None
        t_win = zs * zs * geo.inv_w / count
        j = int(np.argmax(t_win))
        tj = float(t_win[j])
        others = np.delete(t_win, j)
        second = float(others.max()) if others.size else 0.0
        # the model is a constant offset: the samples must scatter around their mean like
        # noise (a spike of another sensor in the window does not), and the mean must fit j
        mean_limit, scatter_limit = self._window_limits(dof, count)
        scatter = fit.energy() - d_win
        if tj - second < self.margin or d_win - tj > mean_limit + allowance:
            return None
        if scatter > scatter_limit + allowance:
            return None
        if fit.seen > fit.count and not self._fits(j, False, dof):
            return None  # the samples before the window rejected "j alone"
        if self.scale_pair_rivals(zs / count, fit.mean_input(), geo, j):
            return None
        fit.named.add(j)
        fit.window_now.add(j)
        size = float(self.context.sigma[j] * zs[j] * geo.inv_w[j] / count)
        return Verdict(d, thr, evidence, True, (j,), (size,))

    def _remember(
        self, s: ParitySample, t: FloatArray, d: float, geo: SubsetGeometry, allow: float
    ) -> FloatArray:
        """Push this sample's remainders of every hypothesis into the fit window; returns the
        pairs' statistics ``D_S`` (`_pair_statistics`)."""
        if self._fit.mask != geo.mask:
            self._fit.open(geo.mask, self.context.n, int(geo.pair_i.shape[0]), geo.dof, geo.w)
        ds = _pair_statistics(s.z, geo)
        self._fit.push(d - t, d - ds, allow, s.p, s.z, s.u)
        return ds

    def scale_pair_rivals(self, z: FloatArray, u: FloatArray, geo: SubsetGeometry, j: int) -> bool:
        """Do two scale faults on sensors other than ``j`` explain ``z`` as well as ``j`` does?

        With two parity dimensions (five sensors in service) any two independent columns
        span the parity space: the pair (a, b) explains every parity exactly, with offsets
        ``[b_a, b_b] = sigma * G_S^-1 [z_a, z_b]`` (m/s^2). Those offsets are scale faults of
        ``b_a / u_a`` and ``b_b / u_b`` under the input ``u`` of the time, so where each is
        within `pair_scale_limit` the data cannot tell "j is off" from "a and b changed
        scale", and naming j would be a guess (two scale faults starting together under a
        burn along one axis look exactly like one offset, or one scale fault, of j). Where
        the input moves (a coast after the burn, a turn) the scale pair's parity follows it
        and an offset's does not, and an offset of j is named then; a scale fault of j
        follows the input as the pair does, until another axis is excited. With three or
        more parity dimensions a pair spans a plane of the parity space, which contains j's
        column only by coincidence: no rival.
        ``z`` and ``u`` are one sample's, or a window's means.
        """
        if geo.dof != 2 or self.pair_scale_limit <= 0.0 or geo.pair_i.shape[0] == 0:
            return False
        a, b = geo.pair_i, geo.pair_j
        size_a, size_b = _pair_offsets(z, geo, self.context.sigma)
        limit = self.pair_scale_limit
        rival = (
            (a != j)
            & (b != j)
            & (np.abs(size_a) <= limit * np.abs(u[a]))
            & (np.abs(size_b) <= limit * np.abs(u[b]))
        )
        return bool(rival.any())

    def isolate(
        self, s: ParitySample, t: FloatArray, ds: FloatArray, thr: float, evidence: FloatArray
    ) -> Verdict:
        """The isolation stage for a sample whose chi-square exceeded ``thr``, from its single
        statistics ``t`` (``T_j``) and its pairs' ``ds`` (``D_S``, overwritten here)."""
        z, u, d, geo = s.z, s.u, s.D, s.geo
        dof = geo.dof
        sigma = self.context.sigma
        j = int(np.argmax(t))
        tj = float(t[j])
        single_fits = dof == 1 or d - tj <= self._thr[dof - 1]
        if single_fits or self.max_faults < 2 or geo.pair_i.shape[0] == 0:
            others = np.delete(t, j)
            second = float(others.max()) if others.size else 0.0
            if (
                single_fits
                and tj - second >= self.margin
                and self._fits(j, False, dof)
                and not self.scale_pair_rivals(z, u, geo, j)
            ):
                self._fit.named.add(j)
                size = float(sigma[j] * z[j] * geo.inv_w[j])
                return Verdict(d, thr, evidence, True, (j,), (size,))
            return Verdict(d, thr, evidence, True)
        # two faults: the best of the independent pairs' D_S
        best = int(np.argmax(ds))
        dbest = float(ds[best])
        rest_ok = dof == 2 or d - dbest <= self._thr[dof - 2]
        ds[best] = -math.inf
        second = float(ds.max()) if ds.size > 1 else -math.inf
        if rest_ok and dof > 2 and dbest - second >= self.margin and self._fits(best, True, dof):
            a, b = int(geo.pair_i[best]), int(geo.pair_j[best])
            self._fit.named.update((a, b))
            self._fit.named_pairs.setdefault(a, set()).add(best)
            self._fit.named_pairs.setdefault(b, set()).add(best)
            size_a, size_b = _pair_offsets(z, geo, sigma)
            return Verdict(
                d, thr, evidence, True, (a, b), (float(size_a[best]), float(size_b[best]))
            )
        return Verdict(d, thr, evidence, True)

    def scan(self, block: Block) -> tuple[int, Verdict | None]:
        if self._fit.active:
            # an episode is open: every sample goes into its window, one by one
            return super().scan(block)
        dof = block.geo.dof
        count = block.t.shape[0]
        if dof <= 0:
            block.statistic[:] = math.nan
            block.threshold[:] = math.nan
            block.evidence[:] = 0.0
            return count, None
        thr = float(self._thr[dof])
        over = np.flatnonzero(thr < block.D)
        q = int(over[0]) if over.size else count
        block.statistic[:q] = block.D[:q]
        block.threshold[:q] = thr
        block.evidence[:q] = block.z[:q] ** 2 * (block.geo.inv_w * self._inv_thr[dof])
        if q == count:
            return q, None
        return q, self.step_row(block, q)


#: A sample whose healthy-error allowance is at most this (in units of the noise variance) is
#: calm: the healthy errors' parity is below one noise sigma there. The episode fit tests the
#: calm samples on their own as well (`GLT._fits`).
CALM_ALLOWANCE = 1.0


def detection_threshold(threshold: Any, allowance: Any) -> Any:
    """The per-sample limit on ``D`` once healthy scale errors may add a parity of energy
    ``allowance``: ``(sqrt(threshold) + sqrt(allowance))^2`` (float or array).

    A healthy array's parity is ``p = n + q``, white noise n plus the systematic ``q`` of
    its scale-factor errors under the input (``|q|^2`` up to the allowance
    ``sum_i w_ii (e0 u_i / sigma_i)^2``; zero in a coast). Whatever the direction of q,
    ``|p| > sqrt(threshold) + |q|`` needs ``|n| > sqrt(threshold)``, which white noise does
    with the budget's probability: in a 3 g burn a 50 ppm error is a constant 0.75 sigma on
    an axial sensor, and the white-noise threshold alone spent many times the budget there.
    """
    return (np.sqrt(threshold) + np.sqrt(allowance)) ** 2


def _pair_statistics(z: FloatArray, geo: SubsetGeometry) -> FloatArray:
    """``D_S = g11 z_i^2 + 2 g12 z_i z_j + g22 z_j^2`` of every independent pair S = (i, j)."""
    zi, zj = z[geo.pair_i], z[geo.pair_j]
    g = geo.pair_g
    out: FloatArray = g[:, 0] * zi * zi + 2.0 * g[:, 1] * zi * zj + g[:, 2] * zj * zj
    return out


def _pair_offsets(
    z: FloatArray, geo: SubsetGeometry, sigma: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Each pair's offsets (m/s^2) that explain the parity, ``sigma G^-1 [z_i, z_j]``."""
    i, j = geo.pair_i, geo.pair_j
    g = geo.pair_g
    zi, zj = z[i], z[j]
    return sigma[i] * (g[:, 0] * zi + g[:, 1] * zj), sigma[j] * (g[:, 1] * zi + g[:, 2] * zj)


def _normal_isf(p: float) -> float:
    """The standard normal quantile ``z`` with ``P(Z > z) = p`` (no scipy at construction)."""
    return -NormalDist().inv_cdf(p)


def _chi2_quantile(z: float, k: int) -> float:
    """Wilson-Hilferty: the chi-square(k) quantile at normal quantile z (k > 40: < 0.1 %)."""
    c = 2.0 / (9.0 * k)
    return k * (1.0 - c + z * math.sqrt(c)) ** 3


class _FitWindow:
    """The last ``size`` samples of an alarm episode, for the window tests of the GLT.

    ``single`` (size, n) holds ``D - T_j``, ``pairs`` (size, q) ``D - D_S``, ``allow`` (size,)
    the healthy-error allowance of each sample, ``parity`` (size, r), ``z`` and ``u`` (size, n)
    the samples' p, z and input; ``named`` the sensors the episode blamed, ``named_pairs`` the pairs
    (indices into the set's pair list) it named each of them with, ``window_now`` the sensors
    the window mean named in the latest sample; ``dof`` the parity dimensions of the set.
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self.active = False
        self.mask = -1
        self.count = 0
        self.quiet = 0
        self.named: set[int] = set()
        self.named_pairs: dict[int, set[int]] = {}
        self.window_now: set[int] = set()
        self.dof = 0
        self._next = 0
        # sums over every sample since the episode opened (seen of them)
        self.seen = 0
        self.episode_single: FloatArray = np.zeros(0)
        self.episode_pairs: FloatArray = np.zeros(0)
        self.episode_allow = 0.0
        # and the sums of p, z and the allowance's square root, for the episode's mean parity
        self.episode_p: FloatArray = np.zeros(0)
        self.episode_z: FloatArray = np.zeros(0)
        self.episode_root_allow = 0.0
        self.calm_p: FloatArray = np.zeros(0)
        self.calm_z: FloatArray = np.zeros(0)
        self.calm_root_allow = 0.0
        self.w: FloatArray = np.zeros(0)
        # the same over the calm samples (allowance below CALM_ALLOWANCE)
        self.calm_seen = 0
        self.calm_single: FloatArray = np.zeros(0)
        self.calm_pairs: FloatArray = np.zeros(0)
        self.calm_allow = 0.0
        self.single: FloatArray = np.zeros((size, 0))
        self.pairs: FloatArray = np.zeros((size, 0))
        self.parity: FloatArray = np.zeros((size, 0))
        self.z: FloatArray = np.zeros((size, 0))
        self.u: FloatArray = np.zeros((size, 0))
        self.allow: FloatArray = np.zeros(size)

    def open(self, mask: int, n: int, pairs: int, dof: int, w: FloatArray) -> None:
        self.active = True
        self.episode_p = np.zeros(max(dof, 0))
        self.episode_z = np.zeros(n)
        self.episode_root_allow = 0.0
        self.calm_p = np.zeros(max(dof, 0))
        self.calm_z = np.zeros(n)
        self.calm_root_allow = 0.0
        self.w = w
        self.mask = mask
        self.count = 0
        self.quiet = 0
        self._next = 0
        self.named = set()
        self.named_pairs = {}
        self.window_now = set()
        self.dof = dof
        self.seen = 0
        self.episode_single = np.zeros(n)
        self.episode_pairs = np.zeros(pairs)
        self.episode_allow = 0.0
        self.calm_seen = 0
        self.calm_single = np.zeros(n)
        self.calm_pairs = np.zeros(pairs)
        self.calm_allow = 0.0
        if self.single.shape[1] != n:
            self.single = np.zeros((self.size, n))
            self.z = np.zeros((self.size, n))
            self.u = np.zeros((self.size, n))
        if self.pairs.shape[1] != pairs:
            self.pairs = np.zeros((self.size, pairs))
        if self.parity.shape[1] != max(dof, 0):
            self.parity = np.zeros((self.size, max(dof, 0)))
        self.allow[:] = 0.0

    def close(self) -> None:
        self.active = False
        self.mask = -1
        self.count = 0
        self.quiet = 0
        self.named = set()
        self.named_pairs = {}
        self.window_now = set()

    def push(
        self,
        single: FloatArray,
        pairs: FloatArray,
        allow: float,
        p: FloatArray,
        z: FloatArray,
        u: FloatArray,
    ) -> None:
        k = self._next
        self.window_now = set()
        self.single[k] = single
        self.pairs[k] = pairs
        self.allow[k] = allow
        self.parity[k] = p
        self.z[k] = z
        self.u[k] = u
        self._next = (k + 1) % self.size
        self.count = min(self.count + 1, self.size)
        self.seen += 1
        self.episode_single += single
        self.episode_pairs += pairs
        self.episode_allow += allow
        self.episode_p += p
        self.episode_z += z
        self.episode_root_allow += math.sqrt(max(allow, 0.0))
        if allow <= CALM_ALLOWANCE:
            self.calm_seen += 1
            self.calm_single += single
            self.calm_pairs += pairs
            self.calm_allow += allow
            self.calm_p += p
            self.calm_z += z
            self.calm_root_allow += math.sqrt(max(allow, 0.0))

    def total(self, pair: bool) -> FloatArray:
        rows = (self.pairs if pair else self.single)[: self.count]
        out: FloatArray = rows.sum(axis=0)
        return out

    def means(self) -> tuple[FloatArray, FloatArray]:
        """(mean parity vector, sum of z) over the samples held."""
        k = self.count
        pm: FloatArray = self.parity[:k].mean(axis=0)
        zs: FloatArray = self.z[:k].sum(axis=0)
        return pm, zs

    def mean_input(self) -> FloatArray:
        """The mean input along every sensor's axis over the samples held."""
        out: FloatArray = self.u[: self.count].mean(axis=0)
        return out

    def allowance(self) -> float:
        return float(self.allow[: self.count].sum())

    def mean_remainder(self, column: int, calm: bool = False) -> float:
        """``N |mean p|^2 - N mean(z_j)^2 / w_jj`` over the episode (or its calm samples): the
        mean parity's part off sensor j's column, chi-square with r - 1 degrees of freedom
        when j alone is off by a constant amount (any amount)."""
        k = max(self.calm_seen if calm else self.seen, 1)
        sp, sz = (self.calm_p, self.calm_z) if calm else (self.episode_p, self.episode_z)
        wj = float(self.w[column])
        along = float(sz[column]) ** 2 / wj if wj > 0.0 else 0.0
        return max(float(sp @ sp) - along, 0.0) / k

    def mean_allowance(self, calm: bool = False) -> float:
        """What healthy scale errors may add to `mean_remainder`: they move the mean parity by
        at most the mean of each sample's allowance radius, ``N (mean sqrt(A))^2``."""
        if calm:
            return self.calm_root_allow**2 / max(self.calm_seen, 1)
        return self.episode_root_allow**2 / max(self.seen, 1)

    def energy(self) -> float:
        """``sum_k D_k`` over the samples held."""
        p = self.parity[: self.count]
        return float(np.einsum("ij,ij->", p, p))
