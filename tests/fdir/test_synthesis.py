"""fdir.synthesis: the enumeration's requirements against brute force, the optimiser's maths
against finite differences and closed forms, and the recorded opt-N presets reproduced."""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pytest

from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.morphology import (
    ENUMERATION_DIRECTIONS,
    MorphologicalAnalysis,
    _Catalogue,
    assess_allocation,
    enumerate_allocations,
    enumerate_variants,
)
from fdir.presets import SEED_LAYOUTS
from fdir.relations import minimal_relations
from fdir.synthesis import (
    AXIS_MODES,
    MODE_FREE,
    MODE_PRIMARIES,
    OptimisationSettings,
    _Evaluator,
    _Parametrisation,
    canonical_axes,
    check_mode,
    cone_axes,
    default_isolation,
    default_mode,
    isolation_target,
    layout_figures,
    optimise_layout,
    precision_bound,
    smallest_eigenvalues_3x3,
)

CATALOGUE7 = ENUMERATION_DIRECTIONS[:7]


def _layout(cat: _Catalogue, counts: tuple[int, ...]) -> np.ndarray:
    return cat.vectors[np.repeat(np.arange(len(counts)), counts)]


# -- requirement (a): independent sources, brute force over sensor subsets ---------------------


def _brute_sources(h: np.ndarray, u: np.ndarray, cap: int) -> int:
    """Most pairwise-disjoint sensor sets whose span contains u (exhaustive search)."""
    n = h.shape[0]

    def contains(rows: tuple[int, ...]) -> bool:
        sub = h[list(rows)]
        return np.linalg.matrix_rank(np.vstack([sub, u]), tol=1e-9) == np.linalg.matrix_rank(
            sub, tol=1e-9
        )

    def best(free: frozenset[int], need: int) -> int:
        if need == 0 or not free:
            return 0
        top = 0
        first = min(free)
        # either `first` is in no source, or in one source of size <= 3 drawn from `free`
        top = best(free - {first}, need)
        others = sorted(free - {first})
        for size in range(0, 3):
            for extra in itertools.combinations(others, size):
                rows = (first, *extra)
                if contains(rows):
                    top = max(top, 1 + best(free - set(rows), need - 1))
                    if top >= need:
                        return top
        return top

    return best(frozenset(range(n)), cap)


@pytest.mark.slow
@pytest.mark.parametrize("n", [5, 6, 7])
def test_sources_match_brute_force(n: int) -> None:
    cat = _Catalogue(CATALOGUE7)
    rng = np.random.default_rng(n)
    allocations = enumerate_allocations(n, CATALOGUE7)
    picks = rng.choice(len(allocations), size=min(25, len(allocations)), replace=False)
    for index in picks:
        counts = allocations[index]
        h = _layout(cat, counts)
        for u, c in enumerate(counts):
            if c:
                assert cat.sources(counts, u) == _brute_sources(h, cat.vectors[u], 3), counts


def test_sources_hand_cases() -> None:
    # seed-9: x has x, x', {y, S1}, {z, S3}: 4 sources (capped at 3); seed-4: x has only x and
    # {y, z, S}
    seed9 = assess_allocation(SEED_LAYOUTS["seed-9"])
    assert seed9.triple_redundant and min(seed9.sources.values()) == 3
    seed4 = assess_allocation(SEED_LAYOUTS["seed-4"])
    assert seed4.sources == {"x": 2, "y": 2, "z": 2, "S": 2}
    assert not seed4.triple_redundant


# -- requirement (b): every sensor in a relation of <= 3 sensors --------------------------------


@pytest.mark.parametrize("n", [5, 6])
def test_small_relations_match_fdir_relations(n: int) -> None:
    cat = _Catalogue(ENUMERATION_DIRECTIONS)
    for counts in enumerate_allocations(n):
        h = _layout(cat, counts)
        covered = {i for r in minimal_relations(h, max_support=3) for i in r.support}
        variant = cat.variant(counts)
        assert variant.small_relations == (covered == set(range(n))), counts
        labels = variant.labels
        uncovered_labels = {labels[i].rstrip("'") for i in range(n) if i not in covered}
        assert set(variant.uncovered) == uncovered_labels


