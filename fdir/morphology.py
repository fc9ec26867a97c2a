"""Structure synthesis, the document's part: the morphological analysis over the catalogue.

:func:`enumerate_variants` makes the document's morphological analysis executable: every
allocation of N sensors over the catalogue directions, the document's requirements applied
(triple redundancy of every measuring direction, relations of at most three sensors,
optionally a required number of isolable additive faults), the survivors ranked by the
comparison criteria (docs/synthesis.md). The continuous optimiser that goes past the catalogue
is `fdir.synthesis`.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fdir import parity
from fdir.analysis import scale_factor_fault_counts
from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray
from fdir.presets import SEED_LAYOUTS, direction
from fdir.relations import select_relations, table_isolable_faults
from fdir.synthesis import MIN_SENSORS, isolation_target

log = logging.getLogger(__name__)


# -- the morphological analysis over the catalogue --------------------------------------------

#: Directions the enumeration allocates sensors to: the primaries, the catalogue's skew axes
#: and the document's S4, S5 (fdir.presets.SEED5_SKEW_AXES). Nine directions, as the
#: document's "4 to 9 measurement directions" for nine sensors needs.
ENUMERATION_DIRECTIONS: tuple[str, ...] = ("x", "y", "z", "S1", "S2", "S3", "S", "S4", "S5")
#: Largest N the enumeration accepts (the allocations grow as C(N + 5, 8)).
MAX_ENUMERATED_SENSORS = 10
#: Independent sources every measuring direction needs (requirement a).
REQUIRED_SOURCES = 3
#: Largest relation support of requirement b (the document's eq. 1 and eq. 2 forms).
MAX_RELATION_SUPPORT = 3

# The permutation of the coordinate axes that maps x -> y -> z ... acts on the planar skew
# axes through their planes: S1 = xy, S2 = yz, S3 = zx; S is fixed.
_PLANE_OF = {"S1": (0, 1), "S2": (1, 2), "S3": (0, 2)}

_DEPENDENT_TOLERANCE = 1e-9


def _catalogue_vectors(names: tuple[str, ...]) -> FloatArray:
    v = np.array([direction(name) for name in names], dtype=np.float64)
    unit: FloatArray = v / np.linalg.norm(v, axis=1, keepdims=True)
    return unit


def _axis_permutations(names: tuple[str, ...]) -> list[tuple[int, ...]]:
    """Index maps of the six permutations of x, y, z on ``names`` (S4/S5 fixed)."""
    out = []
    for perm in itertools.permutations(range(3)):
        image: dict[str, str] = {"x": "xyz"[perm[0]], "y": "xyz"[perm[1]], "z": "xyz"[perm[2]]}
        for plane, (a, b) in _PLANE_OF.items():
            pa, pb = sorted((perm[a], perm[b]))
            image[plane] = next(k for k, v in _PLANE_OF.items() if v == (pa, pb))
        out.append(tuple(names.index(image.get(name, name)) for name in names))
    return out


def _compositions(total: int, parts: int) -> list[tuple[int, ...]]:
    """Every tuple of ``parts`` non-negative integers summing to ``total``."""
    if parts == 1:
        return [(total,)]
    return [
        (first, *rest)
        for first in range(total, -1, -1)
        for rest in _compositions(total - first, parts - 1)
    ]


@dataclass(frozen=True)
class Variant:
    """One allocation of N sensors over the enumeration directions, with its figures.

    Attributes
    ----------
    counts : tuple of int
        Sensors per direction of ``directions`` (same order).
    directions : tuple of str
        Direction names (ENUMERATION_DIRECTIONS).
    sources : dict
        Requirement (a): independent sources per used direction.
    uncovered : tuple of str
        Requirement (b): directions whose sensors no relation of at most three sensors covers.
    """

    # the figures (VariantFigures) are computed only for admissible variants, see
    # enumerate_variants

    counts: tuple[int, ...]
    directions: tuple[str, ...]
    sources: dict[str, int]
    uncovered: tuple[str, ...]

    @property
    def n(self) -> int:
        return sum(self.counts)

    @property
    def used(self) -> tuple[str, ...]:
        return tuple(d for d, c in zip(self.directions, self.counts, strict=True) if c)

    @property
    def labels(self) -> list[str]:
        """Sensor labels as the presets write them: ``x x' y y' ... S1 S2 S3``."""
        return [
            name + "'" * k
            for name, c in zip(self.directions, self.counts, strict=True)
            for k in range(c)
        ]

    @property
    def allocation(self) -> str:
        """Compact form, the count in front: ``2x 2y 2z S1 S2 S3``."""
        return " ".join(
            name if c == 1 else f"{c}{name}"
            for name, c in zip(self.directions, self.counts, strict=True)
            if c
        )

    @property
    def triple_redundant(self) -> bool:
        """Requirement (a): every used direction has at least REQUIRED_SOURCES sources."""
        return min(self.sources.values()) >= REQUIRED_SOURCES

    @property
    def small_relations(self) -> bool:
        """Requirement (b): every sensor is in a relation of at most three sensors."""
        return not self.uncovered


class _Catalogue:
    """Direction geometry of the enumeration, precomputed once per call."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.vectors = _catalogue_vectors(names)
        k = len(names)
        self.coplanar: set[frozenset[int]] = set()  # distinct directions in one plane
        self.independent: set[frozenset[int]] = set()  # triples spanning 3-D
        for triple in itertools.combinations(range(k), 3):
            det = abs(float(np.linalg.det(self.vectors[list(triple)])))
            (self.independent if det > _DEPENDENT_TOLERANCE else self.coplanar).add(
                frozenset(triple)
            )
        self.symmetries = _axis_permutations(names)
        # minimal sources of each direction u among the other directions: coplanar pairs
        # first (smaller), then spanning triples
        self._groups: list[list[tuple[int, ...]]] = []
        for u in range(k):
            pairs = [
                (a, b)
                for a, b in itertools.combinations(range(k), 2)
                if u not in (a, b) and frozenset((a, b, u)) in self.coplanar
            ]
            triples = sorted(tuple(sorted(t)) for t in self.independent if u not in t)
            self._groups.append([*pairs, *triples])

    def canonical(self, counts: tuple[int, ...]) -> tuple[int, ...]:
        """Representative of the class of ``counts`` under relabelling x, y, z.

        Relabelling is a congruence only when S4 and S5 are unused (they have no images in
        the catalogue), so an allocation with S4 or S5 is its own class.
        """
        if any(counts[i] for i, name in enumerate(self.names) if name in ("S4", "S5")):
            return counts
        images = []
        for perm in self.symmetries:
            image = [0] * len(counts)
            for i, j in enumerate(perm):
                image[j] = counts[i]
            images.append(tuple(image))
        return max(images)

    def sources(self, counts: tuple[int, ...], u: int, cap: int = REQUIRED_SOURCES) -> int:
        """Independent sources of direction u, counted up to ``cap``.

        A source is a set of sensors whose axes span a space containing u; sources are
        independent when they share no sensor (one failure spoils at most one). A sensor on u
        is a source by itself; every other minimal source is a pair of distinct directions
        coplanar with u or a triple of directions spanning 3-D (no minimal set is larger in
        3-D). Returns ``min(cap, most pairwise-disjoint sources)`` (exact search, exit at cap).
        """
        found = counts[u]
        if found >= cap:
            return cap
        avail = [c if i != u else 0 for i, c in enumerate(counts)]
        groups = self._groups[u]

        def pack(start: int, need: int) -> int:
            # the most disjoint groups (up to need) from groups[start:], by depth-first search
            best = 0
            for g in range(start, len(groups)):
                members = groups[g]
                if all(avail[i] > 0 for i in members):
                    for i in members:
                        avail[i] -= 1
                    got = 1 + (pack(g, need - 1) if need > 1 else 0)
                    for i in members:
                        avail[i] += 1
                    best = max(best, got)
                    if best >= need:
                        break
            return best

        return found + pack(0, cap - found)

    def uncovered(self, counts: tuple[int, ...]) -> tuple[str, ...]:
        """Used directions whose sensors are in no minimal relation of <= 3 sensors: not
        duplicated (eq. 1) and in no plane with two other used directions (eq. 2)."""
        used = [i for i, c in enumerate(counts) if c]
        out = []
        for u in used:
            if counts[u] >= 2:
                continue
            if any(
                frozenset((u, a, b)) in self.coplanar
                for a, b in itertools.combinations([i for i in used if i != u], 2)
            ):
                continue
            out.append(self.names[u])
        return tuple(out)

    def variant(self, counts: tuple[int, ...]) -> Variant:
        return Variant(
            counts=counts,
            directions=self.names,
            sources={self.names[u]: self.sources(counts, u) for u, c in enumerate(counts) if c},
            uncovered=self.uncovered(counts),
        )


