"""Relations between sensor outputs and the document's binary diagnosis table.

A relation is a null vector ``c`` of H^T: ``c . (H a) = 0`` for every specific force ``a``, so
on healthy measurements ``m = H a + noise`` (``m_i = f_i / Kh_i``) the residual ``r = c . m`` is
pure noise with sigma ``sigma * |c|``. The document's equations are the smallest ones:

- eq. 1, two sensors on one axis: ``m_2 - m_1 = 0`` ("duplicate");
- eq. 2, three sensors in one plane: ``m_3 - m_1 cos a13 - m_2 cos a23 = 0`` ("planar");
- eq. 3, three orthogonal sensors and a fourth:
  ``m_4 - m_1 cos a14 - m_2 cos a24 - m_3 cos a34 = 0`` ("skew");
- in general any minimal dependent subset of at most four sensors ("general"; in 3-D a minimal
  dependent subset never has more than four members).

The diagnosis table ``T[k, i] = (c_ki != 0)`` says which relations a fault of sensor i can
violate. The syndrome of a fault set F is the OR of its columns; the decoder maps an observed
syndrome back to the unique smallest fault set that explains it.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray, SensorArray, matrix_rank

logger = logging.getLogger(__name__)

BoolArray = npt.NDArray[np.bool_]

#: Relation kinds, in the document's order.
KINDS: tuple[str, ...] = ("duplicate", "planar", "skew", "general")

#: Decoding outcomes.
STATUSES: tuple[str, ...] = ("none", "isolated", "unisolated", "inconsistent")

#: Two axes count as orthogonal when |h_i . h_j| is below this.
ORTHOGONAL_TOLERANCE = 1e-9

#: Eigenvalues of C^T C below this (relative to the largest) count as zero for rank.
GRAM_TOLERANCE = 1e-9

#: No minimal dependent subset of 3-D vectors has more than rank + 1 = 4 members.
LARGEST_CIRCUIT = 4


def _as_h(h: npt.ArrayLike | SensorArray) -> FloatArray:
    """The measurement matrix of a SensorArray or an (n, 3) array, validated."""
    hm = h.H if isinstance(h, SensorArray) else np.asarray(h, dtype=np.float64)
    if hm.ndim != 2 or hm.shape[1] != 3:
        raise ConfigurationError(f"H: expected shape (n, 3), got {hm.shape}")
    if not np.all(np.isfinite(hm)):
        raise ConfigurationError("H: contains non-finite values")
    for i, row in enumerate(hm):
        if float(np.linalg.norm(row)) < 1e-9:
            raise ConfigurationError(f"H: row {i} (sensor {i}) is a zero axis")
    return hm


def _check_max_support(max_support: int) -> None:
    if isinstance(max_support, bool) or not isinstance(max_support, int) or max_support < 2:
        raise ConfigurationError(f"max_support: {max_support!r} must be an integer >= 2")


@dataclass(frozen=True, eq=False)
class Relation:
    """One minimal relation ``c . m = 0`` between sensor measurements.

    Attributes
    ----------
    coefficients : ndarray, shape (n,)
        ``c``, zero off the support; the "dependent" sensor of the document's form (the
        skew one in eq. 3, the one off the perpendicular pair in eq. 2, the later one in
        eq. 1) has coefficient +1, so ``r = m_dep - sum_i (-c_i) m_i``.
    support : tuple of int
        Sensor indices with non-zero coefficients, ascending.
    kind : str
        "duplicate" (eq. 1), "planar" (eq. 2), "skew" (eq. 3) or "general".
    """

    coefficients: FloatArray
    support: tuple[int, ...]
    kind: str

    @property
    def noise_gain(self) -> float:
        """``|c|``: the residual's sigma is ``sigma * |c|`` for independent noise sigma."""
        return float(np.linalg.norm(self.coefficients))

    def residual(self, m: npt.ArrayLike) -> FloatArray:
        """``r = c . m`` for m of shape (n,) or (T, n); returns shape () or (T,)."""
        r: FloatArray = np.asarray(m, dtype=np.float64) @ self.coefficients
        return r

    def describe(self, labels: Sequence[str]) -> str:
        """The relation in the document's form, e.g. ``S1 = 0.7071 x + 0.7071 y``."""
        c = self.coefficients
        dep = next(i for i in self.support if abs(c[i] - 1.0) < 1e-12)
        terms = []
        for i in self.support:
            if i == dep:
                continue
            coef = -float(c[i])
            if abs(abs(coef) - 1.0) < 1e-12:
                text = labels[i] if coef > 0 else f"-{labels[i]}"
            else:
                text = f"{coef:.4g} {labels[i]}"
            terms.append(text)
        rhs = " + ".join(terms).replace("+ -", "- ")
        return f"{labels[dep]} = {rhs}"