def test_seed_8_relation_of_s_and_seed_5_fails_b() -> None:
    # S and S' make an eq. 1 pair; S4 and S5 (generic) only enter relations of four sensors
    assert assess_allocation(SEED_LAYOUTS["seed-8"]).small_relations
    seed5 = assess_allocation(SEED_LAYOUTS["seed-5"])
    assert set(seed5.uncovered) == {"x", "y", "z", "S4", "S5"}


# -- the enumeration -------------------------------------------------------------------------


@pytest.mark.parametrize("n", [4, 6, 9])
@pytest.mark.parametrize("k", [7, 9])
def test_allocation_count_formula(n: int, k: int) -> None:
    # compositions of the n - 3 spare sensors over k directions, minus those with no skew axis
    names = ENUMERATION_DIRECTIONS[:k]
    expected = math.comb(n - 3 + k - 1, k - 1) - math.comb(n - 3 + 2, 2)
    allocations = enumerate_allocations(n, names)
    assert len(allocations) == expected == len(set(allocations))
    assert all(sum(c) == n and min(c[:3]) >= 1 and any(c[3:]) for c in allocations)


def test_classes_are_axis_relabellings() -> None:
    cat = _Catalogue(CATALOGUE7)
    for counts in enumerate_allocations(6, CATALOGUE7):
        rep = cat.canonical(counts)
        a = np.sort(np.abs(np.linalg.svd(_layout(cat, counts), compute_uv=False)))
        b = np.sort(np.abs(np.linalg.svd(_layout(cat, rep), compute_uv=False)))
        assert np.allclose(a, b)  # congruent layouts: same singular values
    # seed-9 is invariant; 2S1 ... and 2S2 ... fall in one class
    assert cat.canonical((2, 2, 2, 1, 1, 1, 0)) == (2, 2, 2, 1, 1, 1, 0)
    assert cat.canonical((1, 1, 1, 2, 1, 0, 0)) == cat.canonical((1, 1, 1, 0, 2, 1, 0))


@functools.cache
def _report(n: int, require_isolable: int | None = None) -> MorphologicalAnalysis:
    return enumerate_variants(n, require_isolable=require_isolable)


@pytest.mark.slow
def test_synthesize_9_keeps_the_documents_choice() -> None:
    report = _report(9)
    seed9 = report.find(SEED_LAYOUTS["seed-9"])
    assert seed9 is not None, "seed-9 (B1) must be admissible under (a) and (b)"
    assert seed9.preset == "seed-9"
    assert seed9.figures.isolable_faults == 1
    assert seed9.figures.scale_factor_isolable_faults == 4
    assert seed9.figures.bases == 51
    assert report.allocations == 896 and report.classes == 189
    assert report.passed_all == len(report.admissible) <= report.passed_both
    ranks = [r.rank for r in report.admissible]
    assert ranks == list(range(1, len(ranks) + 1))
    keys = [r.figures.sort_key() for r in report.admissible]
    assert keys == sorted(keys)
    for r in report.admissible:
        assert r.variant.triple_redundant and r.variant.small_relations


@pytest.mark.slow
def test_require_isolable_filters_and_validates() -> None:
    report = _report(9, 2)
    assert len(report.admissible) < len(_report(9).admissible)
    assert report.admissible, "x y z 2S1 2S2 2S3 isolates two additive faults"
    assert all(r.figures.isolable_faults >= 2 for r in report.admissible)
    assert report.find(SEED_LAYOUTS["seed-9"]) is None
    with pytest.raises(ConfigurationError, match=r"require_isolable: -1"):
        enumerate_variants(9, require_isolable=-1)
    with pytest.raises(ConfigurationError, match=r"require_isolable: 4 .* at most 3 for n = 9"):
        enumerate_variants(9, require_isolable=4)


