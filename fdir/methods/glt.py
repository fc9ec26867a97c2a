"""``glt``: per-sample parity chi-square detection and generalised likelihood test isolation.

On the whitened parity vector p (r = |G| - 3 components, unit variance when healthy):

- detection: ``D = p . p`` against ``chi2_inv(1 - P_I, r)``, P_I per sample from the budget;
- one fault: ``T_j = (v_j . p)^2 / w_jj`` (the likelihood ratio of "sensor j is off by an
  unknown amount"), culprit ``j = argmax T_j``, size ``b_j = sigma_j (v_j . p) / w_jj`` (m/s^2),
  which is also sensor j's leave-one-out residual ``m_j - h_j . a_hat_{G \\ j}``;
- the single-fault explanation is kept when the remainder ``D - T_j`` passes the chi-square
  test with r - 1 degrees of freedom; otherwise two faults: for each independent pair S,
  ``D_S = z_S^T (V_S^T V_S)^-1 z_S`` with ``z_S = V_S^T p``, best pair kept when ``D - D_S``
  passes with r - 2 degrees of freedom (or r = 2, where every pair fits exactly: unisolated);
- a culprit is named only when its statistic beats every other hypothesis by the isolation
  margin; otherwise the fault is reported unisolated (detected, culprit unknown).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from fdir.geometry import FloatArray
from fdir.methods import register_method
from fdir.methods.base import Block, DiagnosisMethod, MethodContext, Sample, Verdict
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
    """

    def __init__(self, context: MethodContext, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(context, options)
        th = context.thresholds
        self.margin = self.take_option("isolation_margin", th.isolation_margin, minimum=0.0)
        self.max_faults = int(self.take_option("max_faults", 2, minimum=1, maximum=2, integer=True))
        self.finish_options()
        self._thr: FloatArray = np.array([th.chi2_value(k) for k in range(len(th.chi2))])
        self._inv_thr: FloatArray = np.where(np.isfinite(self._thr), 1.0 / self._thr, 0.0)

    def step(self, s: Sample) -> Verdict:
        geo = s.geo
        dof = geo.dof
        if dof <= 0:
            return Verdict(math.nan, math.nan)
        thr = float(self._thr[dof])
        d = s.D
        t = s.z * s.z * geo.inv_w
        evidence = t * self._inv_thr[dof]
        if d <= thr:
            return Verdict(d, thr, evidence)
        return self.isolate(s.z, d, geo, thr, evidence)

    def isolate(
        self, z: FloatArray, d: float, geo: SubsetGeometry, thr: float, evidence: FloatArray
    ) -> Verdict:
        """The isolation stage for a sample whose chi-square ``d`` exceeded ``thr``."""
        dof = geo.dof
        sigma = self.context.sigma
        t = z * z * geo.inv_w
        j = int(np.argmax(t))
        tj = float(t[j])
        single_fits = dof == 1 or d - tj <= self._thr[dof - 1]
        if single_fits or self.max_faults < 2 or geo.pair_i.shape[0] == 0:
            others = np.delete(t, j)
            second = float(others.max()) if others.size else 0.0
            if single_fits and tj - second >= self.margin:
                size = float(sigma[j] * z[j] * geo.inv_w[j])
                return Verdict(d, thr, evidence, True, (j,), (size,))
            return Verdict(d, thr, evidence, True)
        # two faults: D_S = g11 z_i^2 + 2 g12 z_i z_j + g22 z_j^2 over the independent pairs
        zi, zj = z[geo.pair_i], z[geo.pair_j]
        g = geo.pair_g
        ds = g[:, 0] * zi * zi + 2.0 * g[:, 1] * zi * zj + g[:, 2] * zj * zj
        best = int(np.argmax(ds))
        dbest = float(ds[best])
        rest_ok = dof == 2 or d - dbest <= self._thr[dof - 2]
        ds[best] = -math.inf
        second = float(ds.max()) if ds.size > 1 else -math.inf
        if rest_ok and dof > 2 and dbest - second >= self.margin:
            a, b = int(geo.pair_i[best]), int(geo.pair_j[best])
            # sizes: [b_a, b_b] = sigma * G^-1 [z_a, z_b]
            g11, g12, g22 = g[best]
            size_a = float(sigma[a] * (g11 * z[a] + g12 * z[b]))
            size_b = float(sigma[b] * (g12 * z[a] + g22 * z[b]))
            return Verdict(d, thr, evidence, True, (a, b), (size_a, size_b))
        return Verdict(d, thr, evidence, True)

    def scan(self, block: Block) -> tuple[int, Verdict | None]:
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
        s = block.sample(q, Sample(self.context.n, block.geo))
        v = self.step(s)
        block.statistic[q] = v.statistic
        block.threshold[q] = v.threshold
        if v.evidence is not None:
            block.evidence[q] = v.evidence
        return q, v