def _dependent_sensor(h: FloatArray, support: tuple[int, ...]) -> tuple[str, int]:
    """Kind of a minimal relation and the sensor that gets coefficient +1."""
    size = len(support)
    if size == 2:
        return "duplicate", support[-1]

    def orthogonal(group: Iterable[int]) -> bool:
        return all(
            abs(float(h[i] @ h[j])) < ORTHOGONAL_TOLERANCE
            for i, j in itertools.combinations(group, 2)
        )

    if size == 3:
        for pair in itertools.combinations(support, 2):
            if orthogonal(pair):
                (third,) = (i for i in support if i not in pair)
                return "planar", third
        return "planar", support[-1]
    for triple in itertools.combinations(support, 3):
        if orthogonal(triple):
            (fourth,) = (i for i in support if i not in triple)
            return "skew", fourth
    return "general", support[-1]


def minimal_relations(h: npt.ArrayLike | SensorArray, max_support: int = 4) -> list[Relation]:
    """Every minimal dependent subset of at most ``max_support`` sensors, as a relation.

    A subset S is minimal dependent when ``rank(H_S) < |S|`` and every proper subset is
    independent; its left null space is then one-dimensional and gives the coefficients.
    Brute force over subsets (exact: rank by SVD with fdir.geometry's tolerance).

    Parameters
    ----------
    h : array_like, shape (n, 3), or SensorArray
        Measurement matrix (rows are the unit input axes).
    max_support : int
        Largest support to consider (>= 2); values above 4 find nothing more.

    Returns
    -------
    list of Relation
        Sorted by support size, then by support.
    """
    hm = _as_h(h)
    _check_max_support(max_support)
    n = hm.shape[0]
    independent: dict[tuple[int, ...], bool] = {(i,): True for i in range(n)}
    out: list[Relation] = []
    for size in range(2, min(max_support, LARGEST_CIRCUIT, n) + 1):
        for support in itertools.combinations(range(n), size):
            sub = hm[list(support)]
            indep = matrix_rank(sub) == size
            independent[support] = indep
            if indep:
                continue
            if not all(independent[s] for s in itertools.combinations(support, size - 1)):
                continue
            # c_S^T H_S = 0: the right singular vector of H_S^T (3 x s) with zero singular value.
            _u, _s, vt = np.linalg.svd(sub.T)
            null = vt[-1]
            kind, dep = _dependent_sensor(hm, support)
            null = null / null[support.index(dep)]
            c = np.zeros(n)
            c[list(support)] = null
            c.setflags(write=False)
            out.append(Relation(coefficients=c, support=support, kind=kind))
    logger.debug("minimal_relations: n=%d max_support=%d found=%d", n, max_support, len(out))
    return out


# -- the binary table ----------------------------------------------------------------------


def _columns(table: BoolArray) -> list[int]:
    """Column i of the table as a bit mask over its rows."""
    k = table.shape[0]
    weights = [1 << r for r in range(k)]
    return [
        sum(w for w, bit in zip(weights, table[:, i], strict=True) if bit)
        for i in range(table.shape[1])
    ]


def _table_isolable_from_columns(cols: Sequence[int], cap: int | None = None) -> int:
    """Largest f <= cap (default n) with distinct syndromes for all fault sets of size <= f."""
    n = len(cols)
    top = n if cap is None else min(cap, n)
    seen: set[int] = {0}  # the empty fault set
    for size in range(1, top + 1):
        for combo in itertools.combinations(cols, size):
            s = 0
            for c in combo:
                s |= c
            if s in seen:
                return size - 1
            seen.add(s)
    return top


def _check_table(table: npt.ArrayLike) -> BoolArray:
    t = np.asarray(table)
    if t.ndim != 2:
        raise ConfigurationError(f"table: expected a 2-D (k, n) array, got shape {t.shape}")
    return np.ascontiguousarray(t != 0)


def table_isolable_faults(table: npt.ArrayLike) -> int:
    """Largest f such that all fault sets of size <= f have distinct syndromes.

    The empty fault set counts (its syndrome is all False), so a sensor whose column is empty
    gives 0. A table whose every fault set is distinct gives n.

    Parameters
    ----------
    table : array_like of bool, shape (k, n)
    """
    return _table_isolable_from_columns(_columns(_check_table(table)))