def enumerate_allocations(
    n: int, directions: tuple[str, ...] = ENUMERATION_DIRECTIONS
) -> list[tuple[int, ...]]:
    """Every allocation of n sensors over ``directions`` that the morphological analysis
    considers: x, y, z each carry at least one sensor (the document's orthogonal primaries)
    and at least one skew direction is used (4 or more measuring directions; the classical
    structural layouts are the baseline, not a variant).

    Returns
    -------
    list of tuple of int
        Sensors per direction, in ``directions`` order; descending lexicographic order.
    """
    _check_enumeration_n(n)
    k = len(directions)
    out = []
    for rest in _compositions(n - 3, k):
        counts = (rest[0] + 1, rest[1] + 1, rest[2] + 1, *rest[3:])
        if any(counts[3:]):
            out.append(counts)
    return out


def _check_enumeration_n(n: int) -> None:
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise ConfigurationError(f"n: {n!r} is not an integer")
    if not MIN_SENSORS <= n <= MAX_ENUMERATED_SENSORS:
        raise ConfigurationError(
            f"n: {n} sensors, expected {MIN_SENSORS} <= n <= {MAX_ENUMERATED_SENSORS}"
        )


# -- figures and ranking of the admissible variants ------------------------------------------


@dataclass(frozen=True)
class VariantFigures:
    """The comparison criteria of one layout (quantities of docs/analysis.md).

    Attributes
    ----------
    bases : int
        Sensor triples with independent axes.
    detectable_faults, isolable_faults : int
        Additive model.
    scale_factor_isolable_faults : int
        Scale-factor model (the ``D H = H M`` test of fdir.analysis).
    table_isolable_faults : int
        The binary diagnosis table of ``fdir.relations.select_relations``.
    fault_tolerance : float
        k = additive isolable faults / n.
    scale_factor_tolerance : float
        k for the scale-factor model.
    precision_index : float
    min_isolation_angle_deg : float
    relation_sizes : tuple of int
        Supports of the relations ``select_relations`` chooses, ascending.
    """

    bases: int
    detectable_faults: int
    isolable_faults: int
    scale_factor_isolable_faults: int
    table_isolable_faults: int
    fault_tolerance: float
    scale_factor_tolerance: float
    precision_index: float
    min_isolation_angle_deg: float
    relation_sizes: tuple[int, ...]

    @property
    def largest_relation(self) -> int:
        return max(self.relation_sizes) if self.relation_sizes else 0

    def sort_key(self) -> tuple[float, ...]:
        """Ranking, best first: additive then scale-factor isolation, the table's isolation,
        bases, the largest relation (smaller is simpler and faster), the isolation angle,
        the precision index."""
        return (
            -self.isolable_faults,
            -self.scale_factor_isolable_faults,
            -self.table_isolable_faults,
            -self.bases,
            self.largest_relation,
            -round(self.min_isolation_angle_deg, 6),
            round(self.precision_index, 9),
        )