def test_small_n_have_no_admissible_variant() -> None:
    # (a) needs three sources per direction: impossible with 4 or 5 sensors
    for n in (4, 5):
        assert enumerate_variants(n).admissible == ()
    six = enumerate_variants(6)
    assert six.admissible[0].preset == "seed-6"


def test_enumeration_rejects_bad_n() -> None:
    for bad in (3, 11):
        with pytest.raises(ConfigurationError, match=rf"n: {bad} sensors"):
            enumerate_variants(bad)
    with pytest.raises(ConfigurationError, match="not an integer"):
        enumerate_variants(7.5)  # type: ignore[arg-type]


# -- optimiser maths ----------------------------------------------------------------------------


def test_precision_bound_and_isolation_targets() -> None:
    assert precision_bound(4, MODE_PRIMARIES) == 2.5 and precision_bound(5, MODE_PRIMARIES) == 2.0
    for n in range(6, 10):
        assert precision_bound(n, MODE_PRIMARIES) == pytest.approx(9.0 / n)
    for n in range(4, 10):
        assert precision_bound(n, MODE_FREE) == pytest.approx(9.0 / n)
    with pytest.raises(ConfigurationError, match=r"mode: 'tilted', expected one of free"):
        precision_bound(5, "tilted")
    assert [isolation_target(n) for n in range(4, 10)] == [0, 1, 1, 2, 2, 3]
    assert [default_isolation(n) for n in range(4, 10)] == [0, 1, 1, 2, 2, 2]
    # the bound for n = 4: any fourth unit axis gives trace 2.5 (Sherman-Morrison)
    rng = np.random.default_rng(4)
    for _ in range(20):
        s = rng.standard_normal(3)
        s /= np.linalg.norm(s)
        assert np.trace(np.linalg.inv(np.eye(3) + np.outer(s, s))) == pytest.approx(2.5)


def test_smallest_eigenvalue_closed_form() -> None:
    rng = np.random.default_rng(1)
    a = rng.standard_normal((300, 3, 3))
    a = a + a.transpose(0, 2, 1)
    a[0] = np.eye(3) * 2.0  # the p = 0 branch
    assert np.allclose(smallest_eigenvalues_3x3(a), np.linalg.eigvalsh(a)[:, 0], atol=1e-12)


def test_cone_axes_reach_the_precision_optimum() -> None:
    # n axes equally spaced on the cone of half-angle acos(1/sqrt 3): H^T H = (n/3) I
    for n in range(3, 10):
        h = cone_axes(n)
        assert np.allclose(np.linalg.norm(h, axis=1), 1.0)
        assert np.allclose(h.T @ h, n / 3.0 * np.eye(3), atol=1e-12)
        assert np.degrees(np.arccos(h[0, 2])) == pytest.approx(54.7356, abs=1e-4)
    # five on the cone: w_ij = -(1 + 2 cos(dphi)) / 5, w_ii = 2/5, so the closest fault
    # directions (dphi = 72 deg) are cos^-1((1 + 2 cos 72) / 2) = 36 deg apart
    f = layout_figures(cone_axes(5))
    assert f.min_isolation_angle_deg == pytest.approx(36.0)
    assert f.precision_index == pytest.approx(9.0 / 5.0)
    with pytest.raises(ConfigurationError, match="n: 2 axes"):
        cone_axes(2)


