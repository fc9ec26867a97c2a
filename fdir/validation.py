"""Checks of scalar arguments, each failing with one line that names the field, the value and
the limit (`ConfigurationError`).

The pipeline, its configuration, the flight profiles, the calibration filter and the
distribution functions all take numbers from callers; these helpers say the same thing in the
same words wherever a number is refused. A real number is an int or float (numpy's included);
a bool, a string, a complex number or None is not one, whatever Python's ``float()`` would
make of it.
"""

from __future__ import annotations

import math
import numbers

from fdir.errors import ConfigurationError

__all__ = ["non_negative_float", "positive_float", "positive_int", "real_float"]


def _limit(unit: str) -> str:
    return f" {unit}" if unit else ""


def real_float(name: str, value: object) -> float:
    """``value`` as a float if it is a real number (finite or not)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigurationError(f"{name}: {value!r} is not a number")
    return float(value)


def positive_float(name: str, value: object, unit: str = "") -> float:
    """``value`` as a finite float > 0 (``unit`` is added to the message's limit)."""
    v = real_float(name, value)
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigurationError(f"{name}: {value!r} must be finite and > 0{_limit(unit)}")
    return v


def non_negative_float(name: str, value: object, unit: str = "") -> float:
    """``value`` as a finite float >= 0 (``unit`` is added to the message's limit)."""
    v = real_float(name, value)
    if not math.isfinite(v) or v < 0.0:
        raise ConfigurationError(f"{name}: {value!r} must be finite and >= 0{_limit(unit)}")
    return v


def positive_int(name: str, value: object, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum`` (an integral type: 3.0 is refused, like True)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ConfigurationError(f"{name}: {value!r} must be an integer >= {minimum}")
    return int(value)
