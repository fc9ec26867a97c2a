"""Parity space basics against their definitions and independent formulations."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from fdir.geometry import SensorArray
from fdir.parity import (
    all_subsets_span,
    count_bases,
    detectable_faults,
    isolable_faults,
    min_isolation_angle_deg,
    parity_matrix,
    precision_index,
    projector,
    spans_3d,
)

PRESETS = ["seed-4", "seed-6", "seed-7", "seed-8", "seed-9", "structural-9"]


def random_h(seed: int, n: int) -> np.ndarray:
    h = np.random.default_rng(seed).normal(size=(n, 3))
    return h / np.linalg.norm(h, axis=1, keepdims=True)


@pytest.mark.parametrize("name", PRESETS)
def test_parity_matrix_definition(name: str) -> None:
    h = SensorArray.preset(name).H
    n = h.shape[0]
    v = parity_matrix(h)
    assert v.shape == (n - 3, n)
    assert np.allclose(v @ h, 0.0, atol=1e-12)
    assert np.allclose(v @ v.T, np.eye(n - 3), atol=1e-12)
    # W = V^T V = I - H (H^T H)^-1 H^T, computed here with the pseudo-inverse
    assert np.allclose(v.T @ v, projector(h), atol=1e-12)
    assert np.allclose(projector(h), np.eye(n) - h @ np.linalg.pinv(h), atol=1e-12)


def test_parity_vector_is_free_of_specific_force() -> None:
    h = SensorArray.preset("seed-9").H
    v = parity_matrix(h)
    acc = np.random.default_rng(0).normal(size=(20, 3)) * 9.81
    assert np.allclose((acc @ h.T) @ v.T, 0.0, atol=1e-10)


def test_precision_index_optimum_and_hand_values() -> None:
    # H^T H = (n/3) I gives 9/n: the structural nine (3 I) and an orthogonal triad (I)
    assert precision_index(SensorArray.preset("structural-9").H) == pytest.approx(1.0)
    assert precision_index(np.eye(3)) == pytest.approx(3.0)
    # seed-4: H^T H = I + s s^T with s = (1,1,1)/sqrt3 -> inverse I - s s^T / 2, trace 3 - 1/2
    assert precision_index(SensorArray.preset("seed-4").H) == pytest.approx(2.5)
    for seed in range(3):
        h = random_h(seed, 7)
        assert precision_index(h) >= 9 / 7 - 1e-12


@pytest.mark.parametrize("seed", range(4))
def test_min_isolation_angle_from_parity_columns(seed: int) -> None:
    h = random_h(seed, 6)
    v = parity_matrix(h)
    angles = [
        math.degrees(
            math.acos(
                min(
                    1.0,
                    abs(float(v[:, i] @ v[:, j]))
                    / (np.linalg.norm(v[:, i]) * np.linalg.norm(v[:, j])),
                )
            )
        )
        for i, j in itertools.combinations(range(6), 2)
    ]
    assert min_isolation_angle_deg(h) == pytest.approx(min(angles), abs=1e-9)


@pytest.mark.parametrize("seed", range(20))
def test_min_isolation_angle_of_parallel_fault_directions_is_zero_to_the_float_floor(
    seed: int,
) -> None:
    """Four sensors have a 1-D parity space, so every pair's fault directions are parallel.

    acos of a cosine rounded to 1 - 2^-53 is already 1.2e-6 degrees; the atan2 form keeps
    the angle at the rounding level of the columns (about 1e-12 degrees).
    """
    h = np.random.default_rng(seed).normal(size=(4, 3))
    assert 0.0 <= min_isolation_angle_deg(h) < 1e-9


def test_min_isolation_angle_degenerate() -> None:
    assert min_isolation_angle_deg(SensorArray.preset("seed-4").H) == pytest.approx(0.0, abs=1e-6)
    # a sensor covered by no relation (x y z + duplicate x): w_yy = 0
    h = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 0]], dtype=float)
    assert min_isolation_angle_deg(h) == 0.0


@pytest.mark.parametrize("name", PRESETS)
def test_count_bases_by_rank(name: str) -> None:
    h = SensorArray.preset(name).H
    by_rank = sum(
        1
        for c in itertools.combinations(range(h.shape[0]), 3)
        if np.linalg.matrix_rank(h[list(c)]) == 3
    )
    assert count_bases(h) == by_rank
    assert count_bases(h, healthy=[0, 1, 2]) == int(np.linalg.matrix_rank(h[:3]) == 3)


def test_span_helpers() -> None:
    h = SensorArray.preset("seed-9").H
    assert spans_3d(h)
    assert not spans_3d(h, [0, 1, 2, 3, 6])  # x x' y y' S1: the XY plane
    assert spans_3d(h, [0, 2, 4])
    assert not all_subsets_span(h, 5)
    assert all_subsets_span(h, 6)
    assert not all_subsets_span(h, 2)


@pytest.mark.parametrize(
    ("name", "det", "iso"),
    [
        ("seed-4", 1, 0),
        ("seed-6", 2, 1),
        ("seed-7", 3, 1),
        ("seed-8", 3, 1),
        ("seed-9", 3, 1),
        ("structural-9", 2, 1),
    ],
)
def test_fault_counts_hand_values(name: str, det: int, iso: int) -> None:
    # hand: the largest plane holds p sensors (seed-9: x x' y y' S1 = 5, structural: 6,
    # seed-8: x x' y y' = 4, seed-7/6: 3, seed-4: 2); det = n - p - 1, iso = floor(det / 2)
    h = SensorArray.preset(name).H
    assert detectable_faults(h) == det
    assert isolable_faults(h) == iso


def test_general_position_counts() -> None:
    # no three axes coplanar: every triple spans, det = n - 3, iso = floor((n - 3) / 2)
    for n in (4, 5, 6, 7):
        h = random_h(n, n)
        assert detectable_faults(h) == n - 3
        assert isolable_faults(h) == (n - 3) // 2