@pytest.mark.parametrize("mode", AXIS_MODES)
def test_parametrisation_gauge_and_starts(mode: str) -> None:
    n = 7
    param = _Parametrisation(n, mode)
    rng = np.random.default_rng(3)
    v = rng.standard_normal((n if mode == MODE_FREE else n - 3, 3))
    p = param.start(v)
    assert p.shape == (param.size,) == (2 * n - 3 if mode == MODE_FREE else 2 * (n - 3),)
    h = param.axes(p)
    u = v / np.linalg.norm(v, axis=1, keepdims=True)
    if mode == MODE_FREE:
        # A1 on +x, A2 in the xy plane; the start is v rotated (same Gram matrix)
        assert np.allclose(h[0], [1.0, 0.0, 0.0]) and abs(h[1, 2]) < 1e-15
        assert np.allclose(h @ h.T, u @ u.T, atol=1e-12)
        assert np.isclose(np.linalg.det(h[:3]), np.linalg.det(u[:3]))  # a proper rotation
    else:
        assert np.allclose(h[:3], np.eye(3)) and np.allclose(h[3:], u)
    # deltas are the derivatives of the rows they move
    eps = 1e-7
    d = param.deltas(p)
    for j in range(param.size):
        e = np.zeros_like(p)
        e[j] = eps
        diff = (param.axes(p + e) - param.axes(p - e)) / (2 * eps)
        moved = np.flatnonzero(np.abs(diff).max(axis=1) > 1e-9)
        assert moved.tolist() in ([param.rows[j]], [])
        assert np.allclose(diff[param.rows[j]], d[j], atol=1e-7)
    with pytest.raises(ConfigurationError, match="mode: 'skew'"):
        _Parametrisation(n, "skew")
    assert check_mode(mode) == mode


@pytest.mark.parametrize("mode", AXIS_MODES)
@pytest.mark.parametrize(("n", "target"), [(4, 0), (5, 1), (7, 2), (9, 2)])
def test_jacobian_matches_finite_differences(n: int, target: int, mode: str) -> None:
    ev = _Evaluator(n, target, mode)
    p = np.random.default_rng(n).uniform(-3.0, 3.0, ev.param.size)
    _values, d_angles, d_sv, d_diag, d_prec = ev.jacobian(p)
    assert np.allclose(ev.precision_gradient(p), d_prec)
    eps = 1e-6
    for j in range(p.size):
        e = np.zeros_like(p)
        e[j] = eps
        hi = ev.parts(ev.param.axes(p + e))
        lo = ev.parts(ev.param.axes(p - e))
        assert np.allclose(d_diag[:, j], (hi[2] - lo[2]) / (2 * eps), atol=1e-6)
        assert d_prec[j] == pytest.approx((hi[3] - lo[3]) / (2 * eps), abs=1e-6)
        if target > 0:
            assert np.allclose(d_angles[:, j], (hi[0] - lo[0]) / (2 * eps), atol=1e-5)
            # subsets with a repeated smallest eigenvalue have no derivative: skip them
            smooth = np.abs(hi[1] - lo[1]) < 1.0
            numeric = (hi[1] - lo[1]) / (2 * eps)
            gram = np.linalg.eigvalsh(
                np.einsum("ski,skj->sij", *(2 * [ev.param.axes(p)[ev.subsets]]))
            )
            simple = (gram[:, 1] - gram[:, 0]) > 1e-6
            assert np.allclose(d_sv[smooth & simple, j], numeric[smooth & simple], atol=1e-5)


def test_figures_agree_with_parity_module() -> None:
    from fdir import parity

    for n in range(5, 10):
        h = SensorArray.preset(f"opt-{n}").H
        f = layout_figures(h)
        assert f.min_isolation_angle_deg == pytest.approx(parity.min_isolation_angle_deg(h))
        assert f.precision_index == pytest.approx(parity.precision_index(h))
        k = n - 2 * default_isolation(n)
        brute = min(
            np.linalg.svd(h[list(c)], compute_uv=False)[-1]
            for c in itertools.combinations(range(n), k)
        )
        assert f.min_subset_singular_value == pytest.approx(brute)


def test_canonical_axes_sign_and_rounding() -> None:
    a = canonical_axes([[-0.6, -0.8, 0.0], [0.0, 0.0, -2.0]])
    assert a.tolist() == [[0.6, 0.8, 0.0], [0.0, 0.0, 1.0]]  # descending order
    assert not np.any(np.signbit(a[a == 0.0]))
    # free mode keeps the gauge rows (A1 on +x, A2 in the xy plane) in front
    b = canonical_axes([[1.0, 0.0, 0.0], [-0.6, -0.8, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]], 6, 2)
    assert b.tolist() == [[1.0, 0, 0], [0.6, 0.8, 0], [0, 1.0, 0], [0, 0, 1.0]]


