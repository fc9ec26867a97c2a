"""SensorArray: construction, validation messages that name the sensor, presets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir.errors import GeometryError, UnknownPresetError
from fdir.geometry import SensorArray, matrix_rank
from fdir.presets import CATALOGUE, PRESET_NAMES, SEED_LAYOUTS, direction

SEEDS_WITHOUT_OPT = [name for name in SEED_LAYOUTS if name != "seed-5"]


def test_basic_properties() -> None:
    a = SensorArray(["x", "y", "z", "s"], [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, 0.8, 0.0]])
    assert a.n == 4
    assert a.H.shape == (4, 3)
    assert a.labels == ("x", "y", "z", "s")
    assert np.array_equal(a.scale_factors, np.ones(4))
    assert a.index("s") == 3
    assert a.subset([0, 3]).shape == (2, 3)
    with pytest.raises(ValueError):
        a.H[0, 0] = 2.0  # immutable
    with pytest.raises(GeometryError, match="'q': not in layout"):
        a.index("q")


def test_from_vectors_normalises() -> None:
    a = SensorArray.from_vectors(["a", "b", "c"], [[2, 0, 0], [0, 3, 0], [0, 0, 0.5]])
    assert np.allclose(a.H, np.eye(3))


def test_from_angles() -> None:
    a = SensorArray.from_angles(["x", "y", "z", "s"], [[0, 0], [90, 0], [0, 90], [45, 0]])
    assert np.allclose(a.H[:3], np.eye(3), atol=1e-12)
    assert np.allclose(a.H[3], [math.sqrt(0.5), math.sqrt(0.5), 0.0])


def test_zero_vector_names_the_sensor() -> None:
    with pytest.raises(GeometryError, match=r"sensor 'b'.*zero length"):
        SensorArray.from_vectors(["a", "b", "c"], [[1, 0, 0], [0, 0, 0], [0, 0, 1]])


def test_non_unit_axis_names_the_sensor() -> None:
    with pytest.raises(GeometryError, match=r"sensor 'c'.*norm 2.*expected 1"):
        SensorArray(["a", "b", "c"], [[1, 0, 0], [0, 1, 0], [0, 0, 2]])


def test_rank_below_three() -> None:
    with pytest.raises(GeometryError, match="span only 2 dimension"):
        SensorArray.from_vectors(
            ["a", "b", "c", "d"], [[1, 0, 0], [0, 1, 0], [1, 1, 0], [-1, 0, 0]]
        )


def test_duplicate_labels_name_the_sensor() -> None:
    with pytest.raises(GeometryError, match=r"sensor 2 \('a'\): duplicate label.*sensor 0"):
        SensorArray(["a", "b", "a"], np.eye(3))


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"labels": ["a", "b"], "axes": np.eye(3)}, "expected 3 labels"),
        ({"labels": ["a", "b", "c"], "axes": np.ones((3, 2))}, r"shape \(n, 3\)"),
        ({"labels": ["a", "b"], "axes": np.eye(3)[:2]}, "at least 3 sensors"),
        ({"labels": ["a", "", "c"], "axes": np.eye(3)}, "sensor 1: empty label"),
        ({"labels": ["a", "b", "c"], "axes": [[1, 0, 0], [0, np.nan, 0], [0, 0, 1]]}, "'b'"),
        ({"labels": ["a", "b", "c"], "axes": np.eye(3), "scale_factors": [1, -1, 1]}, "'b'"),
        ({"labels": ["a", "b", "c"], "axes": np.eye(3), "scale_factors": [1, 1]}, "expected 3"),
    ],
)
def test_other_validation(kwargs: dict[str, object], pattern: str) -> None:
    with pytest.raises(GeometryError, match=pattern):
        SensorArray(**kwargs)  # type: ignore[arg-type]


def test_bad_angles() -> None:
    with pytest.raises(GeometryError, match="sensor 'b': elevation 95"):
        SensorArray.from_angles(["a", "b", "c"], [[0, 0], [0, 95], [90, 0]])
    with pytest.raises(GeometryError, match=r"shape \(n, 2\)"):
        SensorArray.from_angles(["a", "b", "c"], np.eye(3))


@pytest.mark.parametrize("name", SEEDS_WITHOUT_OPT)
def test_seed_presets_follow_the_catalogue(name: str) -> None:
    a = SensorArray.preset(name)
    assert a.name == name
    assert list(a.labels) == SEED_LAYOUTS[name]
    for label, row in zip(a.labels, a.H, strict=True):
        assert np.allclose(row, CATALOGUE[label.rstrip("'")])
    assert matrix_rank(a.H) == 3


def test_catalogue_is_unit_and_angles_match_fdir_md() -> None:
    for vector in CATALOGUE.values():
        assert np.linalg.norm(vector) == pytest.approx(1.0)
    # S is 54.7356 deg from each primary
    s = np.array(CATALOGUE["S"])
    assert math.degrees(math.acos(s[0])) == pytest.approx(54.7356, abs=1e-4)


def test_unknown_preset_and_direction() -> None:
    with pytest.raises(UnknownPresetError, match="'nine': unknown"):
        SensorArray.preset("nine")
    with pytest.raises(UnknownPresetError, match="not in the catalogue"):
        direction("Q")
    assert "seed-9" in PRESET_NAMES
    assert str(UnknownPresetError("plain")) == "plain"  # not quoted like a KeyError
