"""Structural analysis against independent brute force and hand-derived cases."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from fdir.analysis import (
    JSON_KEYS,
    ambiguity_dimension,
    analyze,
    direction_groups,
    smallest_scale_factor_ambiguity,
    to_json,
)
from fdir.claims import (
    AGREE,
    DISAGREE,
    MODEL_ADDITIVE,
    MODEL_SCALE,
    MODEL_TABLE,
    evaluate_claims,
    k_range_claims,
)
from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.parity import detectable_faults, isolable_faults, parity_matrix
from fdir.presets import CATALOGUE
from fdir.relations import select_relations, syndrome

DOCUMENT_PRESETS = ["seed-4", "seed-6", "seed-7", "seed-8", "seed-9", "structural-9"]


# -- independent references --------------------------------------------------------------------


def triple_product_bases(h: np.ndarray) -> int:
    """Independent triples by the scalar triple product h_i . (h_j x h_k)."""
    return sum(
        1
        for i, j, k in itertools.combinations(range(h.shape[0]), 3)
        if abs(float(h[i] @ np.cross(h[j], h[k]))) > 1e-9
    )


def largest_plane(h: np.ndarray) -> int:
    """Most sensors in one plane through the origin (planes through two sensors' axes)."""
    n = h.shape[0]
    best = 1
    for i, j in itertools.combinations(range(n), 2):
        normal = np.cross(h[i], h[j])
        if np.linalg.norm(normal) < 1e-9:
            continue
        normal /= np.linalg.norm(normal)
        best = max(best, int(np.sum(np.abs(h @ normal) < 1e-9)))
    return best


def excitation_matrix(h: np.ndarray, rng: np.random.Generator, samples: int = 12) -> np.ndarray:
    """Stack of V diag(H a_t) over random a_t: p_t = V diag(H a_t) e for scale errors e.

    Relative scale errors e are invisible in every sample exactly when this matrix maps e to 0
    (Pittelkau's null-space view, a different formulation from D H = H M).
    """
    v = parity_matrix(h)
    return np.vstack([v @ np.diag(h @ rng.normal(size=3)) for _ in range(samples)])


def random_null_dimension(g: np.ndarray, subset: tuple[int, ...]) -> int:
    sub = g[:, list(subset)]
    s = np.linalg.svd(sub, compute_uv=False)
    return len(subset) - int(np.sum(s > 1e-9 * max(1.0, float(s[0]))))


def catalogue_layout(rng: np.random.Generator, n: int) -> SensorArray:
    """A random pick of catalogue directions (repeats allowed) plus one random axis."""
    names = list(CATALOGUE)
    while True:
        picks = [names[int(i)] for i in rng.integers(0, len(names), size=n - 1)]
        vectors = [CATALOGUE[p] for p in picks] + [tuple(rng.normal(size=3))]
        h = np.array(vectors, dtype=float)
        if np.linalg.matrix_rank(h) == 3:
            return SensorArray.from_vectors([f"s{i}" for i in range(n)], h)


def cone(n: int, half_angle_deg: float, apex: bool = False) -> SensorArray:
    """n axes equally spaced in azimuth on a cone about z (optionally plus z itself)."""
    k = n - 1 if apex else n
    t = math.radians(half_angle_deg)
    rows = [
        (
            math.sin(t) * math.cos(2 * math.pi * i / k),
            math.sin(t) * math.sin(2 * math.pi * i / k),
            math.cos(t),
        )
        for i in range(k)
    ]
    if apex:
        rows = [(0.0, 0.0, 1.0), *rows]
    return SensorArray.from_vectors([f"a{i}" for i in range(n)], rows)


def icosahedron_diagonals() -> SensorArray:
    """The six axes normal to the dodecahedron's face pairs: (0, +-1, phi) and cyclic."""
    phi = (1 + math.sqrt(5)) / 2
    rows = [(0, 1, phi), (0, -1, phi), (1, phi, 0), (-1, phi, 0), (phi, 0, 1), (-phi, 0, 1)]
    return SensorArray.from_vectors([f"d{i}" for i in range(6)], rows)


# -- the issue's values ------------------------------------------------------------------------


def test_issue_values_structural_9() -> None:
    a = analyze(SensorArray.preset("structural-9"))
    assert (a.detectable_faults, a.isolable_faults) == (2, 1)
    assert a.fault_tolerance["additive"] == pytest.approx(1 / 9)
    assert a.scale_factor_isolable_faults == 1
    assert a.scale_factor_detectable_faults == 2
    # hand derivation: a common error on the three x sensors equals a rescaled a_x
    assert set(a.scale_factor_ambiguity) in ({0, 1, 2}, {3, 4, 5}, {6, 7, 8})
    assert not a.common_mode_only


def test_issue_values_seed_4() -> None:
    a = analyze(SensorArray.preset("seed-4"))
    assert (a.detectable_faults, a.isolable_faults) == (1, 0)
    assert a.scale_factor_isolable_faults == 1
    assert a.scale_factor_detectable_faults == 3
    assert a.common_mode_only


def test_issue_values_seed_9() -> None:
    a = analyze(SensorArray.preset("seed-9"))
    assert a.isolable_faults == 1
    assert a.scale_factor_isolable_faults == 4
    assert a.common_mode_only


# -- bases, directions, redundancy -------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "hand"),
    # structural: one of three per axis, 3^3; seed-4: every triple; seed-6: 20 - 3 coplanar
    # (x y S1, y z S2, x z S3); seed-7: 35 - 6 coplanar (+ z S1 S, x S2 S, y S3 S);
    # seed-8: 56 - 4 duplicate pairs x 6; seed-9: 84 - 3 x 7 with a duplicate - 3 x 4 coplanar.
    [
        ("structural-9", 27),
        ("seed-4", 4),
        ("seed-6", 17),
        ("seed-7", 29),
        ("seed-8", 32),
        ("seed-9", 51),
    ],
)
def test_bases_hand_counts(name: str, hand: int) -> None:
    a = SensorArray.preset(name)
    assert analyze(a).bases == hand == triple_product_bases(a.H)


