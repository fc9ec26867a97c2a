"""The scalar checks shared by fdir's entry points (fdir.validation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir.errors import ConfigurationError
from fdir.flight_profile import FlightProfile
from fdir.validation import non_negative_float, positive_float, positive_int, real_float


@pytest.mark.parametrize("value", [1, 2.5, np.float32(0.5), np.int64(3), np.uint8(7)])
def test_real_numbers_pass_as_floats(value: object) -> None:
    out = positive_float("x", value)
    assert type(out) is float and out == float(value)  # type: ignore[arg-type]


@pytest.mark.parametrize("value", [True, "1.0", None, 1 + 0j, [1.0], np.array([1.0])])
def test_what_is_not_a_real_number_is_named(value: object) -> None:
    with pytest.raises(ConfigurationError, match=r"^x: .* is not a number$"):
        real_float("x", value)


@pytest.mark.parametrize(
    ("check", "value", "limit"),
    [
        (positive_float, 0.0, "> 0"),
        (positive_float, -1.0, "> 0"),
        (positive_float, math.inf, "> 0"),
        (positive_float, math.nan, "> 0"),
        (non_negative_float, -1e-9, ">= 0"),
        (non_negative_float, math.inf, ">= 0"),
    ],
)
def test_out_of_range_names_field_value_and_limit(check: object, value: float, limit: str) -> None:
    with pytest.raises(ConfigurationError) as info:
        check("rate_hz", value, "Hz")  # type: ignore[operator]
    assert str(info.value) == f"rate_hz: {value!r} must be finite and {limit} Hz"


def test_limits_themselves() -> None:
    assert non_negative_float("drag", 0.0) == 0.0
    assert positive_float("t", 5e-324) == 5e-324
    assert positive_int("n", 0, minimum=0) == 0
    assert positive_int("n", np.int16(4)) == 4
    for bad in (0, 2.0, True, "3"):
        with pytest.raises(ConfigurationError, match=r"^n: .* must be an integer >= 1$"):
            positive_int("n", bad)


def test_entry_points_use_it() -> None:
    # a string duration was a TypeError from math.isfinite before the shared check
    with pytest.raises(ConfigurationError, match=r"^duration: '60' is not a number$"):
        FlightProfile([], "60")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match=r"^gimbal_hz: -1.0 must be finite and >= 0 Hz$"):
        FlightProfile([], 60.0, gimbal_hz=-1.0)
