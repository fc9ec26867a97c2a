"""``relations``: the document's method, a logical diagnosis table over minimal relations.

For the set G of sensors in use, `fdir.relations.select_relations` picks minimal relations
``c_k . m = 0`` spanning G's parity space (computed once per set and cached). Each sample:

- (the relation sets of every sensor set are computed on first use and shared between
  pipelines with the same layout, noise and thresholds)
- residual ``r_k = c_k . m``, noise ``sigma_k = sqrt(sum_i c_ki^2 sigma_i^2)``;
- tolerance ``eps_k``: the larger of the document's minimum-error threshold for the admissible
  error mapped onto the relation (``mu_k = eps_adm * min_i |c_ki|``, the smallest shift an
  admissible error of one of its sensors produces) and the Neyman-Pearson threshold of the
  per-sample false-alarm budget shared out over the K relations tested together
  (`fdir.thresholds.gaussian_combined` at ``P_I / K``: a sample raises an alarm when any
  relation exceeds its tolerance, so K tests at ``P_I`` each would spend up to K times the
  budget);
- widened by the healthy scale errors' shift under the sample's axis readings
  ``u = H a_hat``: ``eps_k(u) = eps_k + sqrt(sum_i (e0 c_ki u_i)^2)`` (e0 the thresholds'
  healthy scale error, the allowance the GLT's tests carry; `Relations.tolerances`). In a
  burn those errors shift the relations by a constant (two sensors on one axis 50 ppm apart
  in a 3 g burn: one noise sigma of their relation), and the white-noise tolerance alone
  spent several times the budget on fault-free flights; in a coast nothing changes;
- logical variable ``s_k = |r_k| > eps_k(u)``; the syndrome is decoded with the diagnosis table
  (`fdir.relations.DiagnosisTable`, up to two faults): "isolated" names the culprits,
  "unisolated" and "inconsistent" raise an alarm without one;
- beyond the document: a relation within a factor ``band`` of its tolerance is doubtful (noise,
  or two faults nearly cancelling in it, can put it on either side); the syndrome is decoded
  with each setting of the doubtful bits and a culprit named only when every setting agrees.

The statistic reported is ``max_k |r_k| / eps_k(u)`` (threshold 1); a sensor's evidence is the
largest normalised residual among its relations.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray
from fdir.methods import register_method
from fdir.methods.base import Block, DiagnosisMethod, MethodContext, ParitySample, Verdict
from fdir.reconstruction import members_of
from fdir.relations import Decoding, DiagnosisTable, select_relations
from fdir.thresholds import Threshold, gaussian_combined

#: More doubtful relations than this in one sample: unisolated without trying the variants.
MAX_UNSURE = 4

#: Relation tests by (layout, noise, thresholds, options), then by sensor-set mask.
_SHARED: dict[tuple[object, ...], dict[int, RelationTest | None]] = {}
_SHARED_LIMIT = 16


@dataclass(frozen=True, eq=False)
class RelationTest:
    """The relations of one sensor set with their tolerances.

    Attributes (k relations, n sensors)
    ----------
    C : ndarray, shape (k, n)
        Coefficients over all n sensors (zero outside the set).
    C2 : ndarray, shape (k, n)
        ``(e0 C)^2``: the healthy scale errors' shift of each relation is at most about
        ``sqrt(C2 @ u^2)`` under the axis readings u (`Relations.tolerances`).
    inv_eps : ndarray, shape (k,)
        ``1 / eps_k``.
    thresholds : tuple of Threshold
        ``eps_k`` with both error probabilities.
    table : DiagnosisTable
        Over all n sensors (columns outside the set are empty).
    member : ndarray of bool, shape (k, n)
        ``c_ki != 0``.
    """

    C: FloatArray
    C2: FloatArray
    inv_eps: FloatArray
    thresholds: tuple[Threshold, ...]
    table: DiagnosisTable
    member: np.ndarray[Any, np.dtype[np.bool_]]

    @property
    def eps(self) -> FloatArray:
        """The tolerances ``eps_k``."""
        out: FloatArray = 1.0 / self.inv_eps
        return out


@register_method("relations")
class Relations(DiagnosisMethod):
    """The document's logical diagnosis table (see the module docstring).

    Options
    -------
    max_support : int
        Largest relation support (default 4; the document prefers at most 3).
    max_faults : int
        Largest fault set the table decoder considers (default 2).
    band : float
        Doubt band around the tolerances (default 2: ``eps / 2 < |r| <= 2 eps`` is doubtful).
    """

    def __init__(self, context: MethodContext, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(context, options)
        self.max_support = int(
            self.take_option("max_support", 4, minimum=2, maximum=4, integer=True)
        )
        self.max_faults = int(self.take_option("max_faults", 2, minimum=1, maximum=3, integer=True))
        self.band = self.take_option("band", 2.0, minimum=1.0)
        self.finish_options()
        th = context.thresholds
        key = (
            context.array.H.tobytes(),
            context.sigma.tobytes(),
            th.admissible_error,
            th.p_sample,
            self.max_support,
            self.max_faults,
        )
        # relation sets depend only on the layout, noise and thresholds: shared between
        # pipelines (an evaluation campaign builds many)
        self._tests: dict[int, RelationTest | None] = _SHARED.setdefault(key, {})
        if len(_SHARED) > _SHARED_LIMIT:
            _SHARED.pop(next(iter(_SHARED)))
        self.test_for((1 << context.n) - 1)

    def test_for(self, mask: int) -> RelationTest | None:
        """The relations of sensor set ``mask`` (None when it has no parity space)."""
        if mask in self._tests:
            return self._tests[mask]
        ctx = self.context
        n = ctx.n
        g = list(members_of(mask, n))
        test: RelationTest | None = None
        if len(g) > 3 and ctx.geometry.spans(mask):
            try:
                rs = select_relations(ctx.array.H[g], self.max_support)
            except ConfigurationError:
                rs = None
            if rs is not None:
                c = np.zeros((rs.C.shape[0], n))
                c[:, g] = rs.C
                th = ctx.thresholds
                sig = np.sqrt((c * c) @ (ctx.sigma**2))
                thresholds = []
                # Bonferroni: the union of the K relation tests spends at most P_I per sample
                p_relation = th.p_sample / c.shape[0]
                for k in range(c.shape[0]):
                    nz = np.abs(c[k][c[k] != 0.0])
                    shift = th.admissible_error * float(nz.min())
                    thresholds.append(gaussian_combined(float(sig[k]), shift, p_relation))
                eps = np.array([t.value for t in thresholds])
                member = c != 0.0
                table = DiagnosisTable(member, self.max_faults)
                c2 = (th.healthy_scale_error * c) ** 2
                test = RelationTest(c, c2, 1.0 / eps, tuple(thresholds), table, member)
        self._tests[mask] = test
        return test

    @staticmethod
    def tolerances(test: RelationTest, u: FloatArray) -> FloatArray:
        """Each relation's tolerance under the axis readings u, shape (k,) or (B, k).

        ``eps_k + sqrt(sum_i (e0 c_ki u_i)^2)``: a healthy sensor's scale error ``e_i``
        (up to e0) shifts relation k by ``sum_i c_ki e_i u_i``, constant over a burn (in a
        3 g burn a 50 ppm difference between two sensors on one axis is one noise sigma of
        their relation); widening the tolerance by the shift the fit tests of the GLT allow
        (the same allowance, per relation) keeps the per-sample probability of a healthy
        array's alarm at the white-noise value. Zero in a coast: nothing changes there.
        """
        out: FloatArray = test.eps + np.sqrt((u * u) @ test.C2.T)
        return out

    def step(self, s: ParitySample) -> Verdict:
        test = self.test_for(s.geo.mask)
        if test is None:
            return Verdict(math.nan, math.nan)
        ratio = np.abs(test.C @ s.m) / self.tolerances(test, s.u)
        stat = float(ratio.max())
        evidence = (test.member * ratio[:, None]).max(axis=0)
        if stat <= 1.0:
            return Verdict(stat, 1.0, evidence)
        decoded = self._decode(test, ratio)
        if decoded is not None:
            sizes = []
            for j in decoded.faults:
                # size from the violated relations of j alone: r_k = c_kj b_j
                rows = test.member[:, j] & ~np.any(
                    test.member[:, [f for f in decoded.faults if f != j]], axis=1
                )
                if rows.any():
                    r = test.C[rows] @ s.m
                    cj = test.C[rows, j]
                    sizes.append(float(r @ cj / (cj @ cj)))
                else:
                    sizes.append(math.nan)
            return Verdict(stat, 1.0, evidence, True, decoded.faults, tuple(sizes))
        return Verdict(stat, 1.0, evidence, True)

    def _decode(self, test: RelationTest, ratio: FloatArray) -> Decoding | None:
        """The isolated decoding of the syndrome, or None (unisolated, inconsistent).

        A relation whose ``|r_k| / eps_k`` lies in the band ``(1 / band, band]`` may have
        landed on either side of its tolerance by noise (or by two faults nearly cancelling in
        it); every setting of those bits is decoded, and a culprit is named only when all agree.
        """
        sure = ratio > self.band
        unsure = np.flatnonzero((ratio > 1.0 / self.band) & ~sure)
        if unsure.size > MAX_UNSURE:
            return None
        found: Decoding | None = None
        for bits in itertools.product((False, True), repeat=int(unsure.size)):
            syn = sure.copy()
            syn[unsure] = bits
            d = test.table.decode(syn)
            if d.status == "none" and not syn.any():
                continue  # all doubtful bits off: no evidence either way for this variant
            if d.status != "isolated" or (found is not None and d.faults != found.faults):
                return None
            found = d
        return found

    def scan(self, block: Block) -> tuple[int, Verdict | None]:
        count = block.t.shape[0]
        test = self.test_for(block.geo.mask)
        if test is None:
            return super().scan(block)
        ratio = np.abs(block.m @ test.C.T) / self.tolerances(test, block.u)  # (B, k)
        stat = ratio.max(axis=1)
        over = np.flatnonzero(stat > 1.0)
        q = int(over[0]) if over.size else count
        block.statistic[:q] = stat[:q]
        block.threshold[:q] = 1.0
        # evidence_i = max over the relations of sensor i of |r_k| / eps_k
        for i in range(self.context.n):
            rows = test.member[:, i]
            block.evidence[:q, i] = ratio[:q, rows].max(axis=1) if rows.any() else 0.0
        if q == count:
            return q, None
        return q, self.step_row(block, q)
