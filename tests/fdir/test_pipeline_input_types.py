"""Types of `Pipeline.step` / `run` arguments (issue 10.7): anything but real numbers for
``raw`` and ``t``, or bools for ``present``, raises ConfigurationError naming the argument."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fdir import Pipeline, SensorArray
from fdir.errors import ConfigurationError

ARRAY = SensorArray.preset("seed-9")
N = ARRAY.n
GOOD_RAW = ARRAY.H @ np.array([3.0, -1.0, 9.0])


def _raises(argument: str, call: Any) -> str:
    with pytest.raises(ConfigurationError) as info:
        call()
    message = str(info.value)
    assert message.startswith(f"{argument}: "), message
    assert "\n" not in message and len(message) < 200, message
    return message


@pytest.mark.parametrize(
    ("raw", "words"),
    [
        (["a"] * N, ["not an array of real numbers", "<U1"]),
        (["1.0"] * N, ["not an array of real numbers"]),
        ([1.0] * (N - 1) + [None], ["dtype object"]),
        ([[1.0, 2.0]] + [[1.0]] * (N - 1), ["not a regular array"]),
        (np.full(N, 1.0 + 2.0j), ["complex128"]),
        ([1.0 + 0.0j] * N, ["complex128"]),
        (np.ones(N, dtype=bool), ["bool"]),
        ("123456789", ["not an array of real numbers"]),
    ],
)
def test_step_refuses_raw_that_is_not_real_numbers(raw: object, words: list[str]) -> None:
    pipe = Pipeline(ARRAY)
    message = _raises("raw", lambda: pipe.step(0.0, raw))  # type: ignore[arg-type]
    for word in words:
        assert word in message, message


@pytest.mark.parametrize(
    "present",
    [["False"] * N, ["True"] * N, [0.0] * N, [2] * N, [None] * N, [[True]] + [[True, False]] * 8],
)
def test_step_refuses_present_that_is_not_bools(present: object) -> None:
    pipe = Pipeline(ARRAY)
    _raises("present", lambda: pipe.step(0.0, GOOD_RAW, present))  # type: ignore[arg-type]


@pytest.mark.parametrize("t", ["25.0", b"1", 1.0 + 0.0j, None, True, [0.0], np.array([0.0])])
def test_step_refuses_a_time_that_is_not_a_real_number(t: object) -> None:
    pipe = Pipeline(ARRAY)
    _raises("t", lambda: pipe.step(t, GOOD_RAW))  # type: ignore[arg-type]


def test_step_accepts_real_numbers_of_any_width_and_0_1_presence() -> None:
    pipe = Pipeline(ARRAY)
    ints = np.rint(GOOD_RAW * 1000).astype(np.int32)
    est = pipe.step(np.float32(0.0), ints / 1000.0, [1] * N)
    assert est.valid
    est = pipe.step(1, GOOD_RAW.astype(np.float32).tolist(), np.ones(N, dtype=np.uint8))
    assert est.valid and not est.flags
    assert pipe.step(np.int64(2), GOOD_RAW + 1e-3, [True] * (N - 1) + [False]).flags == ("absent",)


def test_run_refuses_bad_types_naming_the_argument() -> None:
    pipe = Pipeline(ARRAY)
    t = np.arange(3) / 200.0
    raw = np.tile(GOOD_RAW, (3, 1)) + np.arange(3)[:, None] * 1e-3  # (identical frames: a hold)
    _raises("t", lambda: pipe.run(["0.0", "0.005", "0.01"], raw))
    _raises("raw", lambda: pipe.run(t, raw.astype(complex)))
    _raises("raw", lambda: pipe.run(t, [list(GOOD_RAW), list(GOOD_RAW), [1.0]]))
    _raises("present", lambda: pipe.run(t, raw, [["False"] * N] * 3))
    res = pipe.run(t.tolist(), raw.tolist(), np.ones((3, N), dtype=np.int8))
    assert res.valid.all()


_not_real = st.one_of(
    st.text(max_size=3),
    st.none(),
    st.complex_numbers(allow_nan=False, min_magnitude=1e-3, max_magnitude=10.0),
    st.builds(object),
)


@settings(max_examples=120, deadline=None, derandomize=True)
@given(
    good=st.lists(st.floats(-50.0, 50.0), min_size=N, max_size=N),
    where=st.integers(0, N - 1),
    bad=_not_real,
)
def test_one_non_real_entry_anywhere_in_raw_is_refused(
    good: list[float], where: int, bad: object
) -> None:
    raw: list[object] = list(good)
    raw[where] = bad
    pipe = Pipeline(ARRAY)
    _raises("raw", lambda: pipe.step(0.0, raw))  # type: ignore[arg-type]
    _raises("raw", lambda: pipe.run([0.0], [raw]))


@settings(max_examples=120, deadline=None, derandomize=True)
@given(
    where=st.integers(0, N - 1),
    bad=st.one_of(
        st.text(max_size=5),
        st.none(),
        st.floats(allow_nan=True),
        st.integers().filter(lambda v: v not in (0, 1)),
    ),
)
def test_one_non_bool_entry_anywhere_in_present_is_refused(where: int, bad: object) -> None:
    present: list[object] = [True] * N
    present[where] = bad
    pipe = Pipeline(ARRAY)
    _raises("present", lambda: pipe.step(0.0, GOOD_RAW, present))  # type: ignore[arg-type]


@settings(max_examples=60, deadline=None, derandomize=True)
@given(t=st.one_of(st.text(max_size=6), st.none(), st.complex_numbers(), st.booleans()))
def test_any_non_real_time_is_refused(t: object) -> None:
    pipe = Pipeline(ARRAY)
    _raises("t", lambda: pipe.step(t, GOOD_RAW))  # type: ignore[arg-type]


def test_a_nan_time_is_still_data_not_a_type_error() -> None:
    est = Pipeline(ARRAY).step(math.nan, GOOD_RAW)
    assert est.flags == ("time-not-finite",)
