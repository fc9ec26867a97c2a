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
from fdir.presets import OPTIMISED_SKEW_AXES, PRESET_NAMES, SEED_LAYOUTS, preset_array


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


def test_opt_presets_recorded_for_every_n() -> None:
    assert sorted(OPTIMISED_SKEW_AXES) == [f"opt-{n}" for n in range(4, 10)]
    for name, axes in OPTIMISED_SKEW_AXES.items():
        n = int(name.split("-")[1])
        assert len(axes) == n - 3
        for axis in axes:
            assert abs(float(np.linalg.norm(axis)) - 1.0) < 2e-6  # 6-decimal rounding


@pytest.mark.parametrize(("name", "isolable"), [("opt-7", 2), ("opt-8", 2), ("opt-9", 2)])
def test_opt_7_to_9_isolate_any_two_additive_faults(name: str, isolable: int) -> None:
    h = preset_array(name).H
    assert _every_subset_spans(h, h.shape[0] - 4)
    assert _isolable(h) >= isolable


@pytest.mark.parametrize("name", ["opt-5", "opt-6"])
def test_opt_5_and_6_isolate_any_one_additive_fault(name: str) -> None:
    h = preset_array(name).H
    assert _every_subset_spans(h, h.shape[0] - 2)


@pytest.mark.parametrize("n", [6, 7, 8, 9])
def test_opt_precision_within_five_percent_of_optimum(n: int) -> None:
    assert _precision(preset_array(f"opt-{n}").H) <= 1.05 * 9.0 / n


def test_opt_5_precision_bound_with_orthogonal_primaries() -> None:
    """With x, y, z among five sensors, trace((H^T H)^-1) >= 2.0 = 1.11 * 9/5.

    So the 5 % target cannot be met by any layout that keeps the primaries; opt-5 stays
    within 4 % of the bound 2.0 (reached by two orthogonal free axes).
    """
    rng = np.random.default_rng(5)
    free = rng.standard_normal((20000, 2, 3))
    free /= np.linalg.norm(free, axis=2, keepdims=True)
    g = np.eye(3) + np.einsum("kai,kaj->kij", free, free)
    traces = np.trace(np.linalg.inv(g), axis1=1, axis2=2)
    assert traces.min() >= 2.0 - 1e-12
    orthogonal = np.vstack([np.eye(3), [[0.6, 0.8, 0.0], [0.0, 0.0, 1.0]]])
    assert _precision(orthogonal) == pytest.approx(2.0)
    assert 2.0 <= _precision(preset_array("opt-5").H) <= 1.04 * 2.0 + 1e-5


def test_opt_4_is_the_body_diagonal() -> None:
    # four sensors: every isolation angle is 0 and the precision 2.5 for any fourth axis;
    # the best worst-case detection (max min w_jj = 1/6) is the body diagonal S
    h = preset_array("opt-4").H
    assert np.allclose(np.abs(h[3]), 1.0 / np.sqrt(3.0), atol=1e-6)
    assert _precision(h) == pytest.approx(2.5)


def test_seed_5_uses_opt_5_free_axes() -> None:
    seed5 = preset_array("seed-5")
    opt5 = preset_array("opt-5")
    assert seed5.labels == tuple(SEED_LAYOUTS["seed-5"])
    assert np.allclose(seed5.H, opt5.H)


def test_unknown_preset_names_the_choices() -> None:
    with pytest.raises(UnknownPresetError, match=r"preset 'opt-3'.*seed-9"):
        preset_array("opt-3")
