"""``combined`` (the default): per-sample GLT for gross faults, the sequential test for drifts.

Each sample first goes through `fdir.methods.glt`; when it names a culprit its verdict stands
and the sample is withheld from the sequential statistics (one gross outlier would otherwise
swamp a CUSUM tuned to errors of 1e-3). Every other sample feeds `fdir.methods.sequential`,
including those where the GLT detects a fault it cannot isolate (a fault seen along a parity
direction shared by several sensors, as in a four-sensor layout): telling those sensors apart
is the sequential test's job, from the excitation. The sequential verdict is returned when it
names a culprit or raises an alarm the GLT did not. The statistic reported is the GLT's
chi-square; the per-sensor evidence is the larger of the two methods' normalised evidence.

An unisolated GLT alarm in a sample where no sensor's axis reading reaches the sequential test's
``min_excitation`` cannot be any scale error: for ``offset_memory_s`` afterwards the
sequential test may detect but not name a culprit (in a four-sensor layout an offset that
appears just as another axis gets excited looks exactly like that axis's scale fault).

Options: ``glt`` and ``sequential`` mappings, passed to the two parts; ``offset_memory_s``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from fdir.errors import ConfigurationError
from fdir.methods import register_method
from fdir.methods.base import Block, DiagnosisMethod, MethodContext, ParitySample, Verdict
from fdir.methods.glt import GLT
from fdir.methods.sequential import Sequential


def _sub_options(options: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = options.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigurationError(f"method 'combined' option {key}: {value!r} is not a mapping")
    return value


@register_method("combined")
class Combined(DiagnosisMethod):
    """GLT first, sequential on the samples the GLT accepts (see the module docstring).

    Options
    -------
    glt, sequential : mapping
        Options of the two parts.
    offset_memory_s : float
        How long an unisolated alarm in a sample without excitation blocks scale-factor
        culprits (default 60 s): no scale error can explain a parity seen with no input.
    """

    def __init__(self, context: MethodContext, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(context, options)
        opts = dict(options or {})
        self.glt = GLT(context, _sub_options(opts, "glt"))
        self.sequential = Sequential(context, _sub_options(opts, "sequential"))
        self._used.update({"glt", "sequential"})
        memory = self.take_option("offset_memory_s", 60.0, minimum=0.0)
        self.finish_options()
        self._memory = round(memory * context.rate_hz)
        self._count = 0
        self._offset_until = -1

    def reset(self) -> None:
        self.glt.reset()
        self.sequential.reset()
        self._offset_until = -1

    def step(self, s: ParitySample) -> Verdict:
        self._count += 1
        vg = self.glt.step(s)
        if vg.isolated:
            return vg
        if vg.alarm and float(np.abs(s.u).max()) < self.sequential.min_excitation:
            self._offset_until = self._count + self._memory
        vs = self.sequential.step(s)
        return self._merge(vg, vs)

    def _merge(self, vg: Verdict, vs: Verdict) -> Verdict:
        if vg.evidence is None or vs.evidence is None:
            ev = vg.evidence if vs.evidence is None else vs.evidence
        else:
            ev = np.maximum(vg.evidence, vs.evidence)
        culprits = vs.isolated
        if culprits and self._count <= self._offset_until:
            culprits = ()
            self.sequential.unlatch()
        if culprits or (vs.alarm and not vg.alarm):
            return Verdict(
                vg.statistic,
                vg.threshold,
                ev,
                True,
                culprits,
                vs.sizes if culprits else (),
                vs.kind if culprits else "",
            )
        vg.evidence = ev
        return vg

    def confirmable(self, sensor: int) -> bool:
        return self.glt.confirmable(sensor)

    def scan(self, block: Block) -> tuple[int, Verdict | None]:
        count = block.t.shape[0]
        if block.geo.dof <= 0 or self.glt.active:
            # (an open GLT episode takes every sample into its fit window, one by one)
            return super().scan(block)
        thr = float(self.glt._thr[block.geo.dof])
        over = np.flatnonzero(thr < block.D)
        q1 = int(over[0]) if over.size else count
        ev_glt = block.z[:q1] ** 2 * (block.geo.inv_w / thr)
        sub = replace(
            block,
            t=block.t[:q1],
            m=block.m[:q1],
            y=block.y[:q1],
            a_hat=block.a_hat[:q1],
            u=block.u[:q1],
            p=block.p[:q1],
            z=block.z[:q1],
            D=block.D[:q1],
            statistic=block.statistic[:q1],
            threshold=block.threshold[:q1],
            evidence=block.evidence[:q1],
        )
        q2, vs = self.sequential.scan(sub)
        last = q2 + 1 if vs is not None else q2
        np.maximum(block.evidence[:last], ev_glt[:last], out=block.evidence[:last])
        block.statistic[:last] = block.D[:last]
        block.threshold[:last] = thr
        if vs is not None:
            # sample q2: the GLT was quiet there
            self._count += q2 + 1
            quiet = Verdict(float(block.D[q2]), thr, ev_glt[q2].copy())
            v = self._merge(quiet, vs)
            if v.evidence is not None:
                block.evidence[q2] = v.evidence
            return q2, v
        self._count += q1
        if q1 == count:
            return count, None
        return q1, self.step_row(block, q1)