def syndrome(table: npt.ArrayLike, fault_set: Iterable[int]) -> BoolArray:
    """OR of the table's columns in ``fault_set``: shape (k,) bool."""
    t = _check_table(table)
    n = t.shape[1]
    s = np.zeros(t.shape[0], dtype=bool)
    for i in fault_set:
        if not 0 <= int(i) < n:
            raise ConfigurationError(f"fault_set: sensor index {i} outside 0..{n - 1}")
        s |= t[:, int(i)]
    return s


@dataclass(frozen=True)
class Decoding:
    """Outcome of decoding one observed syndrome.

    Attributes
    ----------
    status : str
        "none" (no relation violated), "isolated" (one smallest fault set explains it),
        "unisolated" (several fault sets of the smallest size explain it) or "inconsistent"
        (no fault set of at most ``max_faults`` sensors explains it).
    faults : tuple of int
        The isolated fault set (empty unless status is "isolated").
    candidates : tuple of tuple of int
        Every smallest fault set that explains the syndrome (one when isolated).
    """

    status: str
    faults: tuple[int, ...] = ()
    candidates: tuple[tuple[int, ...], ...] = ()


class DiagnosisTable:
    """The document's diagnosis table with a precomputed syndrome -> fault-set lookup.

    Parameters
    ----------
    table : array_like of bool, shape (k, n)
        ``T[k, i] = (c_ki != 0)``.
    max_faults : int
        Largest fault set the decoder considers.

    Notes
    -----
    Decoding one sample is a dictionary lookup on the syndrome's bytes.
    """

    def __init__(self, table: npt.ArrayLike, max_faults: int = 2) -> None:
        t = _check_table(table)
        n = t.shape[1]
        if isinstance(max_faults, bool) or not isinstance(max_faults, int) or max_faults < 0:
            raise ConfigurationError(f"max_faults: {max_faults!r} must be an integer >= 0")
        max_faults = min(max_faults, n)
        t.setflags(write=False)
        self.table: BoolArray = t
        self.max_faults = max_faults
        lookup: dict[bytes, list[tuple[int, ...]]] = {}
        size_of: dict[bytes, int] = {}
        for size in range(max_faults + 1):
            for combo in itertools.combinations(range(n), size):
                key = np.any(t[:, list(combo)], axis=1).tobytes() if combo else bytes(t.shape[0])
                if key in size_of and size_of[key] < size:
                    continue
                size_of[key] = size
                lookup.setdefault(key, []).append(combo)
        self._lookup: dict[bytes, Decoding] = {}
        for key, sets in lookup.items():
            if size_of[key] == 0:
                self._lookup[key] = Decoding("none", (), ((),))
            elif len(sets) == 1:
                self._lookup[key] = Decoding("isolated", sets[0], (sets[0],))
            else:
                self._lookup[key] = Decoding("unisolated", (), tuple(sets))
        self._inconsistent = Decoding("inconsistent")

    @property
    def shape(self) -> tuple[int, int]:
        """(k relations, n sensors)."""
        k, n = self.table.shape
        return int(k), int(n)

    def decode(self, observed: npt.ArrayLike) -> Decoding:
        """Decode an observed syndrome (bool, shape (k,)), e.g. ``|r_k| > eps_k``."""
        obs = np.ascontiguousarray(observed, dtype=bool)
        if obs.shape != (self.table.shape[0],):
            raise ConfigurationError(
                f"observed: expected shape ({self.table.shape[0]},), got {obs.shape}"
            )
        return self._lookup.get(obs.tobytes(), self._inconsistent)


def decode(table: npt.ArrayLike, observed: npt.ArrayLike, max_faults: int = 2) -> Decoding:
    """One-shot decoding (builds a DiagnosisTable; keep one for repeated use)."""
    return DiagnosisTable(table, max_faults).decode(observed)


# -- a relation set that spans the parity space ----------------------------------------------


@dataclass(frozen=True, eq=False)
class RelationSet:
    """Relations chosen for diagnosis.

    Attributes
    ----------
    relations : tuple of Relation, length k
    C : ndarray, shape (k, n)
        Row k is ``c_k``; residuals ``r = C m``.
    table : ndarray of bool, shape (k, n)
        ``T[k, i] = (c_ki != 0)``.
    noise_gain : ndarray, shape (k,)
        ``|c_k|``: residual k has sigma ``sigma * |c_k|``.
    """

    relations: tuple[Relation, ...]
    C: FloatArray
    table: BoolArray
    noise_gain: FloatArray

    @classmethod
    def from_relations(cls, relations: Sequence[Relation]) -> RelationSet:
        if not relations:
            raise ConfigurationError("relations: at least one relation is needed")
        c = np.vstack([r.coefficients for r in relations])
        table = c != 0.0
        gain = np.linalg.norm(c, axis=1)
        for a in (c, table, gain):
            a.setflags(write=False)
        return cls(relations=tuple(relations), C=c, table=table, noise_gain=gain)

    @property
    def rank(self) -> int:
        """Rank of C (n - 3 when the set spans the parity space)."""
        return matrix_rank(self.C)

    def residuals(self, m: npt.ArrayLike) -> FloatArray:
        """``r = C m`` for m of shape (n,) or (T, n); returns (k,) or (T, k)."""
        r: FloatArray = np.asarray(m, dtype=np.float64) @ self.C.T
        return r

    def diagnosis_table(self, max_faults: int = 2) -> DiagnosisTable:
        return DiagnosisTable(self.table, max_faults)