def test_optimiser_settings_validated() -> None:
    with pytest.raises(ConfigurationError, match="starts: 0"):
        OptimisationSettings(starts=0)
    with pytest.raises(ConfigurationError, match=r"margin: 1\.5"):
        OptimisationSettings(margin=1.5)
    with pytest.raises(ConfigurationError, match=r"isolate: 2 .* at most 1 for n = 5"):
        optimise_layout(5, OptimisationSettings(isolate=2))
    with pytest.raises(ConfigurationError, match=r"n: 3 sensors"):
        optimise_layout(3)
    with pytest.raises(ConfigurationError, match=r"mode: 'both'"):
        OptimisationSettings(mode="both")


# -- the recorded presets are what the optimiser gives ------------------------------------------

#: Reproduction tolerance of the recorded presets (the same numbers as the command's).
ANGLE_TOL_DEG = 0.05
PRECISION_TOL = 1e-3
MARGIN_TOL = 1e-3


def _assert_reproduces(n: int, mode: str, preset: str) -> None:
    """optimise_layout in ``mode`` gives the recorded preset's figures (rotation invariant:
    raw vectors are never compared)."""
    result = optimise_layout(n, OptimisationSettings(mode=mode))
    assert result.mode == mode
    recorded = layout_figures(SensorArray.preset(preset).H)
    got = result.figures
    assert got.isolation_target == recorded.isolation_target == default_isolation(n)
    assert abs(got.min_isolation_angle_deg - recorded.min_isolation_angle_deg) <= ANGLE_TOL_DEG
    assert abs(got.precision_index - recorded.precision_index) <= PRECISION_TOL
    assert abs(got.min_subset_singular_value - recorded.min_subset_singular_value) <= MARGIN_TOL
    assert abs(got.min_parity_weight - recorded.min_parity_weight) <= MARGIN_TOL
    # the requirements hold for the fresh result too
    settings = OptimisationSettings()
    assert (
        got.precision_index <= (1 + settings.precision_tolerance) * precision_bound(n, mode) + 1e-5
    )
    if default_isolation(n) > 0:
        assert got.min_subset_singular_value >= settings.margin - 1e-5
    if mode == MODE_FREE:
        assert np.allclose(result.H[0], [1.0, 0.0, 0.0]) and result.H[1, 2] == 0.0


def test_recorded_presets_use_the_default_modes() -> None:
    assert all(default_mode(n) == MODE_FREE for n in range(4, 10))
    assert default_mode(11) == MODE_FREE  # nothing recorded: free


@pytest.mark.slow
@pytest.mark.parametrize("n", [5, 6])
def test_optimiser_reproduces_recorded_presets(n: int) -> None:
    _assert_reproduces(n, MODE_FREE, f"opt-{n}")


def test_optimiser_reproduces_seed_5_with_primaries_kept() -> None:
    # the document's S4, S5: two axes added to x, y, z
    _assert_reproduces(5, MODE_PRIMARIES, "seed-5")


def test_free_axes_beat_kept_primaries_for_six() -> None:
    # primaries-mode layouts are free-mode layouts too, so the free optimum is at least as
    # good; for six sensors it is strictly better (63.4 deg against 49.9 deg)
    kept = optimise_layout(6, OptimisationSettings(mode=MODE_PRIMARIES)).figures
    free = layout_figures(SensorArray.preset("opt-6").H)
    assert free.min_isolation_angle_deg > kept.min_isolation_angle_deg + 5.0
    assert free.precision_index < kept.precision_index


@pytest.mark.slow
@pytest.mark.parametrize("n", [4, 7, 8, 9])
def test_optimiser_reproduces_recorded_presets_slow(n: int) -> None:
    _assert_reproduces(n, MODE_FREE, f"opt-{n}")
