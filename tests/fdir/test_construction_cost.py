"""What a Pipeline's construction computes: subsets on first use, thresholds once per setting."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fdir import SensorArray
from fdir.errors import ConfigurationError
from fdir.pipeline import Pipeline
from fdir.reconstruction import GeometryTable, _build
from fdir.thresholds import ThresholdSet


def test_a_table_builds_a_subset_on_first_use_only() -> None:
    array = SensorArray.preset("seed-9")
    table = GeometryTable(array, np.full(9, 2e-3))
    assert table._cache == {}  # nothing built up front (used to be all 512 subsets)
    mask = table.full_mask & ~0b101
    geo = table.get(mask)
    assert set(table._cache) == {mask}
    assert table.get(mask) is geo  # one object per subset: the pipeline compares with `is`


def test_a_subset_built_late_equals_one_built_directly() -> None:
    array = SensorArray.preset("seed-9")
    sigma = np.full(9, 2e-3)
    table = GeometryTable(array, sigma)
    for mask in (table.full_mask, table.full_mask & ~1, 0b111, 0b11):
        geo = table.get(mask)
        counts = (table.bases(mask), *table.fault_capacity(mask))
        direct = _build(table.H, sigma, mask, table.spans(mask), counts)
        for field in dataclasses.fields(geo):
            a, b = getattr(geo, field.name), getattr(direct, field.name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b)
            else:
                assert a == b


def test_equal_settings_share_one_threshold_set() -> None:
    first = ThresholdSet.build(max_dof=6, rate_hz=200.0, false_alarm_budget=0.02)
    again = ThresholdSet.build(max_dof=6, rate_hz=200.0, false_alarm_budget=0.02)
    other = ThresholdSet.build(max_dof=6, rate_hz=200.0, false_alarm_budget=0.03)
    assert again is first
    assert other is not first and other.p_sample != first.p_sample
    derived = ThresholdSet._derive(6, 200.0, 0.02, 0.01, 1e-3, 3e-4, 20.0, None, 2e-3, 0.5)
    assert derived == first


def test_refused_settings_are_refused_every_time() -> None:
    for _ in range(2):
        with pytest.raises(ConfigurationError, match="window_s"):
            ThresholdSet.build(max_dof=6, rate_hz=200.0, window_s=-1.0)
    with pytest.raises(ConfigurationError, match="rate_hz"):
        ThresholdSet.build(max_dof=6, rate_hz=math.nan)


def test_two_pipelines_of_one_layout_share_their_tables() -> None:
    array = SensorArray.preset("seed-9")
    a = Pipeline(array, noise_sigma=2e-3)
    b = Pipeline(array, noise_sigma=2e-3)
    assert a.thresholds is b.thresholds and a.geometry is b.geometry