@pytest.mark.parametrize("seed", [*range(4), *range(200, 208)])
def test_bases_and_rank_conditions_random(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = (
        catalogue_layout(rng, int(rng.integers(5, 9)))
        if seed < 200
        else catalogue_only_layout(seed)
    )
    r = analyze(a)
    assert r.bases == triple_product_bases(a.H)
    # the plane count of the analysis against fdir.parity's enumeration of subsets
    assert r.detectable_faults == detectable_faults(a.H)
    assert r.isolable_faults == isolable_faults(a.H)
    p = largest_plane(a.H)
    assert r.detectable_faults == a.n - p - 1


def test_directions_and_redundancy() -> None:
    groups = direction_groups(SensorArray.preset("seed-8").H)
    assert groups == [(0, 1), (2, 3), (4, 5), (6, 7)]
    anti = SensorArray.from_vectors(
        ["x", "-x", "y", "z"], [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, 1]]
    )
    r = analyze(anti)
    assert r.directions == 3
    assert r.redundancy == "structural"
    assert analyze(SensorArray.preset("seed-7")).redundancy == "functional"
    assert analyze(SensorArray.preset("seed-9")).redundancy == "mixed"
    assert analyze(SensorArray(["x", "y", "z"], np.eye(3))).redundancy == "none"


# -- the scale-factor ambiguity test -----------------------------------------------------------


@pytest.mark.parametrize("name", ["seed-4", "seed-6", "seed-7", "structural-9"])
def test_ambiguity_dimension_matches_random_excitation_for_every_subset(name: str) -> None:
    a = SensorArray.preset(name)
    g = excitation_matrix(a.H, np.random.default_rng(3))
    for size in range(1, a.n + 1):
        for u in itertools.combinations(range(a.n), size):
            assert ambiguity_dimension(a.H, u) == random_null_dimension(g, u), u


def catalogue_only_layout(seed: int) -> SensorArray:
    """Random catalogue directions only (more coplanar and parallel structure)."""
    rng = np.random.default_rng(seed)
    names = list(CATALOGUE)
    n = int(rng.integers(4, 9))
    while True:
        sub = names[: int(rng.integers(4, len(names) + 1))]
        h = np.array([CATALOGUE[sub[int(i)]] for i in rng.integers(0, len(sub), size=n)])
        if np.linalg.matrix_rank(h) == 3:
            return SensorArray.from_vectors([f"s{i}" for i in range(n)], h)


