"""evaluation.isolability: which campaign faults any method could isolate on a layout.

Checked against derivations made here in other terms: the parity columns' angles for the
additive faults, and for the scale faults the layout's structural counts
(`fdir.analysis.scale_factor_fault_counts`) and the per-axis ambiguity of parallel sensors.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from evaluation.isolability import isolable
from fdir import parity
from fdir.analysis import scale_factor_fault_counts
from fdir.geometry import SensorArray

PRESETS = ["seed-4", "seed-5", "seed-6", "seed-9", "structural-9", "opt-4", "opt-5", "opt-7"]


def _columns(layout: str) -> np.ndarray:
    """The parity basis's columns v_j (r x n), from an orthonormal basis of H's left null space."""
    h = SensorArray.preset(layout).H
    u, _, _ = np.linalg.svd(h, full_matrices=True)
    return np.asarray(u[:, 3:].T)


@pytest.mark.parametrize("layout", PRESETS)
def test_an_offset_is_isolable_where_no_other_column_is_parallel_to_its_own(layout: str) -> None:
    v = _columns(layout)
    n = v.shape[1]
    for j in range(n):
        cosines = [
            abs(float(v[:, j] @ v[:, k])) / (np.linalg.norm(v[:, j]) * np.linalg.norm(v[:, k]))
            for k in range(n)
            if k != j
        ]
        expected = v.shape[0] >= 2 and max(cosines) < 1.0 - 1e-9
        assert isolable(layout, "bias", [j]) == expected, (layout, j)


@pytest.mark.parametrize("layout", PRESETS)
def test_two_offsets_are_isolable_where_their_plane_holds_no_third_column(layout: str) -> None:
    v = _columns(layout)
    n = v.shape[1]
    for a, b in itertools.combinations(range(n), 2):
        expected = v.shape[0] >= 3 and all(
            np.linalg.matrix_rank(v[:, [a, b, k]], tol=1e-9) == 3
            for k in range(n)
            if k not in (a, b)
        )
        assert isolable(layout, "bias2", (a, b)) == expected, (layout, a, b)


@pytest.mark.parametrize("layout", PRESETS)
def test_a_single_scale_fault_is_isolable_where_the_structure_isolates_one(layout: str) -> None:
    _, isolable_count, _ = scale_factor_fault_counts(SensorArray.preset(layout).H)
    n = SensorArray.preset(layout).n
    for j in range(n):
        assert isolable(layout, "scale", [j]) == (isolable_count >= 1)
        assert (
            isolable(layout, "ramp", [j]) == isolable(layout, "sign", [j]) == (isolable_count >= 1)
        )


def test_two_scale_faults_on_one_axis_of_parallel_sensors_are_not_isolable() -> None:
    array = SensorArray.preset("structural-9")
    h = array.H
    for a, b in itertools.combinations(range(array.n), 2):
        same_axis = abs(float(h[a] @ h[b])) > 1.0 - 1e-9
        assert isolable("structural-9", "scale2", (a, b)) == (not same_axis), (a, b)
    # the seed layouts have no parallel sensors: every pair can be told apart by excitation
    assert all(isolable("seed-9", "scale2", p) for p in itertools.combinations(range(9), 2))


def test_frozen_and_absent_outputs_are_always_isolable() -> None:
    assert isolable("seed-4", "stuck", [2]) and isolable("opt-4", "dead", [0])
    assert not isolable("seed-4", "bias", [2])


def test_an_unknown_kind_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="fault kind: 'drift'"):
        isolable("seed-9", "drift", [1])


def test_the_projector_columns_span_what_the_basis_columns_span() -> None:
    # the module works on W = V^T V; its columns are V^T v_j, the same angles as the v_j
    v = _columns("seed-6")
    w = parity.projector(SensorArray.preset("seed-6").H)
    np.testing.assert_allclose(w, v.T @ v, atol=1e-12)
