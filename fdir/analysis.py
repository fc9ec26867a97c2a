"""Structural analysis of a sensor layout: every quantity of docs/analysis.md.

Two fault models are kept apart because the answers differ:

- additive (a bias on the output, any magnitude): f faults are detectable when every subset of
  n - f sensors spans 3-D and isolable when every subset of n - 2f does (two fault sets
  F1, F2 are confused exactly when a bias ``H a`` supported on F1 u F2 exists, i.e. when the
  other sensors do not span 3-D);
- scale-factor (``m_i = (1 + e_i) h_i.a``, specific force spanning 3-D over the window): two
  explanations that differ by a diagonal D on a set U give the same data for every a(t)
  exactly when ``D H = H M`` for some 3 x 3 M. Row i reads ``h_i M = d_i h_i``: every axis is
  a left eigenvector of M, with eigenvalue 0 off U. The common mode ``D = c I, M = c I`` always
  solves it, so the drift shared by all n sensors is unobservable from relations alone.

The binary diagnosis table (fdir.relations) answers a third, weaker question: it assumes that
a faulty sensor violates every relation it enters (generic magnitudes, no cancellation).
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fdir import parity, theory
from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray, SensorArray, matrix_rank
from fdir.relations import (
    RelationSet,
    minimal_relations,
    select_relations,
    table_isolable_faults,
)

logger = logging.getLogger(__name__)

#: Keys of ``to_json``: the identity of the layout, then the quantities of docs/analysis.md.
JSON_KEYS: tuple[str, ...] = (
    "name",
    "n",
    "labels",
    "axes",
    "directions",
    "redundancy",
    "spare",
    "bases",
    "detectable_faults",
    "isolable_faults",
    "table_isolable_faults",
    "scale_factor_detectable_faults",
    "scale_factor_isolable_faults",
    "scale_factor_ambiguity",
    "fault_tolerance",
    "precision_index",
    "min_isolation_angle_deg",
    "mdb_sigma",
)

#: False-alarm probabilities of the minimum detectable bias, as the report names them.
MDB_P_FA: dict[str, float] = {"1e-3": 1e-3, "1e-5": 1e-5, "1e-7": 1e-7}
#: Missed-detection probability of the minimum detectable bias.
MDB_P_MD = 1e-3

#: Largest layout analysed: the diagnosis-table count enumerates fault sets (2^n at worst);
#: 20 sensors take a few seconds.
MAX_SENSORS = 20

#: |h_i . h_j| above 1 - this: the same measuring direction (parallel or anti-parallel).
PARALLEL_TOLERANCE = 1e-9
#: |h . normal| below this: the axis lies in the plane.
PLANE_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class LayoutAnalysis:
    """The structural analysis of one layout (docs/analysis.md defines each quantity).

    Attributes
    ----------
    array : SensorArray
    directions : int
        Distinct measuring directions (parallel and anti-parallel axes count once).
    redundancy : str
        "structural" (only duplicates), "functional" (no duplicates), "mixed", or "none" (n = 3).
    spare : int
        n - 3.
    bases : int
        Sensor triples with linearly independent axes.
    detectable_faults, isolable_faults : int
        Additive model, any magnitudes.
    table_isolable_faults : int
        The binary diagnosis table of every minimal relation (at most four sensors): the most
        any table of the document's kind isolates for this geometry.
    relations : RelationSet or None
        The relations chosen for a table that isolates up to two faults as well as the full
        one (fdir.relations.select_relations); None without a parity space.
    scale_factor_detectable_faults, scale_factor_isolable_faults : int
        Scale-factor model under 3-D excitation (the D H = H M test).
    scale_factor_ambiguity : tuple of int
        A smallest sensor set U that carries an ambiguity.
    common_mode_only : bool
        True when that smallest set is the whole array: only the shared drift of all sensors
        is unobservable, so the counts are limited by the common mode alone.
    fault_tolerance : dict
        k = isolable faults / n: ``{"additive": ..., "scale_factor": ...}``.
    precision_index : float
        trace((H^T H)^-1); 9/n is the optimum.
    min_isolation_angle_deg : float
    mdb_sigma : dict
        Minimum detectable bias / sigma per P_FA key of MDB_P_FA (None without parity space
        or with a sensor that no relation covers).
    """

    array: SensorArray
    directions: int
    redundancy: str
    spare: int
    bases: int
    detectable_faults: int
    isolable_faults: int
    table_isolable_faults: int
    relations: RelationSet | None
    scale_factor_detectable_faults: int
    scale_factor_isolable_faults: int
    scale_factor_ambiguity: tuple[int, ...]
    common_mode_only: bool
    fault_tolerance: dict[str, float]
    precision_index: float
    min_isolation_angle_deg: float
    mdb_sigma: dict[str, float | None]

    @property
    def name(self) -> str:
        return self.array.name

    @property
    def n(self) -> int:
        return self.array.n


# -- geometry counts ---------------------------------------------------------------------------


def direction_groups(h: npt.ArrayLike) -> list[tuple[int, ...]]:
    """Sensors grouped by measuring direction (parallel or anti-parallel), in first-seen order."""
    hm = np.asarray(h, dtype=np.float64)
    groups: list[list[int]] = []
    for i, row in enumerate(hm):
        for g in groups:
            if abs(float(hm[g[0]] @ row)) > 1.0 - PARALLEL_TOLERANCE:
                g.append(i)
                break
        else:
            groups.append([i])
    return [tuple(g) for g in groups]


def redundancy_kind(n: int, directions: int) -> str:
    """'structural' (only duplicates), 'functional' (no duplicates), 'mixed' or 'none'."""
    if n <= 3:
        return "none"
    if directions <= 3:
        return "structural"
    if directions == n:
        return "functional"
    return "mixed"


def largest_plane(h: npt.ArrayLike) -> int:
    """Most sensors whose axes lie in one plane through the origin (at least 2 for n >= 2)."""
    hm = np.asarray(h, dtype=np.float64)
    best: int = min(2, int(hm.shape[0]))
    for i, j in itertools.combinations(range(hm.shape[0]), 2):
        normal = np.cross(hm[i], hm[j])
        norm = float(np.linalg.norm(normal))
        if norm < 1e-9:
            continue
        best = max(best, int(np.sum(np.abs(hm @ (normal / norm)) < PLANE_TOLERANCE)))
    return best


def additive_fault_counts(h: npt.ArrayLike) -> tuple[int, int]:
    """(detectable, isolable) additive faults from the largest coplanar set of p sensors.

    Every subset of n - f sensors spans 3-D iff no plane holds n - f of them, i.e. iff
    f < n - p: detectable = n - p - 1, isolable = floor((n - p - 1) / 2). Same answers as the
    subset enumeration of fdir.parity (checked in the tests), in O(n^3) instead of 2^n.
    """
    hm = np.asarray(h, dtype=np.float64)
    det = max(hm.shape[0] - largest_plane(hm) - 1, 0)
    return det, det // 2


# -- the scale-factor ambiguity test -----------------------------------------------------------


def ambiguity_dimension(h: npt.ArrayLike, subset: Iterable[int]) -> int:
    """Dimension of the solutions (d, M) of ``diag(d) H = H M`` with d supported on ``subset``.

    The unknowns are ``d_U`` (|U| values) and the nine entries of M (row-major). Row i of the
    equation is ``d_i h_i - h_i M = 0`` (three scalar equations; ``d_i = 0`` off U), and
    ``(h_i M)_k = sum_j h_ij M_jk`` is ``kron(h_i, I_3) vec(M)``. Because H has rank 3, d = 0
    forces M = 0, so the dimension is also that of the ambiguous d: zero means no ambiguity.

    Parameters
    ----------
    h : array_like, shape (n, 3)
    subset : iterable of int
        The sensor set U.
    """
    hm = np.asarray(h, dtype=np.float64)
    n = hm.shape[0]
    u = sorted(set(int(i) for i in subset))
    a = np.zeros((3 * n, len(u) + 9))
    eye = np.eye(3)
    for i in range(n):
        a[3 * i : 3 * i + 3, len(u) :] = -np.kron(hm[i], eye)
    for col, i in enumerate(u):
        a[3 * i : 3 * i + 3, col] = hm[i]
    return len(u) + 9 - matrix_rank(a)


def _flats(hm: FloatArray) -> list[tuple[int, ...]]:
    """Sensor sets outside each flat spanned by sensors: planes, lines and the origin.

    An ambiguity on U forces ``h_i M = 0`` on the complement, hence on its whole span, and so
    ``d_i = 0`` for every sensor of U inside that span. A smallest ambiguous U is therefore the
    set of sensors outside a flat (a subspace spanned by sensors) of dimension 0, 1 or 2; a
    complement spanning 3-D forces M = 0 and d = 0.
    """
    n = hm.shape[0]
    outside: set[tuple[int, ...]] = {tuple(range(n))}  # the origin: U = every sensor
    for i in range(n):  # lines
        inside = {j for j in range(n) if abs(float(hm[i] @ hm[j])) > 1.0 - PARALLEL_TOLERANCE}
        outside.add(tuple(j for j in range(n) if j not in inside))
    for i, j in itertools.combinations(range(n), 2):  # planes through two axes
        normal = np.cross(hm[i], hm[j])
        norm = float(np.linalg.norm(normal))
        if norm < 1e-9:
            continue
        normal /= norm
        outside.add(tuple(k for k in range(n) if abs(float(hm[k] @ normal)) > PLANE_TOLERANCE))
    return sorted(outside, key=lambda s: (len(s), s))


def smallest_scale_factor_ambiguity(h: npt.ArrayLike) -> tuple[int, ...]:
    """A smallest sensor set U with a scale-factor ambiguity (``D H = H M``, D on U).

    The whole array always qualifies (the common mode), so the result has at most n members.

    Parameters
    ----------
    h : array_like, shape (n, 3)
    """
    hm = np.asarray(h, dtype=np.float64)
    for u in _flats(hm):
        if u and ambiguity_dimension(hm, u) > 0:
            return u
    raise AssertionError("unreachable: the common mode is always an ambiguity")  # pragma: no cover


def scale_factor_fault_counts(h: npt.ArrayLike) -> tuple[int, int, tuple[int, ...]]:
    """(detectable, isolable, smallest ambiguous set) for scale-factor faults.

    With s the size of a smallest ambiguous set: no ambiguity for any |U| <= f iff f < s, so
    detectable f = s - 1 and isolable f = floor((s - 1) / 2) (two explanations of at most f
    faults each differ on at most 2f sensors).
    """
    u = smallest_scale_factor_ambiguity(h)
    s = len(u)
    return s - 1, (s - 1) // 2, u


def best_table_isolable_faults(h: npt.ArrayLike, max_support: int = 4) -> int:
    """Faults the binary table of every minimal relation isolates (the best any table reaches).

    Adding a relation never merges syndromes, so no diagnosis table built from relations of at
    most ``max_support`` sensors isolates more.
    """
    rels = minimal_relations(h, max_support)
    if not rels:
        return 0
    return table_isolable_faults(np.vstack([r.coefficients for r in rels]) != 0.0)


# -- the report --------------------------------------------------------------------------------


def minimum_detectable_biases(h: npt.ArrayLike) -> dict[str, float | None]:
    """``sqrt(lambda(P_FA, P_MD, n-3)) / sqrt(min_j w_jj)`` per P_FA of MDB_P_FA, in sigma."""
    hm = np.asarray(h, dtype=np.float64)
    dof = hm.shape[0] - 3
    if dof < 1:
        return dict.fromkeys(MDB_P_FA)
    w_min = float(np.min(np.diag(parity.projector(hm))))
    out: dict[str, float | None] = {}
    for key, p_fa in MDB_P_FA.items():
        value = theory.minimum_detectable_bias(max(w_min, 0.0), dof, p_fa, MDB_P_MD)
        out[key] = value if np.isfinite(value) else None
    return out


def analyze(array: SensorArray) -> LayoutAnalysis:
    """Every quantity of docs/analysis.md for one layout (fdir.claims sets the document's
    claims beside them).

    Parameters
    ----------
    array : SensorArray

    Returns
    -------
    LayoutAnalysis

    Raises
    ------
    ConfigurationError
        For more than MAX_SENSORS sensors.
    """
    h = array.H
    n = array.n
    if n > MAX_SENSORS:
        raise ConfigurationError(
            f"layout {array.name}: {n} sensors, the analysis enumerates fault sets; "
            f"at most {MAX_SENSORS}"
        )
    directions = len(direction_groups(h))
    relations = select_relations(h) if n > 3 else None
    table_iso = best_table_isolable_faults(h) if n > 3 else 0
    sf_det, sf_iso, sf_set = scale_factor_fault_counts(h)
    det, iso = additive_fault_counts(h)
    result = LayoutAnalysis(
        array=array,
        directions=directions,
        redundancy=redundancy_kind(n, directions),
        spare=n - 3,
        bases=parity.count_bases(h),
        detectable_faults=det,
        isolable_faults=iso,
        table_isolable_faults=table_iso,
        relations=relations,
        scale_factor_detectable_faults=sf_det,
        scale_factor_isolable_faults=sf_iso,
        scale_factor_ambiguity=sf_set,
        common_mode_only=len(sf_set) == n,
        fault_tolerance={"additive": iso / n, "scale_factor": sf_iso / n},
        precision_index=parity.precision_index(h),
        min_isolation_angle_deg=parity.min_isolation_angle_deg(h) if n > 3 else 0.0,
        mdb_sigma=minimum_detectable_biases(h),
    )
    logger.debug("analyze: %s n=%d", array.name, n)
    return result


def to_json(analysis: LayoutAnalysis) -> dict[str, Any]:
    """A JSON-ready object with exactly the keys of JSON_KEYS."""
    a = analysis
    labels = list(a.array.labels)
    obj: dict[str, Any] = {
        "name": a.name,
        "n": a.n,
        "labels": labels,
        "axes": [[float(v) for v in row] for row in a.array.H],
        "directions": a.directions,
        "redundancy": a.redundancy,
        "spare": a.spare,
        "bases": a.bases,
        "detectable_faults": a.detectable_faults,
        "isolable_faults": a.isolable_faults,
        "table_isolable_faults": a.table_isolable_faults,
        "scale_factor_detectable_faults": a.scale_factor_detectable_faults,
        "scale_factor_isolable_faults": a.scale_factor_isolable_faults,
        "scale_factor_ambiguity": {
            "smallest_set": [labels[i] for i in a.scale_factor_ambiguity],
            "common_mode_only": a.common_mode_only,
        },
        "fault_tolerance": dict(a.fault_tolerance),
        "precision_index": a.precision_index,
        "min_isolation_angle_deg": a.min_isolation_angle_deg,
        "mdb_sigma": dict(a.mdb_sigma),
    }
    return obj
