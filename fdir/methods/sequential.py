"""``sequential``: windowed scale-factor GLR plus a CUSUM for slow drift.

A scale-factor fault ``K_j = Kh_j (1 + e_j)`` adds ``e_j u_j`` to sensor j's measurement, with
``u_j = h_j . a`` its own axis reading, which the test rebuilds from the *other* sensors,
``u_j = h_j . a_hat_{G \\ j} = m_j - b_j`` (a reading rebuilt with sensor j in the estimate would
carry j's own fault, and in a four-sensor layout a fault of one sensor would then correlate with
every other sensor's reading). Sensor j's leave-one-out residual
``b_j = sigma_j z_j / w_jj`` (see `fdir.methods.glt`) has variance ``sigma_j^2 / w_jj``, so per
sample, in whitened units,

    x1_j = u_j b_j / var(b_j) = u_j z_j / sigma_j,
    x2_j = u_j^2 / var(b_j) = u_j^2 w_jj / sigma_j^2.

Windowed GLR (exponential forgetting ``lambda = exp(-1 / (window_s rate))``):
``A = sum lambda^k x1``, ``B = sum lambda^k x2``, ``B2 = sum lambda^2k x2``; the weighted
least-squares scale error is ``e_j = A / B`` with standard error ``sqrt(B2) / B`` and
``GLR_j = A^2 / B2`` (chi-square(1) when healthy).

CUSUM (two-sided), on the log-likelihood ratio of "sensor j's scale error is +-e1" against "every
scale error is within +-e0" (e1 the admissible, e0 the largest healthy error). The other sensors'
healthy errors leak into ``b_j`` through the leave-one-out estimate, ``b_j = sum_i L_ji m_i``
(``L_jj = 1``), by at most ``e0 sum_{i != j} |L_ji u_i|``; with ``kappa_j = sum_i |L_ji u_i|``
the worst-case means along ``sign(u_j)`` are ``mu0 = e0 kappa_j`` (healthy) and
``mu1 = e1 |u_j| - e0 (kappa_j - |u_j|)`` (failed), so

    D_j = max(mu1 - mu0, 0) = max((e1 + e0) |u_j| - 2 e0 kappa_j, 0),
    g+ = max(0, g+ + D_j (sign(u_j) b_j - (e0 + e1) |u_j| / 2) / var(b_j)),

and the mirror ``g-``. A sample in which the leak could hide a failure (``D_j = 0``, e.g. a
lateral sensor during a 3 g burn along x) adds nothing. The memory is driven by excitation, not
time: during a coast ``u = 0`` and the evidence waits for the next burn. Decision ``g > h``,
h from the false-alarm budget (Lorden's bound).

Excitation: a batch whose largest axis reading is below ``min_excitation`` (0.1 m/s^2: a 1 %
scale error there is 1e-3 m/s^2, half the noise) neither adds to the window nor ages it, so
a coast does not let old burn data and new noise drift against each other in the window GLRs.

Rate: the scale-factor test needs no 200 Hz. Samples are averaged in batches of ``decimate``
(default 4) with one sensor set (a batch is dropped when the set changes); each batch enters
the sums and CUSUMs with weight ``c`` = its sample count (``x1 = c u_bar z_bar / sigma`` and so
on), which equals the per-sample sums while u is steady over the batch. The verdict of the
last batch stands for the samples until the next one.

Detection by the window as well: the CUSUM's worst-case leak bound gives up while every
sensor is excited at once (seven skew sensors under a burn along x: ``D_j = 0`` for all of
them), but the window goes on measuring each scale error to a few ppm. A window estimate
that, less the root-sum-square leak of the other sensors' healthy errors (``e0 sqrt(sum_{i !=
j} (L_ji u_i)^2)`` per batch, averaged like the estimate), lies beyond both the minimum-error
midpoint and ``z_window`` standard errors, ``|e_j| - leak_j > max((e0 + e1) / 2, z_window
se_j)``, measured to ``se_j <= (e1 - e0) / 8`` (the precision the midpoint threshold assumes),
is a detection on its own (no healthy sensor's own error reaches the midpoint: their bound is
e0), given two parity dimensions or more (with one, as on four sensors, every leave-one-out
residual is the same scalar and a faulty sensor's error moves every window estimate).

Isolation: when a CUSUM fires (or a window estimate is decisive), the culprit is the sensor
whose window estimate lies farthest outside the healthy band, ``X_j = ((|e_j| - e0)+ /
se_j)^2`` (the CUSUMs, with their worst-case leak bounds, detect but are not fair to compare;
the plain GLR ``(e_j / se_j)^2`` is not either: after a 3 g burn it measures a healthy x
sensor's 1e-4 to a few ppm and outweighs a lateral sensor's fault seen on a 1 m/s^2 burn),
named only when its own CUSUM fired (or its window estimate is decisive), it beats every
other explanation -- a scale error or an offset of any other sensor, the offset's likewise
beyond what a healthy scale error can fake,
``X_bias_i = ((|sum lambda^k c z_i| - e0 sum lambda^k c w_ii |u_i| / sigma_i)+)^2 /
(sum lambda^2k c w_ii)`` on the same window -- by
``max(isolation_margin, relative_margin * X_j)`` (small model errors, such as the other
sensors' healthy scale errors, grow with the GLR), its estimated error exceeds the windowed
threshold ``max((e0 + e1) / 2, z_window * se)`` (the minimum-error midpoint, bounded below by the
false-alarm budget), and it has won ``hold`` batches in a row; otherwise unisolated. A named
culprit stays named while its own CUSUM stays above h (or its window estimate stays decisive)
and no other explanation overtakes it
(the window estimates hover around their thresholds while a drift crosses them). Two
sensors whose ``u`` sequences are proportional over the window (a burn along one axis only)
cannot be told apart, and are not.

When the leave-one-out estimates name nobody, the joint fit of every scale error may
(`fdir.joint_scale`): a sensor whose single fault explains the window (or that belongs to every
pair that does) is named when its error lies beyond its band and the midpoint in *every*
explanation that keeps the other sensors healthy, not only in the minimum-norm estimate. A
uniform error of all sensors moves no parity; on four sensors the window leaves it free, and
the minimum-norm estimate spreads one sensor's fault over all four. With one parity dimension
the leave-one-out estimates are one scalar residual regressed on each reading, so the
best-excited sensor's estimate and CUSUM stand out whoever is faulty, and there only the joint
fit isolates.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from fdir.geometry import FloatArray
from fdir.joint_scale import (
    JointFit,
    StructuralAmbiguity,
    error_range,
    joint_fit,
    named_culprits,
)
from fdir.methods import register_method
from fdir.methods.base import Block, DiagnosisMethod, MethodContext, ParitySample, Verdict
from fdir.reconstruction import COVER_TOLERANCE, SubsetGeometry

#: Two parity columns whose |cos| lies within this of 1 are parallel (the same line).
_PARALLEL_TOLERANCE = 1e-6


def _recursive(x: FloatArray, ell: FloatArray, a0: FloatArray) -> FloatArray:
    """``A_k = exp(-ell_k) A_{k-1} + x_k`` for rows k of x (K, n), from ``A_{-1} = a0``.

    Vectorised as ``A_k = exp(-L_k) (a0 + sum_{i<=k} x_i exp(L_i))`` with ``L`` the running sum
    of ``ell``, in chunks over which L grows by at most 30 (no overflow).
    """
    out = np.empty_like(x)
    total = np.cumsum(ell)
    prev = a0
    start, count = 0, x.shape[0]
    while start < count:
        base = float(total[start - 1]) if start > 0 else 0.0
        end = max(int(np.searchsorted(total, base + 30.0, side="right")), start + 1)
        w = np.exp(total[start:end] - base)[:, None]
        out[start:end] = (prev + np.cumsum(x[start:end] * w, axis=0)) / w
        prev = out[end - 1]
        start = end
    return out


@register_method("sequential")
class Sequential(DiagnosisMethod):
    """Windowed scale-factor GLR with CUSUM detection (see the module docstring).

    Options
    -------
    window_s : float
        Time constant of the window (default from the ThresholdSet, 20 s).
    isolation_margin : float
        Absolute GLR margin of the culprit over the runner-up (chi-square units).
    relative_margin : float
        Margin as a fraction of the culprit's GLR (default 0.05), to stay clear of the small
        model errors (other sensors' healthy scale errors) that large GLRs would magnify.
    cusum_h : float
        CUSUM decision level (default from the false-alarm budget).
    decimate : int
        Samples per batch (default 4; 1 = every sample on its own).
    hold : int
        Batches in a row the same culprit must win before it is named (default 25: 0.5 s).
    min_excitation : float
        A batch whose largest axis reading is below this (m/s^2, default 0.1) carries no
        scale-factor information: it neither adds to the window nor ages it.
    joint_z : float
        Standard errors beyond the healthy error e0 that the joint fit allows a sensor it
        takes for healthy (default 1; `fdir.joint_scale`). As the window grows the band
        tends to e0 itself, which every healthy sensor keeps by definition; a small z vetoes
        a wrong culprit sooner and delays a right one only while the estimates are noisy.
    joint_every : int
        Batches of an alarm between two tries of the joint fit to name a culprit the
        leave-one-out estimates do not (default 125: 2.5 s at 200 Hz and 4 samples a batch).
    """

    def __init__(self, context: MethodContext, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(context, options)
        th = context.thresholds
        window = self.take_option("window_s", th.window_s, minimum=1e-3)
        self.margin = self.take_option("isolation_margin", th.isolation_margin, minimum=0.0)
        self.relative_margin = self.take_option("relative_margin", 0.05, minimum=0.0, maximum=1.0)
        self.h = self.take_option("cusum_h", th.cusum_h, minimum=0.0)
        self.decimate = int(self.take_option("decimate", 4, minimum=1, maximum=1000, integer=True))
        self.min_excitation = self.take_option("min_excitation", 0.1, minimum=0.0)
        self.hold = int(self.take_option("hold", 25, minimum=1, integer=True))
        self.joint_z = self.take_option("joint_z", 1.0, minimum=0.0)
        self.joint_every = int(self.take_option("joint_every", 125, minimum=1, integer=True))
        self._joint_wait = 0
        self.finish_options()
        n = context.n
        self.lam = math.exp(-1.0 / (window * context.rate_hz))
        self.e0 = th.healthy_scale_error
        self.e1 = th.admissible_scale_error
        self.midpoint = 0.5 * (self.e0 + self.e1)
        self._se_ref = (self.e1 - self.e0) / 8.0
        self._structural = StructuralAmbiguity(context.array.H)
        self._window_detects = True
        self.z_window = th.z_window
        self._k1 = self.e1 + self.e0
        self._k2 = 2.0 * self.e0
        self._k3 = 0.5 * (self.e0 + self.e1)
        self._terms: dict[int, tuple[FloatArray, FloatArray, FloatArray, FloatArray]] = {}
        self._leaks: dict[int, FloatArray] = {}
        self._twins: dict[int, npt.NDArray[np.bool_]] = {}
        self._member_flags: dict[int, npt.NDArray[np.bool_]] = {}
        # sensors of the current set whose parity column is parallel to another's
        self._twinned: npt.NDArray[np.bool_] = np.zeros(n, dtype=bool)
        self._inv_sigma: FloatArray = 1.0 / context.sigma
        self._inv_sigma2: FloatArray = self._inv_sigma**2
        self._inv_h = 1.0 / self.h if self.h > 0.0 else math.inf
        self._n = n
        # state rows: A, B, B2, g+, g-, and the bias windows Ab = sum lambda^k c z_bar,
        # B2b = sum lambda^2k c w (the competing explanation "sensor i has an offset"),
        # Bb = sum lambda^k c w and Ub = sum lambda^k c w |u| (the offset a healthy scale error
        # can fake: e0 |u|)
        # and Lk = sum lambda^k c |u| sqrt(sum_{i != j} (L_ji u_i)^2) / var(b), the root-sum-square
        # leak of the other sensors' healthy scale errors into the scale estimate
        self.state: FloatArray = np.zeros((10, n))
        # the window's Gram matrix of the scale-error signatures, G_ab = sum lambda^k c
        # (u_a / sigma_a) (u_b / sigma_b) W_ab (its diagonal is B): the joint fit of several
        # sensors' scale errors at once, which tells two faults from a third sensor's one
        self._gram: FloatArray = np.zeros((n, n))
        self._batch_mask = -1
        self._sum: FloatArray = np.zeros(0)
        self._count = 0
        self._quiet = Verdict(0.0, self.h, np.zeros(n))
        self._last = self._quiet
        self._latched = -1
        self._latched_by_joint = False
        self._candidate, self._streak = -1, 0

    def reset(self) -> None:
        self.state[:] = 0.0
        self._gram[:] = 0.0
        self._batch_mask = -1
        self._count = 0
        self._quiet = Verdict(0.0, self.h, np.zeros(self._n))
        self._last = self._quiet
        self._latched = -1
        self._latched_by_joint = False
        self._candidate, self._streak = -1, 0
        self._joint_wait = 0

    def _geometry_terms(
        self, geo: SubsetGeometry
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(|L|, 1 / var(b), sigma / w, sigma (1 / w - 1)) of a sensor set, cached by mask."""
        terms = self._terms.get(geo.mask)
        if terms is None:
            sig = self.context.sigma
            # b = L m with L = diag(sigma inv_w) W diag(1 / sigma)
            lmat = (sig * geo.inv_w)[:, None] * geo.W / sig[None, :]
            # u_loo = m - b = u + sigma z - sigma z / w: the reading rebuilt without j itself
            loo = np.where(geo.inv_w > 0.0, sig * (geo.inv_w - 1.0), 0.0)
            terms = (np.abs(lmat), geo.w * self._inv_sigma2, sig * geo.inv_w, loo)
            self._terms[geo.mask] = terms
        return terms

    def _leak_matrix(self, geo: SubsetGeometry) -> FloatArray:
        """``L_ji^2`` off the diagonal: ``leak_j^2 = sum_{i != j} L_ji^2 u_i^2`` (cached)."""
        lsq = self._leaks.get(geo.mask)
        if lsq is None:
            labs = self._geometry_terms(geo)[0]
            lsq = labs * labs
            np.fill_diagonal(lsq, 0.0)
            self._leaks[geo.mask] = lsq
        return lsq

    def _twins_of(self, geo: SubsetGeometry) -> npt.NDArray[np.bool_]:
        """Sensors whose parity column is parallel to another sensor's in the set (cached).

        An offset of such a sensor and an offset of its twin move the parity vector along the
        same line: no parity test can tell the two apart.
        """
        twins = self._twins.get(geo.mask)
        if twins is None:
            d = np.sqrt(np.diag(geo.W))
            covered = d > math.sqrt(COVER_TOLERANCE)
            ds = np.where(covered, d, 1.0)
            cos = np.abs(geo.W) / np.outer(ds, ds)
            np.fill_diagonal(cos, 0.0)
            cos[~covered, :] = 0.0
            cos[:, ~covered] = 0.0
            twins = (cos > 1.0 - _PARALLEL_TOLERANCE).any(axis=1)
            self._twins[geo.mask] = twins
        return twins

    # -- per sample -------------------------------------------------------------------------

    def step(self, s: ParitySample) -> Verdict:
        geo = s.geo
        if geo.mask != self._batch_mask or self._sum.shape != s.y.shape:
            self._batch_mask = geo.mask
            self._sum = np.zeros(s.y.shape[0])
            self._count = 0
        np.add(self._sum, s.y, out=self._sum)
        self._count += 1
        if self._count < self.decimate:
            return self._last
        c = self._count
        mean = self._sum / c
        self._sum[:] = 0.0
        self._count = 0
        n = self._n
        r = geo.dof
        self._last = self._batch(geo, c, mean[3 : 3 + n], mean[3 + n + r :])
        return self._last

    def _batch(self, geo: SubsetGeometry, c: int, u: FloatArray, z: FloatArray) -> Verdict:
        """Update the sums and CUSUMs with one batch of c samples (means u, z)."""
        st = self.state
        labs, inv_var, kb, loo = self._geometry_terms(geo)
        u = u - z * loo  # each sensor's reading rebuilt from the others
        # window sums: x1 = c u b / var(b) = c u z / sigma, x2 = c u^2 / var(b)
        if float(np.abs(u).max()) >= self.min_excitation:
            x2 = (c * u * u) * inv_var
            lam = self.lam**c
            st[0] = lam * st[0] + (c * u * z) * self._inv_sigma
            st[1] = lam * st[1] + x2
            st[2] = lam * lam * st[2] + x2
            st[5] = lam * st[5] + c * z
            st[6] = lam * lam * st[6] + c * geo.w
            st[7] = lam * st[7] + c * geo.w
            st[8] = lam * st[8] + (c * geo.w) * np.abs(u)
            leak = np.sqrt(self._leak_matrix(geo) @ (u * u))
            st[9] = lam * st[9] + (c * np.abs(u) * leak) * inv_var
            x = u * self._inv_sigma
            self._gram *= lam
            self._gram += (c * np.outer(x, x)) * geo.W
        # CUSUM increments: c D (+-sign(u) b - mid) / var(b)
        au = np.abs(u)
        d = np.maximum(self._k1 * au - self._k2 * (labs @ au), 0.0) * (c * inv_var)
        pos = d * (np.sign(u) * z * kb)
        mid = d * au * self._k3
        np.maximum(st[3] + pos - mid, 0.0, out=st[3])
        np.maximum(st[4] - pos - mid, 0.0, out=st[4])
        g = np.maximum(st[3], st[4])
        gmax = float(g.max())
        evidence = g * self._inv_h
        # one parity dimension (four sensors): every leave-one-out residual is the same scalar,
        # a faulty sensor's error moves every window estimate, and none is decisive alone
        self._window_detects = geo.dof >= 2
        window = self._window_detects and bool(self._window_flags(st[0], st[1], st[2], st[9]).any())
        if gmax <= self.h and not window:
            return Verdict(gmax, self.h, evidence)
        self._twinned = self._twins_of(geo)
        return self._isolate(g, gmax, evidence)

    def _window_flags(
        self, a: FloatArray, b: FloatArray, b2: FloatArray, lk: FloatArray
    ) -> npt.NDArray[np.bool_]:
        """Sensors whose window estimate alone is decisive (one window (n,) or rows (K, n)).

        The CUSUM's worst-case leak bound gives up when every sensor is excited at once (a
        burn along x seen by seven skew sensors), while the window still measures each scale
        error to ppm. An estimate is decisive when, after the root-sum-square leak of the other
        sensors' healthy errors (``e0 Lk / B``), it still lies beyond the minimum-error
        midpoint (no healthy sensor's own error gets there: their bound is e0) by more than
        the budget's ``z_window`` standard errors, and the window measures it at least as
        precisely as the midpoint threshold assumes (``se <= (e1 - e0) / 8``,
        `fdir.thresholds.ThresholdSet.scale_midpoint`): a sensor whose own axis reading is
        nearly zero gets estimates of tens of percent, and the window, tested every batch,
        would otherwise spend far more than the budget on them.
        """
        ok = b > 0.0
        bs = np.where(ok, b, 1.0)
        e = np.abs(a) / bs - self.e0 * lk / bs
        se = np.sqrt(np.where(ok, b2, 0.0)) / bs
        flags: npt.NDArray[np.bool_] = (
            ok & (se <= self._se_ref) & (e > np.maximum(self.midpoint, self.z_window * se))
        )
        return flags

    def unlatch(self) -> None:
        """Forget a named culprit and the streak towards one (a caller overruled them)."""
        self._latched = -1
        self._latched_by_joint = False
        self._candidate, self._streak = -1, 0

    def estimates(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Window estimates per sensor: (scale error e, its standard error, GLR)."""
        a, b, b2 = self.state[0], self.state[1], self.state[2]
        ok = b > 0.0
        bs = np.where(ok, b, 1.0)
        e = np.where(ok, a / bs, 0.0)
        se = np.where(ok, np.sqrt(b2) / bs, math.inf)
        glr = np.where(b2 > 0.0, a * a / np.where(b2 > 0.0, b2, 1.0), 0.0)
        return e, se, glr

    def excess(self) -> tuple[FloatArray, FloatArray]:
        """Window evidence beyond what healthy sensors may show: (scale, offset) per sensor.

        A healthy sensor's scale error may reach e0, and under a strong burn the window
        measures it to a few ppm, so the plain GLR ``(e / se)^2`` of a healthy x sensor after a
        3 g burn dwarfs that of a lateral sensor whose scale fault was seen on a 1 m/s^2 burn.
        What tells a fault is the distance from the healthy band: ``((|e| - e0)+ / se)^2`` for
        the scale error, and for the offset explanation ``((|Ab| - e0 Ub / sigma)+)^2 / B2b``,
        the offset beyond what a healthy scale error e0 makes of the sensor's own reading.
        """
        st = self.state
        a, b, b2 = st[0], st[1], st[2]
        scale = np.maximum(np.abs(a) - self.e0 * b, 0.0) ** 2 / np.where(b2 > 0.0, b2, np.inf)
        ab, b2b, ub = st[5], st[6], st[8]
        band = self.e0 * ub * self._inv_sigma
        offset = np.maximum(np.abs(ab) - band, 0.0) ** 2 / np.where(b2b > 0.0, b2b, np.inf)
        return scale, offset

    def _isolate(self, g: FloatArray, gmax: float, evidence: FloatArray) -> Verdict:
        e, se, _glr = self.estimates()
        glr, glr_bias = self.excess()
        # a sensor out of the set keeps its window sums (its history) but is no candidate,
        # nor a rival: it is out already, and its stale sums would outweigh the next culprit
        in_set = self._members(self._batch_mask)
        glr = np.where(in_set, glr, 0.0)
        glr_bias = np.where(in_set, glr_bias, 0.0)
        st = self.state
        decisive = self._window_flags(st[0], st[1], st[2], st[9]) & self._window_detects & in_set
        held = self._latched
        joint_fired = self._joint_fired(g)
        if held >= 0 and self._latched_by_joint:
            # a culprit the joint fit named stays named while the alarm lasts and the joint
            # fit, asked again every `joint_every` batches, still names it (the leave-one-out
            # ranking that did not name it would drop it at once: with one parity dimension
            # the best-excited sensor leads it whoever is faulty)
            if joint_fired[held] and (
                not self._joint_due() or held in self._joint_candidates(joint_fired, glr, glr_bias)
            ):
                return Verdict(gmax, self.h, evidence, True, (held,), (float(e[held]),), "scale")
        elif held >= 0:
            rivals = np.concatenate([np.delete(glr, held), self._offset_rivals(glr_bias, held)])
            fired = g[held] > self.h or bool(decisive[held])
            if fired and glr[held] >= float(rivals.max(initial=0.0)):
                # a culprit once named stays named while its own CUSUM stays above h (or its
                # window estimate stays decisive) and it is still the best explanation
                return Verdict(gmax, self.h, evidence, True, (held,), (float(e[held]),), "scale")
            if not self._window_detects and held in self._joint_candidates(
                joint_fired, glr, glr_bias
            ):
                # one parity dimension: the ranking is no judge (see above), the joint fit is
                self._latched_by_joint = True
                self._joint_wait = self.joint_every
                return Verdict(gmax, self.h, evidence, True, (held,), (float(e[held]),), "scale")
        self._latched = -1
        self._latched_by_joint = False
        # the culprit is the sensor whose scale error lies farthest outside the healthy band
        # (the CUSUMs are detectors with worst-case leak bounds and are not compared)
        j = int(np.argmax(glr))
        best = float(glr[j])
        # competitors: a scale error, or an offset, of any other sensor beyond the healthy band
        # (an offset of j itself names the same culprit; its type is the classifier's business)
        others = np.concatenate([np.delete(glr, j), self._offset_rivals(glr_bias, j)])
        second = float(others.max()) if others.size else 0.0
        # the healthy errors of the other sensors (up to e0) can shift each GLR by a cross term
        # of about 2 e0 / |e_j| of itself: a culprit must win by more than that
        e_j = abs(float(e[j]))
        rel = self.relative_margin
        margin = max(self.margin, rel * best)
        threshold_e = max(self.midpoint, self.z_window * float(se[j]))
        fired = g[j] > self.h or bool(decisive[j])
        if fired and best - second >= margin and e_j > threshold_e:
            # the same culprit must win `hold` batches in a row (a wrong one can win briefly
            # while a burn ramps up and the regressors are still small and noisy)
            self._streak = self._streak + 1 if j == self._candidate else 1
            self._candidate = j
            if self._streak >= self.hold and self._joint_explains(j):
                self._latched = j
                return Verdict(gmax, self.h, evidence, True, (j,), (float(e[j]),), "scale")
        else:
            self._candidate, self._streak = -1, 0
        named = -1
        if self._candidate < 0 and self._joint_due():
            named = self._joint_culprit(joint_fired, glr, glr_bias)
        if named >= 0:
            self._latched = named
            self._latched_by_joint = True
            self._candidate, self._streak = -1, 0
            return Verdict(gmax, self.h, evidence, True, (named,), (float(e[named]),), "scale")
        return Verdict(gmax, self.h, evidence, True)

    def _joint_culprit(
        self, fired: npt.NDArray[np.bool_], scale_excess: FloatArray, offset_excess: FloatArray
    ) -> int:
        """A culprit the joint fit names when the leave-one-out estimates name none, or -1.

        Two faults leak into every other sensor's leave-one-out estimate, and a healthy
        sensor's can then rival the faulty ones so that none wins by the margin; the joint
        fit does not have that leak. Asked every ``joint_every`` batches of an alarm
        (`_joint_due`: it solves a few dozen small feasibility problems), it names the sensor of
        `fdir.joint_scale.named_culprits` farthest outside its band: its error must lie
        beyond its band and the minimum-error midpoint in every explanation that keeps the
        other sensors healthy (`_least_error`), and its own CUSUM must have fired (any CUSUM
        with one parity dimension, where they all watch the same residual).
        """
        excess = self._joint_candidates(fired, scale_excess, offset_excess)
        if not excess:
            return -1
        return max(excess, key=lambda j: excess[j])

    def _joint_due(self) -> bool:
        """Is the joint fit to be asked in this batch? (every ``joint_every`` batches)"""
        self._joint_wait -= 1
        if self._joint_wait > 0:
            return False
        self._joint_wait = self.joint_every
        return True

    def _joint_fired(self, g: FloatArray) -> npt.NDArray[np.bool_]:
        """The sensors whose alarm lets the joint fit name them.

        Each sensor's own CUSUM; with one parity dimension any CUSUM: every CUSUM then
        watches the same scalar residual, and which of them fires says that something is
        wrong, not which sensor (on four sensors the best-excited sensor's fires first
        whoever is faulty); the joint fit tells them apart.
        """
        fired = g > self.h
        if not self._window_detects:
            fired = np.full_like(fired, bool(fired.any()))
        return fired

    def _joint_candidates(
        self, fired: npt.NDArray[np.bool_], scale_excess: FloatArray, offset_excess: FloatArray
    ) -> dict[int, float]:
        """The sensors the joint fit may name now, each with its error over its band.

        ``fired`` from `_joint_fired`; ``scale_excess`` and ``offset_excess`` the window's
        `excess`, zero for the sensors out of the set (as `_isolate` ranks them).
        """
        in_set = self._members(self._batch_mask)
        out = [int(i) for i in np.flatnonzero(~in_set)]
        fit = self.joint_fit()
        structural = self._structural.of(fit.active)
        # a culprit's alarm must have fired, and its own error must lie beyond its band and
        # beyond the minimum-error midpoint in every explanation that names it alone; the
        # joint fit knows scale errors only: an offset of another sensor that explains the
        # window better than j's scale error (the leave-one-out rivals) leaves j unnamed
        excess: dict[int, float] = {}
        for j in named_culprits(fit, structural, out):
            if not (fired[j] and in_set[j]):
                continue
            if float(self._offset_rivals(offset_excess, j).max(initial=0.0)) >= scale_excess[j]:
                continue
            size = self._least_error(fit, j, out)
            if size > float(fit.tolerance[j]) and size > self.midpoint:
                excess[j] = size / float(fit.tolerance[j])
        return excess

    @staticmethod
    def _least_error(fit: JointFit, j: int, out: list[int]) -> float:
        """The smallest size sensor j's scale error takes in the window's explanations.

        When j alone explains the window, the smallest |e_j| over the free directions that
        keep every other sensor healthy (`fdir.joint_scale.error_range`: on four sensors the
        common error of all of them is free, and the minimum-norm estimate spreads j's fault
        over every sensor). When only pairs with j do, j's minimum-norm estimate, provided no
        free direction moves it (else 0: its error is not measured).
        """
        bounds = error_range(fit, j, out)
        if bounds is not None:
            lo, hi = bounds
            return 0.0 if lo <= 0.0 <= hi else min(abs(lo), abs(hi))
        scale = max(float(np.abs(fit.free).max(initial=0.0)), 1e-300)
        if float(np.abs(fit.free[j]).max(initial=0.0)) > 1e-9 * scale:
            return 0.0
        return abs(float(fit.estimate[j]))

    def joint_fit(self) -> JointFit:
        """The window's joint estimate of every sensor's scale error (`fdir.joint_scale`)."""
        st = self.state
        b, b2 = st[1], st[2]
        kappa = np.where(b > 0.0, b2 / np.where(b > 0.0, b, 1.0), 0.0)
        return joint_fit(self._gram, st[0], kappa, self.e0, self.joint_z, self._se_ref)

    def _members(self, mask: int) -> npt.NDArray[np.bool_]:
        """The sensors of the set ``mask`` as flags (cached)."""
        flags = self._member_flags.get(mask)
        if flags is None:
            flags = np.array([(mask >> i) & 1 == 1 for i in range(self._n)], dtype=bool)
            self._member_flags[mask] = flags
        return flags

    def _joint_explains(self, j: int) -> bool:
        """Does naming j agree with the joint fit? If not, start the streak again.

        The leave-one-out estimates compete one sensor at a time; two faults can make a
        third sensor's estimate the largest. The joint fit names j only when the single
        fault {j} leaves every other sensor within its healthy band, or when j belongs to
        every pair that does and no fault set without j does (`fdir.joint_scale.explains`).
        Sensors already out of the set (their history is still in the window) need not be
        healthy in any explanation.
        """
        out = [int(i) for i in np.flatnonzero(~self._members(self._batch_mask))]
        fit = self.joint_fit()
        structural = self._structural.of(fit.active)
        if j in named_culprits(fit, structural, [i for i in out if i != j]):
            return True
        self._candidate, self._streak = -1, 0
        return False

    def _offset_rivals(self, glr_bias: FloatArray, j: int) -> FloatArray:
        """The offset explanations that compete with a scale fault of sensor j.

        Every other sensor's offset; and j's own offset when j's parity column is parallel to
        another sensor's: then an offset seen along j's column may as well be its twin's, and
        only the time course of u_j (a scale fault follows it, an offset does not) can name j.
        Without this, an offset of a strongly excited sensor (its healthy band e0 |u| wide)
        lost to a scale fault of its weakly excited twin: on `seed-6` without z, an offset of
        S3 under a burn along x had S2 named "scale" and confirmed (issue 10.2).
        """
        if self._twinned[j]:
            return glr_bias
        return np.delete(glr_bias, j)

    # -- vectorised block -------------------------------------------------------------------

    def scan(self, block: Block) -> tuple[int, Verdict | None]:
        count = block.t.shape[0]
        geo = block.geo
        n = self._n
        r = geo.dof
        if geo.mask != self._batch_mask or self._sum.shape[0] != block.y.shape[1]:
            self._batch_mask = geo.mask
            self._sum = np.zeros(block.y.shape[1])
            self._count = 0
        if not self._last.quiet:
            return 0, self.step_row(block, 0)
        dec = self.decimate
        first = dec - self._count  # samples until the pending batch completes
        ends = np.arange(first - 1, count, dec)  # sample index completing each batch
        k = ends.shape[0]
        if k == 0:
            self._sum += block.y.sum(axis=0)
            self._count += count
            self._fill(block, slice(0, count), self._last)
            return count, None
        cs = np.cumsum(block.y, axis=0)
        sums = cs[ends].copy()
        sums[1:] -= cs[ends[:-1]]
        sums[0] += self._sum
        mean = sums / dec
        u = mean[:, 3 : 3 + n]
        z = mean[:, 3 + n + r :]
        st = self.state
        labs, inv_var, kb, loo = self._geometry_terms(geo)
        u = u - z * loo
        # batches without excitation neither add to the window nor age it
        informative = np.abs(u).max(axis=1) >= self.min_excitation
        x1 = (dec * u * z) * self._inv_sigma * informative[:, None]
        x2 = (dec * u * u) * inv_var * informative[:, None]
        ell = informative * (-dec * math.log(self.lam))
        # A_k = lam_k A_{k-1} + x1_k (and every other window sum likewise) with
        # lam_k = exp(-ell_k), or lam_k^2 for B2 and B2b: one recursion per forgetting factor
        wb = np.broadcast_to(dec * geo.w, z.shape) * informative[:, None]
        leak = np.sqrt((u * u) @ self._leak_matrix(geo).T)
        xl = (dec * np.abs(u) * leak) * inv_var * informative[:, None]
        once = _recursive(
            np.hstack([x1, x2, dec * z * informative[:, None], wb, wb * np.abs(u), xl]),
            ell,
            np.concatenate([st[0], st[1], st[5], st[7], st[8], st[9]]),
        )
        a, b, ab, bb, ub, lk = np.hsplit(once, 6)
        twice = _recursive(np.hstack([x2, wb]), 2.0 * ell, np.concatenate([st[2], st[6]]))
        b2, b2b = np.hsplit(twice, 2)
        au = np.abs(u)
        d = np.maximum(self._k1 * au - self._k2 * (au @ labs.T), 0.0) * (dec * inv_var)
        pos = d * (np.sign(u) * z * kb)
        mid = d * au * self._k3
        # Lindley: g_k = S_k - min(0, min_{i<=k} S_i) with S_k = g_0 + cumsum(increments)
        sp = st[3] + np.cumsum(pos - mid, axis=0)
        gp = sp - np.minimum(np.minimum.accumulate(sp, axis=0), 0.0)
        sm = st[4] + np.cumsum(-pos - mid, axis=0)
        gm = sm - np.minimum(np.minimum.accumulate(sm, axis=0), 0.0)
        g = np.maximum(gp, gm)
        gmax = g.max(axis=1)
        self._window_detects = geo.dof >= 2
        flagged = self._window_flags(a, b, b2, lk).any(axis=1) & self._window_detects
        over = np.flatnonzero((gmax > self.h) | flagged)
        kq = int(over[0]) if over.size else k  # batches that stay quiet
        # samples before the first batch end keep the previous verdict
        self._fill(block, slice(0, int(ends[0])), self._last)
        if kq > 0:
            ev = g[:kq] * self._inv_h
            idx = np.arange(int(ends[0]), int(ends[kq - 1]) + 1)
            which = np.searchsorted(ends, idx, side="right") - 1
            block.statistic[idx] = gmax[which]
            block.threshold[idx] = self.h
            block.evidence[idx] = ev[which]
            st[0], st[1], st[2] = a[kq - 1], b[kq - 1], b2[kq - 1]
            st[3], st[4] = gp[kq - 1], gm[kq - 1]
            st[5], st[6] = ab[kq - 1], b2b[kq - 1]
            st[7], st[8], st[9] = bb[kq - 1], ub[kq - 1], lk[kq - 1]
            self._advance_gram(u[:kq], ell[:kq], informative[:kq], dec, geo.W)
            self._last = Verdict(float(gmax[kq - 1]), self.h, ev[kq - 1].copy())
        if kq == k:
            # no alarm: the samples after the last batch end start the next batch
            tail = int(ends[-1]) + 1
            self._sum = cs[-1] - cs[tail - 1]
            self._count = count - tail
            self._fill(block, slice(tail, count), self._last)
            return count, None
        # batch kq raises the alarm at sample q: rewind to just before q, then step() it
        q = int(ends[kq])
        start = int(ends[kq - 1]) + 1 if kq > 0 else 0
        self._fill(block, slice(start, q), self._last)
        prior = self._sum if kq == 0 else np.zeros(block.y.shape[1])
        if q > start:
            prior = prior + cs[q - 1] - (cs[start - 1] if start > 0 else 0.0)
        self._sum = np.array(prior, dtype=np.float64)
        self._count = dec - 1
        return q, self.step_row(block, q)

    def _advance_gram(
        self,
        u: FloatArray,
        ell: FloatArray,
        informative: npt.NDArray[np.bool_],
        c: int,
        w: FloatArray,
    ) -> None:
        """The Gram matrix after the batches u (K, n).

        ``G_K = e^-L_K G_0 + sum_k e^-(L_K - L_k) X_k``, the recursion of `_recursive` solved
        for its last row only (L the running sum of ``ell``, X_k the batch's outer product).
        """
        total = np.cumsum(ell)
        last = float(total[-1])
        weight = (c * informative) * np.exp(total - last)
        x = u * self._inv_sigma
        self._gram *= math.exp(-last)
        self._gram += ((x * weight[:, None]).T @ x) * w

    @staticmethod
    def _fill(block: Block, rows: slice, verdict: Verdict) -> None:
        if rows.stop is not None and rows.start is not None and rows.stop <= rows.start:
            return
        block.statistic[rows] = verdict.statistic
        block.threshold[rows] = verdict.threshold
        if verdict.evidence is not None:
            block.evidence[rows] = verdict.evidence
