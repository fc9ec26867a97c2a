"""The accelerometer's CANopen device profile: indices, COB-IDs and the TPDO1 layout.

The single source of truth is ``accelerometer.eds`` next to this module; this module names the
objects the drivers use and reads the few things canopen's EDS parser leaves out (the
LowLimit/HighLimit of REAL32 objects). ``docs/object-dictionary.md`` gives the reason for every
index.

TPDO1 (DLC 6, little-endian, sent on every SYNC while OPERATIONAL)::

    byte 0..3  raw output      REAL32   0x2000
    byte 4     status          UNSIGNED8 0x2001  (STATUS_* bits below)
    byte 5     SYNC echo       UNSIGNED8 0x2002  (counter byte of the SYNC answered, 0 if none)
"""

from __future__ import annotations

import configparser
import math
import numbers
import struct
from functools import cache
from pathlib import Path
from typing import Any

import canopen

from drivers.errors import DriverConfigError

__all__ = [
    "DEFAULT_NODE_IDS",
    "EDS_PATH",
    "N_CHANNELS",
    "TPDO1",
    "check_node_ids",
    "client_object_dictionary",
    "object_dictionary",
    "real_limits",
]

#: The EDS shipped with the package.
EDS_PATH: Path = Path(__file__).with_name("accelerometer.eds")

N_CHANNELS = 9
DEFAULT_NODE_IDS: tuple[int, ...] = tuple(range(1, N_CHANNELS + 1))

# COB-IDs (CiA 301 pre-defined connection set).
NMT_COB_ID = 0x000
SYNC_COB_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
SDO_TX_BASE = 0x580  # server -> client (node's answers)
SDO_RX_BASE = 0x600  # client -> server (our requests)
HEARTBEAT_BASE = 0x700

# Communication-profile objects.
IDX_DEVICE_TYPE = 0x1000
IDX_ERROR_REGISTER = 0x1001
IDX_STORE = 0x1010
IDX_RESTORE = 0x1011
IDX_HEARTBEAT_TIME = 0x1017
IDX_IDENTITY = 0x1018
SUB_VENDOR_ID = 1
SUB_PRODUCT_CODE = 2
SUB_REVISION = 3
SUB_SERIAL_NUMBER = 4
IDX_TPDO1_COMM = 0x1800
IDX_TPDO1_MAP = 0x1A00

# Manufacturer objects.
IDX_RAW_OUTPUT = 0x2000
IDX_STATUS = 0x2001
IDX_SYNC_ECHO = 0x2002
IDX_SCALE_FACTOR = 0x2100
IDX_BIAS = 0x2101

#: ASCII "save" read as a little-endian UNSIGNED32 (CiA 301, object 0x1010).
SAVE_SIGNATURE = 0x65766173
#: ASCII "load" read as a little-endian UNSIGNED32 (CiA 301, object 0x1011).
LOAD_SIGNATURE = 0x64616F6C

# NMT states as sent in the heartbeat.
NMT_BOOTUP = 0x00
NMT_STOPPED = 0x04
NMT_OPERATIONAL = 0x05
NMT_PRE_OPERATIONAL = 0x7F
# NMT command specifiers.
NMT_CMD_START = 0x01
NMT_CMD_STOP = 0x02
NMT_CMD_PRE_OPERATIONAL = 0x80
NMT_CMD_RESET_NODE = 0x81
NMT_CMD_RESET_COMMUNICATION = 0x82

#: Status bit: the device knows its reading is invalid (ADC or self-test failure).
STATUS_FAULT = 0x01
#: Status bit: the input exceeded the measuring range (value clipped, still delivered).
STATUS_OVERRANGE = 0x02

#: TPDO1 payload: raw REAL32, status UNSIGNED8, SYNC counter echo UNSIGNED8.
TPDO1 = struct.Struct("<fBB")
#: Mapping entries (index << 16 | sub << 8 | bits) that TPDO1 must carry, in order.
TPDO1_MAPPING: tuple[int, ...] = (0x20000020, 0x20010008, 0x20020008)
#: Transmission type 1: synchronous, on every SYNC.
TPDO1_TRANSMISSION_TYPE = 1


