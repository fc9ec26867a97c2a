"""Layout files: a sensor layout as a JSON file, read and checked (`accelgw analyze`, the daemon).

A layout file holds one JSON object::

    {"name": "my-rig", "labels": ["a", "b", "c", "d"],
     "vectors": [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]]}

with ``angles`` (azimuth, elevation in degrees) instead of ``vectors`` if preferred, and an
optional ``scale_factors`` list. Every problem is refused with a one-line `UsageError` that
names the file and the field.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

from fdir.errors import GeometryError
from fdir.geometry import SensorArray
from fdir.presets import PRESET_NAMES
from gateway.errors import UsageError

#: Keys a layout file may hold.
LAYOUT_FILE_KEYS: tuple[str, ...] = ("name", "labels", "vectors", "angles", "scale_factors")

#: Largest layout file read, bytes: a layout of 20 sensors takes about 2 kB, and the cap keeps
#: a device file (``/dev/zero``) or a mistaken big file from filling the memory.
MAX_LAYOUT_FILE_BYTES = 1_000_000

#: Most digits of an integer in a layout file: more cannot be a float without overflow or
#: rounding, and Python refuses to convert more than 4300 at all.
MAX_INTEGER_DIGITS = 18


def _is_number(value: Any) -> bool:
    """A finite JSON number (bool is an int to Python, not a number to a layout)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def layout_from_mapping(data: Any, source: str) -> SensorArray:
    """A SensorArray from a layout file's JSON object (see the module docstring)."""
    if not isinstance(data, dict):
        raise UsageError(f"layout {source}: expected a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(LAYOUT_FILE_KEYS))
    if unknown:
        raise UsageError(
            f"layout {source}: unknown key {unknown[0]!r}; allowed: {', '.join(LAYOUT_FILE_KEYS)}"
        )
    labels = data.get("labels")
    if not isinstance(labels, list) or not all(isinstance(x, str) for x in labels):
        raise UsageError(f"layout {source}: 'labels' must be a list of strings")
    has_vectors, has_angles = "vectors" in data, "angles" in data
    if has_vectors == has_angles:
        raise UsageError(f"layout {source}: give exactly one of 'vectors' or 'angles'")
    key = "vectors" if has_vectors else "angles"
    width = 3 if has_vectors else 2
    rows = data[key]
    if not isinstance(rows, list) or len(rows) != len(labels):
        count = len(rows) if isinstance(rows, list) else type(rows).__name__
        raise UsageError(
            f"layout {source}: {key!r} must be a list of {len(labels)} rows (one per label), "
            f"got {count}"
        )
    for label, row in zip(labels, rows, strict=True):
        if not isinstance(row, list) or len(row) != width or not all(_is_number(v) for v in row):
            raise UsageError(
                f"layout {source}: sensor {label!r}: {key} row {row!r} must be {width} "
                "numbers, each finite"
            )
    scale = data.get("scale_factors")
    if scale is not None and (not isinstance(scale, list) or not all(_is_number(v) for v in scale)):
        raise UsageError(f"layout {source}: 'scale_factors' must be a list of numbers, each finite")
    name = data.get("name", os.path.splitext(os.path.basename(source))[0])
    if not isinstance(name, str) or not name:
        raise UsageError(f"layout {source}: 'name' must be a non-empty string")
    try:
        if has_vectors:
            return SensorArray.from_vectors(labels, rows, scale, name=name)
        return SensorArray.from_angles(labels, rows, scale, name=name)
    except GeometryError as error:
        raise UsageError(f"layout {source}: {error}") from error


class _JsonNumberError(ValueError):
    """A number in a layout file that no layout can hold (raised by the parser's hooks)."""


def _parse_int(digits: str) -> int:
    count = len(digits.lstrip("-"))
    if count > MAX_INTEGER_DIGITS:
        raise _JsonNumberError(f"an integer of {count} digits; at most {MAX_INTEGER_DIGITS} digits")
    return int(digits)


def _refuse_constant(name: str) -> float:
    # Python's json reads NaN and Infinity, which JSON itself does not have
    raise _JsonNumberError(f"{name} is not a JSON number")


def parse_layout_text(text: str, source: str) -> Any:
    """The JSON value of a layout file's text; any problem is a one-line UsageError."""
    try:
        return json.loads(text, parse_int=_parse_int, parse_constant=_refuse_constant)
    except json.JSONDecodeError as error:
        raise UsageError(
            f"layout {source}: not valid JSON: {error.msg} "
            f"at line {error.lineno} column {error.colno}"
        ) from error
    except _JsonNumberError as error:
        raise UsageError(f"layout {source}: {error}") from error
    except RecursionError:
        # a layout nests three levels deep; the parser's stack ends near a thousand
        raise UsageError(f"layout {source}: arrays or objects nested too deeply") from None


def read_layout_file(path: str) -> str:
    """The text of a layout file, at most MAX_LAYOUT_FILE_BYTES of UTF-8."""
    try:
        with open(path, "rb") as handle:
            # one byte more than allowed tells a file at the cap from a larger one
            content = handle.read(MAX_LAYOUT_FILE_BYTES + 1)
    except OSError as error:
        reason = error.strerror or str(error)
        raise UsageError(f"layout {path}: cannot read the file: {reason}") from error
    if len(content) > MAX_LAYOUT_FILE_BYTES:
        raise UsageError(
            f"layout {path}: larger than {MAX_LAYOUT_FILE_BYTES} bytes, the limit of a layout file"
        )
    try:
        return content.decode("utf-8")
    except UnicodeDecodeError as error:
        raise UsageError(
            f"layout {path}: cannot read the file: not UTF-8 text (byte {error.start})"
        ) from error


def load_layout(spec: str) -> SensorArray:
    """A preset by name, or a layout from a JSON file."""
    if spec in PRESET_NAMES:
        return SensorArray.preset(spec)
    if not (os.path.exists(spec) or spec.endswith(".json")):
        raise UsageError(
            f"layout {spec!r}: neither a preset ({', '.join(PRESET_NAMES)}) nor a layout file"
        )
    return layout_from_mapping(parse_layout_text(read_layout_file(spec), spec), spec)