def labelled(*names: str) -> SensorArray:
    """A layout of catalogue directions; primes mark duplicates."""
    return SensorArray.from_vectors(names, [CATALOGUE[x.rstrip("'")] for x in names])


def brute_smallest_ambiguity(a: SensorArray, g: np.ndarray) -> int:
    return next(
        size
        for size in range(1, a.n + 1)
        for u in itertools.combinations(range(a.n), size)
        if random_null_dimension(g, u) > 0
    )


@pytest.mark.parametrize(
    ("layout", "hand"),
    [
        # z, z' alone carry the z axis: M = e_z e_z^T, d = 1 on them
        (labelled("x", "x'", "y", "y'", "z", "z'"), 2),
        # a line flat gives the smallest set: with x M = 0 and M = I on the YZ plane, y, z and
        # S2 share one error (the plane flat YZ would need all four x sensors)
        (labelled("x", "x'", "x''", "x'''", "y", "z", "S2"), 3),
        # z alone out of the XY plane
        (labelled("x", "y", "S1", "z"), 1),
    ],
)
def test_smallest_ambiguity_hand_cases(layout: SensorArray, hand: int) -> None:
    g = excitation_matrix(layout.H, np.random.default_rng(4))
    assert len(smallest_scale_factor_ambiguity(layout.H)) == brute_smallest_ambiguity(layout, g)
    assert len(smallest_scale_factor_ambiguity(layout.H)) == hand


@pytest.mark.parametrize("seed", [*range(100, 106), *range(200, 212)])
def test_smallest_ambiguity_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = (
        catalogue_layout(rng, int(rng.integers(4, 9)))
        if seed < 200
        else catalogue_only_layout(seed)
    )
    g = excitation_matrix(a.H, rng)
    brute = brute_smallest_ambiguity(a, g)
    got = smallest_scale_factor_ambiguity(a.H)
    assert len(got) == brute
    assert random_null_dimension(g, got) > 0
    r = analyze(a)
    assert r.scale_factor_detectable_faults == brute - 1
    assert r.scale_factor_isolable_faults == (brute - 1) // 2


def test_common_mode_is_always_an_ambiguity() -> None:
    for name in DOCUMENT_PRESETS:
        h = SensorArray.preset(name).H
        assert ambiguity_dimension(h, range(h.shape[0])) >= 1


def test_ambiguous_explanations_give_identical_data() -> None:
    # structural-9: scale errors eps on x, x', x'' vs. healthy sensors and a_x * (1 + eps)
    a = SensorArray.preset("structural-9")
    rng = np.random.default_rng(5)
    acc = rng.normal(size=(50, 3))
    eps = 2e-3
    e = np.zeros(9)
    e[:3] = eps
    faulty = (acc @ a.H.T) * (1 + e)
    healthy_other = (acc * np.array([1 + eps, 1.0, 1.0])) @ a.H.T
    assert np.allclose(faulty, healthy_other)
    # x y z S1: z alone carries the z axis, so its scale factor is unobservable
    h = SensorArray.from_vectors(
        ["x", "y", "z", "S1"], [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]]
    )
    r = analyze(h)
    assert r.scale_factor_ambiguity == (2,)
    assert (r.scale_factor_detectable_faults, r.detectable_faults) == (0, 0)


def test_scale_factor_isolation_seed_4_by_excitation() -> None:
    # windowed view: a scale error on sensor j gives p_t = v_j u_j(t) e_j; under 3-D excitation
    # the four candidates' sequences are pairwise non-proportional, so one fault is isolable
    a = SensorArray.preset("seed-4")
    v = parity_matrix(a.H)[0]
    u = np.random.default_rng(9).normal(size=(40, 3)) @ a.H.T  # u_j(t) = h_j . a(t)
    seqs = u * v  # column j: parity signal of a unit scale error on j
    for i, j in itertools.combinations(range(4), 2):
        pair = seqs[:, [i, j]]
        assert np.linalg.matrix_rank(pair, tol=1e-9) == 2


# -- the mission's remark ----------------------------------------------------------------------