def check_node_ids(
    node_ids: tuple[int, ...] | list[int], field: str = "node_ids"
) -> tuple[int, ...]:
    """Validate a list of CANopen node IDs (1..127, distinct, at least one)."""
    ids = tuple(node_ids)
    if not ids:
        raise DriverConfigError(f"{field}: expected at least one node ID, got none")
    for node_id in ids:
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
            raise DriverConfigError(f"{field}: node ID {node_id!r} outside 1..127")
    if len(set(ids)) != len(ids):
        raise DriverConfigError(f"{field}: duplicate node IDs in {list(ids)}")
    return ids


def object_dictionary(node_id: int, eds: Path | str | None = None) -> Any:
    """The object dictionary of one node, parsed from the EDS with ``$NODEID`` substituted.

    Returns a ``canopen.ObjectDictionary``.
    """
    check_node_ids([node_id], "node_id")
    return canopen.import_od(str(eds or EDS_PATH), node_id)


@cache
def _client_dictionary(path: str) -> Any:
    return canopen.import_od(path, None)


def client_object_dictionary(eds: Path | str | None = None) -> Any:
    """The EDS parsed once, without a node ID: what an SDO client needs (types and sizes).

    Shared by every client of every node; do not modify it.
    """
    return _client_dictionary(str(eds or EDS_PATH))


@cache
def _limits(path: str) -> dict[int, tuple[float, float]]:
    parser = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    with open(path, encoding="ascii") as handle:
        parser.read_file(handle)
    limits: dict[int, tuple[float, float]] = {}
    for section in parser.sections():
        if len(section) != 4:
            continue
        try:
            index = int(section, 16)
        except ValueError:
            continue
        if int(parser.get(section, "DataType", fallback="0"), 0) != 0x0008:
            continue
        low = float(parser.get(section, "LowLimit", fallback="-inf"))
        high = float(parser.get(section, "HighLimit", fallback="inf"))
        limits[index] = (low, high)
    return limits


def real_limits(index: int, eds: Path | str | None = None) -> tuple[float, float]:
    """(LowLimit, HighLimit) of a REAL32 object as the EDS declares them (+-inf if absent)."""
    table = _limits(str(eds or EDS_PATH))
    if index not in table:
        raise DriverConfigError(f"index: 0x{index:04X} is not a REAL32 object of the EDS")
    return table[index]


def check_real(field: str, value: object, index: int, eds: Path | str | None = None) -> float:
    """Validate a value for a REAL32 object and return it rounded to float32.

    Accepts any ``numbers.Real`` (``int``, ``float``, numpy scalars such as ``numpy.float32``
    or ``numpy.int64``, ``fractions.Fraction``) except ``bool``; rejects non-finite values and
    values outside the EDS limits, naming the field.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DriverConfigError(f"{field}: expected a real number, got {_short_repr(value)}")
    low, high = real_limits(index, eds)
    try:
        value = float(value)
    except OverflowError:  # an integer beyond any double
        raise DriverConfigError(
            f"{field}: value {_short_repr(value)} outside the device range [{low}, {high}]"
        ) from None
    if not math.isfinite(value):
        raise DriverConfigError(f"{field}: value {value!r} is not finite")
    try:
        single = float32(value)
    except OverflowError:
        raise DriverConfigError(
            f"{field}: value {value!r} outside the device range [{low}, {high}]"
        ) from None
    if not low <= single <= high:
        raise DriverConfigError(
            f"{field}: value {value!r} outside the device range [{low}, {high}]"
        )
    return single


_F32 = struct.Struct("<f")


def _short_repr(value: Any) -> str:
    """``repr(value)`` cut to 40 characters (a 400-digit integer makes no readable message)."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:37]}..."


def float32(value: float) -> float:
    """``value`` rounded to the nearest IEEE-754 single (what a REAL32 object can hold)."""
    return float(_F32.unpack(_F32.pack(value))[0])
