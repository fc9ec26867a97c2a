"""Which injected faults the layout's geometry can isolate at all, whatever the method.

A campaign trial's fault is *isolable* when, with every axis excited and no noise, exactly
one set of faulty sensors of the same kind explains what the fault does to the parity. Where
it is not, UNISOLATED is the only right answer, a named culprit is a guess (right or wrong by
luck), and the comparison of methods in correct isolations means nothing. The evaluation
counts wrong isolations on such trials apart (none is allowed) and compares the methods on
the isolable trials only.

- Additive faults (an offset, extra noise, spikes) move the parity along the sensor's
  column v_j of the parity basis. One is isolable when r >= 2 and no other column is
  parallel to v_j (a twin pair, or a four-sensor layout with r = 1, cannot tell them apart);
  two are isolable when r >= 3 and no third column lies in the plane of their two (then
  another pair explains every parity the first can make).
- Multiplicative faults (a scale error, its ramp, a sign flip) move it by ``e_j u_j v_j``,
  and the excitation tells the sensors apart: the fault set is isolable when the joint fit
  of every scale error over richly excited, noise-free samples names exactly its sensors
  (`fdir.joint_scale.named_culprits`: one fault preferred to two where only a coincidence of
  sizes makes a pair mimic it). Parallel sensors on one axis share a free common error, so
  two faults among three of them are not isolable.
- Frozen and absent outputs are found by the data checks, sensor by sensor: always isolable.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache

import numpy as np

from fdir import parity
from fdir.geometry import FloatArray, SensorArray
from fdir.joint_scale import StructuralAmbiguity, joint_fit, named_culprits

#: Fault kinds of the campaign by how they show in the parity.
ADDITIVE = frozenset({"bias", "bias2", "noise", "spike"})
MULTIPLICATIVE = frozenset({"scale", "scale2", "ramp", "sign"})
DATA_CHECKED = frozenset({"stuck", "dead"})

# Columns closer to parallel than this (|cos| >= 1 - PARALLEL) are one direction.
PARALLEL = 1e-9


def isolable(layout: str, kind: str, faulty: Sequence[int]) -> bool:
    """Can any method isolate fault ``kind`` on the sensors ``faulty`` of preset ``layout``?"""
    sensors = tuple(sorted(int(j) for j in faulty))
    if not sensors or kind in DATA_CHECKED:
        return True
    if kind in ADDITIVE:
        return _additive(layout, sensors)
    if kind in MULTIPLICATIVE:
        return _multiplicative(layout, sensors)
    raise ValueError(f"fault kind: {kind!r} is not one of the campaign's kinds")


@cache
def _projector(layout: str) -> FloatArray:
    """The whitened parity projector W = V^T V of the layout (its columns span v_j)."""
    w: FloatArray = parity.projector(SensorArray.preset(layout).H)
    return w


@cache
def _additive(layout: str, sensors: tuple[int, ...]) -> bool:
    w = _projector(layout)
    n = w.shape[0]
    dof = round(float(np.trace(w)))
    if len(sensors) > 2 or dof < len(sensors) + 1:
        return False
    columns = w[:, list(sensors)]
    basis, singular, _ = np.linalg.svd(columns, full_matrices=False)
    if singular.min() <= PARALLEL * max(float(singular.max()), 1e-300):
        return False  # the fault's own columns are parallel (a twin pair)
    for k in range(n):
        if k in sensors:
            continue
        v = w[:, k]
        norm = float(np.linalg.norm(v))
        if norm == 0.0:
            continue  # a sensor no relation checks explains nothing
        off = v - basis @ (basis.T @ v)
        if float(np.linalg.norm(off)) <= PARALLEL * norm:
            return False  # k's column lies in the fault's span: another set explains it
    return True


@cache
def _rich_gram(layout: str) -> FloatArray:
    """Noise-free normal equations of every scale error over samples exciting all axes."""
    h = SensorArray.preset(layout).H
    w = _projector(layout)
    rng = np.random.default_rng(0)
    gram = np.zeros((h.shape[0],) * 2)
    for a in rng.normal(size=(60, 3)) * 5.0:
        x = (h @ a) / 1e-3  # whitened by a small noise: every excited direction well measured
        gram += np.outer(x, x) * w
    return gram


@cache
def _multiplicative(layout: str, sensors: tuple[int, ...]) -> bool:
    if len(sensors) > 2:
        return False
    gram = _rich_gram(layout)
    n = gram.shape[0]
    e = np.zeros(n)
    e[list(sensors)] = [2e-3, 3e-3][: len(sensors)]  # distinct sizes: a generic fault
    # noise-free: a tight healthy band, every direction the samples excite measured
    fit = joint_fit(gram, gram @ e, np.ones(n), 1e-6, 0.0, 1e-3)
    structural = StructuralAmbiguity(SensorArray.preset(layout).H).of(fit.active)
    return named_culprits(fit, structural) == list(sensors)