def test_four_sensors_detect_but_never_isolate_an_additive_fault() -> None:
    rng = np.random.default_rng(11)
    for _ in range(5):
        h = rng.normal(size=(4, 3))
        r = analyze(SensorArray.from_vectors(["a", "b", "c", "d"], h))
        assert (r.detectable_faults, r.isolable_faults) == (1, 0)
        assert r.min_isolation_angle_deg == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("name", ["seed-7", "seed-9"])
def test_planar_skew_layouts_do_not_isolate_every_double_fault(name: str) -> None:
    """Confirms the mission's remark with a concrete pair of indistinguishable double faults.

    x, x', y, y', S1 (seed-9) or x, y, S1 (seed-7) lie in the XY plane; the bias pattern H a
    for a along z is supported on the other four sensors, F1 u F2. Bias b_F1 on F1 and -b_F2
    on F2 give the same parity vector and the same relation residuals.
    """
    a = SensorArray.preset(name)
    assert analyze(a).isolable_faults == 1
    b = a.H @ np.array([0.0, 0.0, 1.0])
    support = [int(i) for i in np.flatnonzero(np.abs(b) > 1e-12)]
    assert len(support) == 4
    f1, f2 = support[:2], support[2:]
    b1 = np.zeros(a.n)
    b1[f1] = b[f1]
    b2 = np.zeros(a.n)
    b2[f2] = -b[f2]
    v = parity_matrix(a.H)
    assert np.allclose(v @ b1, v @ b2)
    rs = select_relations(a)
    assert np.allclose(rs.residuals(b1), rs.residuals(b2))
    # the decoder sees the same syndrome for both explanations, so it is wrong for one of them
    seen1 = np.abs(rs.residuals(b1)) > 1e-9
    seen2 = np.abs(rs.residuals(b2)) > 1e-9
    assert np.array_equal(seen1, seen2)
    # ... although the table's OR model promises different syndromes: these magnitudes cancel
    # inside some relation, which the generic ("table") model excludes
    assert not np.array_equal(syndrome(rs.table, f1), syndrome(rs.table, f2))
    assert not np.array_equal(seen1, syndrome(rs.table, f1)) or not np.array_equal(
        seen2, syndrome(rs.table, f2)
    )


def test_seed_8_duplicates_also_block_double_isolation() -> None:
    # x x' y y' span only the XY plane: n - 4 = 4 sensors that do not span 3-D
    assert analyze(SensorArray.preset("seed-8")).isolable_faults == 1


# -- precision, angle, minimum detectable bias -------------------------------------------------


def test_mdb_reference_values_four_cone() -> None:
    r = analyze(cone(4, 54.7356))
    for key, ref in zip(("1e-3", "1e-5", "1e-7"), (12.8, 15.0, 16.8), strict=True):
        value = r.mdb_sigma[key]
        assert value is not None
        assert value == pytest.approx(ref, rel=0.02)


@pytest.mark.parametrize("layout", [icosahedron_diagonals(), cone(6, 63.4349, apex=True)])
def test_mdb_reference_values_dodecahedron(layout: SensorArray) -> None:
    h = layout.H
    cosines = np.abs(h @ h.T)[np.triu_indices(6, 1)]
    assert np.allclose(cosines, 1 / math.sqrt(5), atol=1e-5)
    r = analyze(layout)
    for key, ref in zip(("1e-3", "1e-5", "1e-7"), (9.8, 11.4, 12.6), strict=True):
        value = r.mdb_sigma[key]
        assert value is not None
        assert value == pytest.approx(ref, rel=0.02)
    assert r.precision_index == pytest.approx(9 / 6, rel=1e-5)
    assert r.isolable_faults == 1
    assert r.detectable_faults == 3


def test_too_many_sensors_is_refused() -> None:
    h = np.random.default_rng(2).normal(size=(21, 3))
    with pytest.raises(ConfigurationError, match=r"21 sensors.*at most 20"):
        analyze(SensorArray.from_vectors([f"s{i}" for i in range(21)], h))


