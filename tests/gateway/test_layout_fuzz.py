"""Layout files, fuzzed: whatever the bytes or the JSON, a layout or one UsageError line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdir import SensorArray
from gateway.cli import UsageError
from gateway.layout_file import LAYOUT_FILE_KEYS, layout_from_mapping, load_layout

numbers = (
    st.integers(-(10**30), 10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.floats(-2.0, 2.0)
)
json_values = st.recursive(
    st.none() | st.booleans() | numbers | st.text(max_size=12),
    lambda inner: (
        st.lists(inner, max_size=10) | st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=40,
)
# documents near the real format, so that the checks beyond the first are reached
rows = st.lists(st.lists(numbers, min_size=0, max_size=4), min_size=0, max_size=10)
near_layouts = st.fixed_dictionaries(
    {"labels": st.lists(st.text(max_size=4), max_size=10)},
    optional={
        "name": st.text(max_size=10) | json_values,
        "vectors": rows | json_values,
        "angles": rows | json_values,
        "scale_factors": st.lists(numbers, max_size=10) | json_values,
    },
)


def _accepted_or_one_line(call: object) -> None:
    try:
        array = call()  # type: ignore[operator]
    except UsageError as error:
        text = str(error)
        assert text and "\n" not in text
    else:
        assert isinstance(array, SensorArray)


@pytest.mark.slow
@settings(suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(near_layouts | json_values)
def test_any_json_document_is_a_layout_or_one_usage_line(document: object) -> None:
    _accepted_or_one_line(lambda: layout_from_mapping(document, "fuzz.json"))


@pytest.mark.slow
@settings(
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    deadline=None,
)
@given(st.binary(max_size=300) | near_layouts.map(lambda d: json.dumps(d).encode()))
def test_any_file_content_is_a_layout_or_one_usage_line(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "layout.json"
    path.write_bytes(data)
    _accepted_or_one_line(lambda: load_layout(str(path)))


def test_the_fuzz_reaches_valid_layouts() -> None:
    """The strategies are not all refusals: a real layout file passes through the same path."""
    doc = {
        "name": "tetra",
        "labels": ["a", "b", "c", "d"],
        "vectors": [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]],
    }
    assert set(doc) <= set(LAYOUT_FILE_KEYS)
    assert layout_from_mapping(doc, "t").n == 4
