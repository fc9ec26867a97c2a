"""The named layouts: every preset builds, and the optimised ones meet their requirements.

The requirements are checked by brute force here (numpy rank of every sensor subset), not
through fdir.parity, so the test stands on its own.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fdir.errors import UnknownPresetError
from fdir.geometry import SensorArray
from fdir.presets import (
    OPTIMISED_AXES,
    OPTIMISED_MODES,
    PRESET_NAMES,
    SEED5_SKEW_AXES,
    SEED_LAYOUTS,
    optimised_layout,
)


def _every_subset_spans(h: np.ndarray, size: int) -> bool:
    return all(
        np.linalg.matrix_rank(h[list(rows)], tol=1e-9) == 3
        for rows in itertools.combinations(range(h.shape[0]), size)
    )


def _isolable(h: np.ndarray) -> int:
    """Largest f with every (n - 2f)-subset spanning 3-D (brute force)."""
    n = h.shape[0]
    f = 0
    while n - 2 * (f + 1) >= 3 and _every_subset_spans(h, n - 2 * (f + 1)):
        f += 1
    return f


def _precision(h: np.ndarray) -> float:
    return float(np.trace(np.linalg.inv(h.T @ h)))


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_every_preset_builds(name: str) -> None:
    array = SensorArray.preset(name)
    assert array.name == name
    assert np.allclose(np.linalg.norm(array.H, axis=1), 1.0)
    assert np.linalg.matrix_rank(array.H) == 3
    assert len(set(array.labels)) == array.n


def _isolation_angles_deg(h: np.ndarray) -> np.ndarray:
    """Every pairwise isolation angle acos(|w_ij| / sqrt(w_ii w_jj)), from an SVD null space."""
    n = h.shape[0]
    u, _s, _vt = np.linalg.svd(h)
    v = u[:, 3:].T  # (n - 3, n), V H = 0, V V^T = I
    w = v.T @ v
    i, j = np.triu_indices(n, 1)
    cos = np.abs(w[i, j]) / np.sqrt(w[i, i] * w[j, j])
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def test_opt_presets_recorded_for_every_n() -> None:
    assert sorted(OPTIMISED_AXES) == sorted(OPTIMISED_MODES) == [f"opt-{n}" for n in range(4, 10)]
    for name, axes in OPTIMISED_AXES.items():
        n = int(name.split("-")[1])
        mode = OPTIMISED_MODES[name]
        assert mode in ("free", "primaries")
        assert len(axes) == (n if mode == "free" else n - 3)
        for axis in axes:
            assert abs(float(np.linalg.norm(axis)) - 1.0) < 2e-6  # 6-decimal rounding
        array = SensorArray.preset(name)
        assert array.n == n
        if mode == "free":
            # labels A1..An; the rotation gauge: A1 on +x, A2 in the xy plane
            assert array.labels == tuple(f"A{i + 1}" for i in range(n))
            assert np.allclose(array.H[0], [1.0, 0.0, 0.0]) and array.H[1, 2] == 0.0
        else:
            assert array.labels[:3] == ("x", "y", "z")


@pytest.mark.parametrize(("name", "isolable"), [("opt-7", 2), ("opt-8", 2), ("opt-9", 2)])
def test_opt_7_to_9_isolate_any_two_additive_faults(name: str, isolable: int) -> None:
    h = SensorArray.preset(name).H
    assert _every_subset_spans(h, h.shape[0] - 4)
    assert _isolable(h) >= isolable


@pytest.mark.parametrize("name", ["opt-5", "opt-6"])
def test_opt_5_and_6_isolate_any_one_additive_fault(name: str) -> None:
    h = SensorArray.preset(name).H
    assert _every_subset_spans(h, h.shape[0] - 2)


@pytest.mark.parametrize("n", [5, 6, 7, 8, 9])
def test_opt_precision_within_five_percent_of_optimum(n: int) -> None:
    assert 9.0 / n - 1e-9 <= _precision(SensorArray.preset(f"opt-{n}").H) <= 1.05 * 9.0 / n


def test_opt_4_is_a_regular_tetrahedron() -> None:
    # four sensors detect one additive fault and isolate none; the best precision is
    # 9/4 (H^T H = (4/3) I) and the best worst-case parity weight min w_jj is
    # trace(W)/4 = 1/4: the four axes of a regular tetrahedron (|cos| = 1/3 for every pair)
    h = SensorArray.preset("opt-4").H
    assert _precision(h) == pytest.approx(9.0 / 4.0, abs=1e-5)
    gram = h @ h.T
    assert np.allclose(np.abs(gram[np.triu_indices(4, 1)]), 1.0 / 3.0, atol=1e-5)
    w = np.eye(4) - h @ np.linalg.inv(h.T @ h) @ h.T
    assert np.allclose(np.diag(w), 0.25, atol=1e-5)


def test_opt_5_and_opt_6_reach_the_angle_bounds() -> None:
    # the parity space of five sensors is a plane: five fault lines in a plane are at most
    # 180/5 = 36 deg apart; that of six is 3-D, where six lines are at most acos(1/sqrt 5)
    # = 63.43 deg apart (the six diagonals of the icosahedron)
    assert _isolation_angles_deg(SensorArray.preset("opt-5").H).min() == pytest.approx(
        36.0, abs=1e-3
    )
    six = _isolation_angles_deg(SensorArray.preset("opt-6").H)
    assert six.min() == pytest.approx(np.degrees(np.arccos(1 / np.sqrt(5))), abs=1e-3)


@pytest.mark.parametrize("n", [7, 8, 9])
def test_opt_angles_below_the_welch_bound(n: int) -> None:
    # n unit vectors in R^d (d = n - 3) have max |cos| >= sqrt((n - d) / (d (n - 1)))
    bound = np.degrees(np.arccos(np.sqrt(3.0 / ((n - 3) * (n - 1)))))
    smallest = _isolation_angles_deg(SensorArray.preset(f"opt-{n}").H).min()
    assert 55.0 < smallest <= bound


def test_seed_5_precision_bound_with_orthogonal_primaries() -> None:
    """With x, y, z among five sensors, trace((H^T H)^-1) >= 2.0 = 1.11 * 9/5.

    So no layout that keeps the primaries meets the 5 % target: seed-5 (x y z S4 S5) stays
    within 4 % of the bound 2.0 (reached by two orthogonal free axes); opt-5, whose five axes
    are all free, is below 2.0.
    """
    rng = np.random.default_rng(5)
    free = rng.standard_normal((20000, 2, 3))
    free /= np.linalg.norm(free, axis=2, keepdims=True)
    g = np.eye(3) + np.einsum("kai,kaj->kij", free, free)
    traces = np.trace(np.linalg.inv(g), axis1=1, axis2=2)
    assert traces.min() >= 2.0 - 1e-12
    orthogonal = np.vstack([np.eye(3), [[0.6, 0.8, 0.0], [0.0, 0.0, 1.0]]])
    assert _precision(orthogonal) == pytest.approx(2.0)
    assert 2.0 <= _precision(SensorArray.preset("seed-5").H) <= 1.04 * 2.0 + 1e-5
    assert _precision(SensorArray.preset("opt-5").H) < 2.0


def test_seed_5_is_x_y_z_and_the_recorded_s4_s5() -> None:
    seed5 = SensorArray.preset("seed-5")
    assert seed5.labels == tuple(SEED_LAYOUTS["seed-5"])
    assert np.allclose(seed5.H[:3], np.eye(3))
    s45 = np.array(SEED5_SKEW_AXES)
    assert np.allclose(seed5.H[3:], s45 / np.linalg.norm(s45, axis=1, keepdims=True))
    # S4, S5 are general directions (in no coordinate plane) and isolate one fault with x, y, z
    assert np.all(np.abs(s45) > 0.1)
    assert _every_subset_spans(seed5.H, 3)


def test_unknown_preset_names_the_choices() -> None:
    with pytest.raises(UnknownPresetError, match=r"preset 'opt-3'.*seed-9"):
        SensorArray.preset("opt-3")


def test_optimised_layout_is_data_for_opt_presets_only() -> None:
    labels, vectors = optimised_layout("opt-4")
    assert labels == ["A1", "A2", "A3", "A4"]
    assert np.array_equal(vectors, np.array(OPTIMISED_AXES["opt-4"]))
    # seed presets are built from SEED_LAYOUTS and the catalogue, not from recorded vectors
    with pytest.raises(UnknownPresetError, match=r"'seed-9': not an optimised preset"):
        optimised_layout("seed-9")