def variant_figures(h: npt.ArrayLike) -> VariantFigures:
    """Comparison criteria of a layout H, shape (n, 3), n >= 4."""
    hm = np.asarray(h, dtype=np.float64)
    n = hm.shape[0]
    if hm.ndim != 2 or hm.shape[1] != 3 or n < MIN_SENSORS:
        raise ConfigurationError(
            f"H: expected shape (n, 3) with n >= {MIN_SENSORS}, got {hm.shape}"
        )
    relations = select_relations(hm)
    iso = parity.isolable_faults(hm)
    _sf_det, sf_iso, _sf_set = scale_factor_fault_counts(hm)
    return VariantFigures(
        bases=parity.count_bases(hm),
        detectable_faults=parity.detectable_faults(hm),
        isolable_faults=iso,
        scale_factor_isolable_faults=sf_iso,
        table_isolable_faults=table_isolable_faults(relations.table),
        fault_tolerance=iso / n,
        scale_factor_tolerance=sf_iso / n,
        precision_index=parity.precision_index(hm),
        min_isolation_angle_deg=parity.min_isolation_angle_deg(hm),
        relation_sizes=tuple(sorted(len(r.support) for r in relations.relations)),
    )


@dataclass(frozen=True)
class RankedVariant:
    """An admissible variant (class representative) with its figures and rank (1 = best)."""

    rank: int
    variant: Variant
    figures: VariantFigures
    class_size: int
    preset: str | None


@dataclass(frozen=True)
class MorphologicalAnalysis:
    """The enumeration over the catalogue for one N (see :func:`enumerate_variants`).

    Attributes
    ----------
    n : int
    directions : tuple of str
        The directions sensors were allocated to.
    require_isolable : int or None
        Requirement (c), additive isolable faults >= this, when given.
    allocations, classes : int
        Allocations enumerated, and their classes under relabelling x, y, z.
    passed_sources, passed_relations, passed_both : int
        Classes meeting requirement (a), (b), and both.
    passed_all : int
        Classes meeting every requirement (= passed_both without requirement c).
    admissible : tuple of RankedVariant
        The surviving classes, best first.
    """

    n: int
    directions: tuple[str, ...]
    require_isolable: int | None
    allocations: int
    classes: int
    passed_sources: int
    passed_relations: int
    passed_both: int
    passed_all: int
    admissible: tuple[RankedVariant, ...]

    def find(self, labels: list[str]) -> RankedVariant | None:
        """The admissible variant with these sensor labels (any order, primes ignored)."""
        want = sorted(label.rstrip("'") for label in labels)
        for ranked in self.admissible:
            if sorted(lb.rstrip("'") for lb in ranked.variant.labels) == want:
                return ranked
        return None