def _isolation_score(cols: Sequence[int], max_faults: int) -> tuple[int, int, int]:
    """Isolation of fault sets of at most ``max_faults`` sensors by a table with these columns.

    (table-isolable faults capped at max_faults, distinct non-empty columns, distinct
    syndromes among all fault sets of at most max_faults sensors).
    """
    tif = _table_isolable_from_columns(cols, cap=max_faults)
    distinct_cols = len({c for c in cols if c})
    syndromes: set[int] = {0}
    for size in range(1, min(max_faults, len(cols)) + 1):
        for combo in itertools.combinations(cols, size):
            s = 0
            for c in combo:
                s |= c
            syndromes.add(s)
    return tif, distinct_cols, len(syndromes)


def select_relations(
    h: npt.ArrayLike | SensorArray, max_support: int = 4, max_faults: int = 2
) -> RelationSet:
    """A set of minimal relations that spans the parity space and maximises isolation.

    Adding a row to the table never merges two syndromes, so the set of all minimal relations
    reaches the best isolation score for fault sets of at most ``max_faults`` sensors:
    (table-isolable faults up to max_faults, distinct columns, distinct syndromes of those
    fault sets). Starting from it, relations are dropped, largest support first, whenever the
    rest still spans the parity space (rank n - 3) and keeps that score. The result prefers
    small supports, as the document does, and no relation can be removed without losing rank
    or isolation of up to max_faults faults.

    Parameters
    ----------
    h : array_like, shape (n, 3), or SensorArray
    max_support : int
        Largest relation support allowed (the document asks for at most three sensors).
    max_faults : int
        Largest fault set the isolation score looks at (>= 1). Without a cap a layout in general
        position keeps nearly every relation (each one is the only witness separating some
        pair of large fault sets) and the selection costs grow combinatorially.

    Raises
    ------
    ConfigurationError
        When the relations of at most ``max_support`` sensors do not span the parity space.
    """
    hm = _as_h(h)
    n = hm.shape[0]
    need = n - 3
    if isinstance(max_faults, bool) or not isinstance(max_faults, int) or max_faults < 1:
        raise ConfigurationError(f"max_faults: {max_faults!r} must be an integer >= 1")
    candidates = minimal_relations(hm, max_support)
    if need <= 0:
        raise ConfigurationError(f"H: {n} sensors leave no parity space (n - 3 = {need})")
    c_all = np.vstack([r.coefficients for r in candidates]) if candidates else np.zeros((0, n))
    got = matrix_rank(c_all)
    if got < need:
        raise ConfigurationError(
            f"max_support: relations of at most {max_support} sensors span rank {got} "
            f"of the parity space, n - 3 = {need} needed"
        )
    # Column i of the table as a bit mask over candidate rows (bit r = candidate r); dropping
    # candidate r clears bit r. Rank through the Gram matrix G = C^T C (n x n): dropping row c_r
    # gives G - c_r c_r^T, and rank(C) = rank(G).
    cols = [0] * n
    for r, rel in enumerate(candidates):
        for i in rel.support:
            cols[i] |= 1 << r
    gram = c_all.T @ c_all
    target = _isolation_score(cols, max_faults)
    chosen = set(range(len(candidates)))
    for r in reversed(range(len(candidates))):
        if len(chosen) == 1:
            break
        trial_cols = [c & ~(1 << r) for c in cols]
        if _isolation_score(trial_cols, max_faults) != target:
            continue
        trial_gram = gram - np.outer(c_all[r], c_all[r])
        eig = np.linalg.eigvalsh(trial_gram)
        if int(np.sum(eig > GRAM_TOLERANCE * max(1.0, float(eig[-1])))) < need:
            continue
        chosen.discard(r)
        cols, gram = trial_cols, trial_gram
    logger.debug(
        "select_relations: n=%d candidates=%d chosen=%d score=%s",
        n,
        len(candidates),
        len(chosen),
        target,
    )
    return RelationSet.from_relations([candidates[r] for r in sorted(chosen)])
