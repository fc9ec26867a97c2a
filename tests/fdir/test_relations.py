"""Relations, the diagnosis table and its decoder, against brute force and hand derivations."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.relations import (
    DiagnosisTable,
    Relation,
    decode,
    minimal_relations,
    select_relations,
    syndrome,
    table_isolable_faults,
)

SEEDS = ["seed-4", "seed-6", "seed-7", "seed-8", "seed-9", "structural-9"]


def gram_dependent(h: np.ndarray, subset: tuple[int, ...]) -> bool:
    """Dependence by the Gram determinant (a different test from the code's SVD rank)."""
    sub = h[list(subset)]
    return abs(float(np.linalg.det(sub @ sub.T))) < 1e-12


def brute_minimal_supports(h: np.ndarray, max_support: int = 4) -> set[tuple[int, ...]]:
    n = h.shape[0]
    out = set()
    for size in range(2, max_support + 1):
        for s in itertools.combinations(range(n), size):
            if not gram_dependent(h, s):
                continue
            proper = (p for k in range(1, size) for p in itertools.combinations(s, k))
            if not any(gram_dependent(h, p) for p in proper):
                out.add(s)
    return out


def naive_table_isolable(table: np.ndarray) -> int:
    """Straight from the definition: all fault sets of size <= f have distinct syndromes."""
    k, n = table.shape
    best = 0
    for f in range(1, n + 1):
        syndromes = [
            tuple(np.any(table[:, list(fs)], axis=1)) if fs else (False,) * k
            for size in range(f + 1)
            for fs in itertools.combinations(range(n), size)
        ]
        if len(set(syndromes)) != len(syndromes):
            break
        best = f
    return best


def random_layout(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random axes with planted structure: a duplicate, an anti-parallel copy, a coplanar one."""
    h = rng.normal(size=(n, 3))
    h[1] = h[0]
    h[2] = -h[0] * 2.0
    h[4] = 0.3 * h[3] - 1.7 * h[5]
    return h / np.linalg.norm(h, axis=1, keepdims=True)


# -- minimal relations -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", SEEDS)
def test_relations_are_null_vectors_of_ht_with_their_support(name: str) -> None:
    a = SensorArray.preset(name)
    for rel in minimal_relations(a.H):
        assert np.allclose(rel.coefficients @ a.H, 0.0, atol=1e-12)
        assert rel.support == tuple(int(i) for i in np.flatnonzero(rel.coefficients))
        assert rel.coefficients.shape == (a.n,)
        # the document's form: one sensor with coefficient +1, expressed by the others
        assert any(abs(rel.coefficients[i] - 1.0) < 1e-12 for i in rel.support)
        # the residual of any specific force is zero
        acc = np.array([0.3, -1.2, 9.81])
        assert abs(float(rel.residual(a.H @ acc))) < 1e-12


@pytest.mark.parametrize("name", SEEDS)
def test_supports_match_gram_brute_force(name: str) -> None:
    a = SensorArray.preset(name)
    got = {r.support for r in minimal_relations(a.H)}
    assert got == brute_minimal_supports(a.H)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_supports_match_brute_force_on_random_layouts(seed: int) -> None:
    h = random_layout(np.random.default_rng(seed), 8)
    rels = minimal_relations(h)
    assert {r.support for r in rels} == brute_minimal_supports(h)
    supports = {r.support for r in rels}
    assert (0, 1) in supports and (0, 2) in supports and (1, 2) in supports
    assert (3, 4, 5) in supports
    anti = next(r for r in rels if r.support == (0, 2))
    assert anti.kind == "duplicate"
    assert np.allclose(anti.coefficients[[0, 2]], [1.0, 1.0])  # m_2 = -m_0


def test_hand_counted_relations_of_seed_9() -> None:
    # 3 duplicates (x x', y y', z z'); 4 planar per coordinate plane (S1 with one copy of x and
    # one of y, ...) = 12; four-sensor sets of distinct directions with no coplanar triple:
    # {x,y,S2,S3}, {x,z,S1,S2}, {y,z,S1,S3} with 2*2 copies each and {x|y|z, S1, S2, S3} with 2
    # copies each: 12 + 6 = 18 general relations.
    a = SensorArray.preset("seed-9")
    kinds = [r.kind for r in minimal_relations(a.H)]
    assert kinds.count("duplicate") == 3
    assert kinds.count("planar") == 12
    assert kinds.count("general") == 18
    assert kinds.count("skew") == 0


def test_document_equation_forms() -> None:
    # eq. 3 for seed-4: S = x cos a14 + y cos a24 + z cos a34 with cos = 1/sqrt3
    (rel,) = minimal_relations(SensorArray.preset("seed-4").H)
    assert rel.kind == "skew"
    assert rel.support == (0, 1, 2, 3)
    assert np.allclose(rel.coefficients, [-1 / math.sqrt(3)] * 3 + [1.0])
    assert rel.noise_gain == pytest.approx(math.sqrt(2.0))
    assert rel.describe(["x", "y", "z", "S"]) == "S = 0.5774 x + 0.5774 y + 0.5774 z"
    # eq. 2 for seed-6: S1 = x cos 45 + y cos 45
    a6 = SensorArray.preset("seed-6")
    rel2 = next(r for r in minimal_relations(a6.H) if r.support == (0, 1, 3))
    assert rel2.kind == "planar"
    assert np.allclose(rel2.coefficients[[0, 1, 3]], [-math.sqrt(0.5), -math.sqrt(0.5), 1.0])
    # eq. 1 for seed-9: x' = x
    a9 = SensorArray.preset("seed-9")
    rel1 = minimal_relations(a9.H)[0]
    assert rel1.kind == "duplicate" and rel1.support == (0, 1)
    assert np.allclose(rel1.coefficients[[0, 1]], [-1.0, 1.0])
    assert rel1.describe(a9.labels) == "x' = x"


def test_max_support_limits_and_validation() -> None:
    h = SensorArray.preset("seed-9").H
    assert all(len(r.support) <= 3 for r in minimal_relations(h, max_support=3))
    assert len(minimal_relations(h, max_support=2)) == 3
    assert len(minimal_relations(h, max_support=9)) == len(minimal_relations(h, max_support=4))
    with pytest.raises(ConfigurationError, match="max_support"):
        minimal_relations(h, max_support=1)
    with pytest.raises(ConfigurationError, match=r"shape \(n, 3\)"):
        minimal_relations(np.ones((4, 2)))
    bad = h.copy()
    bad[3] = 0.0
    with pytest.raises(ConfigurationError, match="row 3"):
        minimal_relations(bad)


# -- the relation set ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", [*SEEDS, "opt-7", "opt-9"])
def test_selected_set_spans_parity_space_and_keeps_best_isolation(name: str) -> None:
    a = SensorArray.preset(name)
    rs = select_relations(a)
    assert rs.rank == a.n - 3
    assert np.allclose(rs.C @ a.H, 0.0, atol=1e-12)
    assert np.array_equal(rs.table, rs.C != 0)
    assert np.allclose(rs.noise_gain, np.linalg.norm(rs.C, axis=1))
    every = np.vstack([r.coefficients for r in minimal_relations(a.H)]) != 0
    # the score looks at fault sets of at most max_faults = 2 sensors
    assert min(naive_table_isolable(rs.table), 2) == min(naive_table_isolable(every), 2)
    # no duplicated relation
    assert len({r.support for r in rs.relations}) == len(rs.relations)


def test_seed_9_needs_only_the_document_small_relations() -> None:
    # The document's requirement "relations of at most three sensors" is met by the choice.
    rs = select_relations(SensorArray.preset("seed-9"))
    assert max(len(r.support) for r in rs.relations) <= 3
    assert table_isolable_faults(rs.table) == 2


def test_select_max_faults_caps_the_score() -> None:
    # nine axes in general position: the full table isolates more than 3; a cap keeps far
    # fewer relations
    h = np.random.default_rng(9).normal(size=(9, 3))
    every = np.vstack([r.coefficients for r in minimal_relations(h)]) != 0
    assert table_isolable_faults(every) >= 3
    two = select_relations(h)
    three = select_relations(h, max_faults=3)
    assert table_isolable_faults(two.table) >= 2
    assert table_isolable_faults(three.table) >= 3
    assert len(two.relations) <= len(three.relations) < every.shape[0]
    with pytest.raises(ConfigurationError, match="max_faults"):
        select_relations(h, max_faults=0)


def test_select_needs_enough_support() -> None:
    with pytest.raises(ConfigurationError, match="max_support"):
        select_relations(SensorArray.preset("seed-4"), max_support=3)


# -- table isolation, syndromes, decoding ----------------------------------------------------------


def test_table_isolable_hand_cases() -> None:
    assert table_isolable_faults(np.eye(5, dtype=bool)) == 5
    assert table_isolable_faults(np.ones((1, 4), dtype=bool)) == 0  # seed-4: one relation
    assert table_isolable_faults(np.array([[1, 1, 0], [0, 0, 0]], dtype=bool)) == 0  # col 2 empty
    # structural triple x, x', x'': rows (x,x'), (x,x''), (x',x''): singles distinct, pairs all
    # give the full column
    t = np.array([[1, 1, 0], [1, 0, 1], [0, 1, 1]], dtype=bool)
    assert table_isolable_faults(t) == 1


@pytest.mark.parametrize("seed", range(6))
def test_table_isolable_matches_naive_definition(seed: int) -> None:
    rng = np.random.default_rng(seed)
    table = rng.random((int(rng.integers(3, 9)), int(rng.integers(3, 8)))) < 0.5
    assert table_isolable_faults(table) == naive_table_isolable(table)


def test_syndrome_is_or_of_columns() -> None:
    t = np.array([[1, 0, 0], [1, 1, 0], [0, 0, 1]], dtype=bool)
    assert syndrome(t, []).tolist() == [False, False, False]
    assert syndrome(t, [1]).tolist() == [False, True, False]
    assert syndrome(t, [0, 2]).tolist() == [True, True, True]
    with pytest.raises(ConfigurationError, match="index 3"):
        syndrome(t, [3])


def test_decoder_on_seed_9_isolates_every_pair() -> None:
    a = SensorArray.preset("seed-9")
    rs = select_relations(a)
    dt = DiagnosisTable(rs.table, max_faults=2)
    assert dt.decode(np.zeros(len(rs.relations), dtype=bool)).status == "none"
    for size in (1, 2):
        for fs in itertools.combinations(range(a.n), size):
            d = dt.decode(syndrome(rs.table, fs))
            assert d.status == "isolated", fs
            assert d.faults == fs
    # every relation violated: no pair explains it
    assert dt.decode(np.ones(len(rs.relations), dtype=bool)).status == "inconsistent"


def test_decoder_unisolated_on_structural_double_fault() -> None:
    a = SensorArray.preset("structural-9")
    rs = select_relations(a)
    d = decode(rs.table, syndrome(rs.table, [0, 1]), max_faults=2)
    assert d.status == "unisolated"
    assert d.faults == ()
    assert set(d.candidates) == {(0, 1), (0, 2), (1, 2)}
    single = decode(rs.table, syndrome(rs.table, [4]))
    assert single.status == "isolated" and single.faults == (4,)


def test_decoder_from_residuals_of_a_bias() -> None:
    # end to end: a bias on one sensor violates exactly the relations that contain it
    a = SensorArray.preset("seed-7")
    rs = select_relations(a)
    dt = rs.diagnosis_table()
    rng = np.random.default_rng(7)
    for j in range(a.n):
        m = a.H @ rng.normal(size=3)
        m[j] += 0.5
        observed = np.abs(rs.residuals(m)) > 1e-9
        assert dt.decode(observed).faults == (j,)


def test_decoder_validation() -> None:
    t = np.eye(3, dtype=bool)
    with pytest.raises(ConfigurationError, match="observed"):
        DiagnosisTable(t).decode(np.zeros(4, dtype=bool))
    with pytest.raises(ConfigurationError, match="max_faults"):
        DiagnosisTable(t, max_faults=-1)
    with pytest.raises(ConfigurationError, match="table"):
        DiagnosisTable(np.zeros(3, dtype=bool))


def test_relation_is_frozen() -> None:
    rel = minimal_relations(SensorArray.preset("seed-4").H)[0]
    assert isinstance(rel, Relation)
    with pytest.raises(AttributeError):
        rel.kind = "planar"  # type: ignore[misc]
    with pytest.raises(ValueError):
        rel.coefficients[0] = 2.0