def assess_allocation(labels: list[str], free_axes: bool = True) -> Variant:
    """Requirements (a) and (b) for a layout written in catalogue labels (primes ignored).

    Raises ConfigurationError naming a label outside the catalogue.
    """
    names = ENUMERATION_DIRECTIONS if free_axes else ENUMERATION_DIRECTIONS[:7]
    counts = [0] * len(names)
    for label in labels:
        base = label.rstrip("'")
        if base not in names:
            raise ConfigurationError(
                f"labels: {label!r} is not a catalogue direction ({', '.join(names)})"
            )
        counts[names.index(base)] += 1
    return _Catalogue(names).variant(tuple(counts))


def _preset_of(variant: Variant) -> str | None:
    mine = sorted(lb.rstrip("'") for lb in variant.labels)
    for name, labels in SEED_LAYOUTS.items():
        if sorted(lb.rstrip("'") for lb in labels) == mine:
            return name
    return None


def check_require_isolable(n: int, require_isolable: int | None) -> None:
    """Reject a requirement (c) that no layout of n sensors can meet (names field and limit)."""
    if require_isolable is None:
        return
    f = require_isolable
    if isinstance(f, bool) or not isinstance(f, int | np.integer):
        raise ConfigurationError(f"require_isolable: {f!r} is not an integer")
    if f < 0:
        raise ConfigurationError(f"require_isolable: {f}, must be >= 0")
    limit = isolation_target(n)
    if f > limit:
        raise ConfigurationError(
            f"require_isolable: {f} additive faults need n - 2F >= 3 sensors left, "
            f"so at most {limit} for n = {n}"
        )


def enumerate_variants(
    n: int,
    require_isolable: int | None = None,
    free_axes: bool = False,
) -> MorphologicalAnalysis:
    """The document's morphological analysis for n sensors, executable.

    Steps (the document's): enumerate the allocations (:func:`enumerate_allocations`), apply
    the requirements, keep and rank the admissible ones. Allocations that differ only by a
    relabelling of the coordinate axes (x -> y -> z, which carries S1, S2, S3 along) are one
    class; counts and rankings are per class.

    Requirements:

    (a) triple redundancy of every measuring direction: each used direction has at least
        three independent sources (:meth:`_Catalogue.sources`);
    (b) relations of at most three sensors: every sensor belongs to a minimal relation of
        support <= 3, i.e. it is duplicated (eq. 1) or lies in a plane with two other
        directions of the layout (eq. 2);
    (c) optional: additive isolable faults >= ``require_isolable``.

    Parameters
    ----------
    n : int
        Sensors, MIN_SENSORS <= n <= MAX_ENUMERATED_SENSORS.
    require_isolable : int, optional
    free_axes : bool
        Add the document's S4 and S5 (fdir.presets.SEED5_SKEW_AXES: the
        primaries-mode optimum for five sensors) to the catalogue.
    """
    _check_enumeration_n(n)
    check_require_isolable(n, require_isolable)
    names = ENUMERATION_DIRECTIONS if free_axes else ENUMERATION_DIRECTIONS[:7]
    cat = _Catalogue(names)
    allocations = enumerate_allocations(n, names)
    class_size: dict[tuple[int, ...], int] = {}
    for counts in allocations:
        rep = cat.canonical(counts)
        class_size[rep] = class_size.get(rep, 0) + 1
    variants = [cat.variant(rep) for rep in class_size]
    passed_a = [v for v in variants if v.triple_redundant]
    passed_b = [v for v in variants if v.small_relations]
    both = [v for v in passed_a if v.small_relations]
    scored = []
    for v in both:
        figures = variant_figures(cat.vectors[np.repeat(np.arange(len(names)), v.counts)])
        if require_isolable is not None and figures.isolable_faults < require_isolable:
            continue
        scored.append((v, figures))
    scored.sort(key=lambda vf: (*vf[1].sort_key(), vf[0].allocation))
    admissible = tuple(
        RankedVariant(
            rank=i + 1,
            variant=v,
            figures=f,
            class_size=class_size[v.counts],
            preset=_preset_of(v),
        )
        for i, (v, f) in enumerate(scored)
    )
    log.debug(
        "enumerate_variants n=%d: %d allocations, %d admissible",
        n,
        len(allocations),
        len(admissible),
    )
    return MorphologicalAnalysis(
        n=n,
        directions=names,
        require_isolable=require_isolable,
        allocations=len(allocations),
        classes=len(class_size),
        passed_sources=len(passed_a),
        passed_relations=len(passed_b),
        passed_both=len(both),
        passed_all=len(admissible),
        admissible=admissible,
    )