def test_precision_index_and_angle_hand_values() -> None:
    # structural-9: H^T H = 3 I, PI = 1; W is block-diagonal with blocks I - J/3, so
    # w_ij = -1/3, w_ii = 2/3 within an axis: cos = 1/2, angle 60 deg
    r = analyze(SensorArray.preset("structural-9"))
    assert r.precision_index == pytest.approx(1.0)
    assert r.min_isolation_angle_deg == pytest.approx(60.0)
    r3 = analyze(SensorArray(["x", "y", "z"], np.eye(3)))
    assert all(v is None for v in r3.mdb_sigma.values())
    assert r3.relations is None


# -- claims and JSON ---------------------------------------------------------------------------


def test_claims_of_seed_9() -> None:
    claims = evaluate_claims(analyze(SensorArray.preset("seed-9")))
    diag = {c.model: c for c in claims if c.topic == "diagnosis"}
    assert diag[MODEL_ADDITIVE].verdict == DISAGREE and diag[MODEL_ADDITIVE].computed == 1
    assert diag[MODEL_TABLE].verdict == AGREE and diag[MODEL_TABLE].computed == 2
    assert diag[MODEL_SCALE].verdict == AGREE and diag[MODEL_SCALE].computed == 4
    table3 = [c for c in claims if c.topic == "table 3"]
    assert [c.computed for c in table3] == ["mixed", 6, 6]
    assert all(c.verdict == AGREE for c in table3)
    selfcal = {c.model: c for c in claims if c.topic == "self-calibration"}
    # healthy rest must span: at most 3 removed sensors keep seed-9 spanning
    assert selfcal[MODEL_SCALE].computed == 3


def test_claims_of_seed_4_and_structural() -> None:
    claims = evaluate_claims(analyze(SensorArray.preset("seed-4")))
    diag = {c.model: c.verdict for c in claims if c.topic == "diagnosis"}
    assert diag == {MODEL_ADDITIVE: DISAGREE, MODEL_TABLE: DISAGREE, MODEL_SCALE: AGREE}
    s9 = evaluate_claims(analyze(SensorArray.preset("structural-9")))
    assert {c.topic for c in s9} == {"diagnosis", "fault tolerance"}
    assert all(c.verdict == AGREE for c in s9)
    big = SensorArray.from_vectors(
        [f"s{i}" for i in range(10)], np.random.default_rng(1).normal(size=(10, 3))
    )
    assert evaluate_claims(analyze(big)) == []


def test_k_ranges() -> None:
    analyses = [analyze(SensorArray.preset(n)) for n in DOCUMENT_PRESETS]
    by = {(c.statement, c.model): c for c in k_range_claims(analyses)}
    assert by[("1 failure", MODEL_SCALE)].computed == "0.11 to 0.25"
    assert by[("1 failure", MODEL_SCALE)].verdict == AGREE
    assert by[("2 failures", MODEL_TABLE)].computed == "0.22 to 0.29"
    assert by[("2 failures", MODEL_ADDITIVE)].computed == "none"
    assert by[("2 failures", MODEL_ADDITIVE)].verdict == DISAGREE


def test_json_has_exactly_the_documented_keys() -> None:
    assert JSON_KEYS == (
        "name", "n", "labels", "axes",
        "directions", "redundancy", "spare", "bases", "detectable_faults", "isolable_faults",
        "table_isolable_faults", "scale_factor_detectable_faults", "scale_factor_isolable_faults",
        "scale_factor_ambiguity", "fault_tolerance", "precision_index",
        "min_isolation_angle_deg", "mdb_sigma",
    )  # fmt: skip
    for name in ("seed-4", "structural-9"):
        obj = to_json(analyze(SensorArray.preset(name)))
        assert tuple(obj) == JSON_KEYS
        text = json.dumps(obj, allow_nan=False)
        back = json.loads(text)
        assert back["n"] == len(back["labels"]) == len(back["axes"])
        assert set(back["mdb_sigma"]) == {"1e-3", "1e-5", "1e-7"}
        assert set(back["fault_tolerance"]) == {"additive", "scale_factor"}
        assert set(back["scale_factor_ambiguity"]) == {"smallest_set", "common_mode_only"}
    s9 = to_json(analyze(SensorArray.preset("structural-9")))
    assert s9["scale_factor_ambiguity"]["smallest_set"] == ["x", "x'", "x''"]
