"""A thin codec over cantools for the gateway's own CAN messages (``accelgw.dbc``).

The DBC file is the single source of truth: frame IDs, layouts, limits and the value tables
that map health names to codes are read from it, never written a second time in Python.

```python
from dbc import Codec

codec = Codec()                                  # the packaged dbc/accelgw.dbc
data = codec.encode("Health", {...})             # strict: every signal but CRC, within limits
codec.decode(codec.frame_id("Health"), data)     # {"CRC": 215, "Counter": 3, "Status0": "OK", ...}
codec.status_codes                               # {"OK": 0, "SUSPECT": 1, ...} from VAL_
```

Decoding is as strict as encoding: a value outside its signal's limits that is not a code of
its value table, or a float that is not finite where the signal has limits, raises
`DecodeValueError` (``strict=False`` skips the checks). Messages with a ``CRC`` signal are
E2E-protected (`dbc.e2e`): `Codec.encode` computes the CRC, the caller gives the ``Counter``.

The gateway shares the bus with CANopen nodes, so a database whose standard frame IDs fall in
the CANopen pre-defined connection set (node IDs 1..127) or in a CiA 301 restricted range is
refused at load time (`canopen_conflict`).
"""

from __future__ import annotations

import logging
import math
import os
import struct
from collections.abc import Callable, Mapping, Sequence
from importlib import resources
from typing import Any

import cantools
from cantools.database.conversion import LinearConversion
from cantools.database.errors import Error as CantoolsError

from dbc.crc import FrameCrc, frame_crc
from dbc.errors import (
    DatabaseError,
    DbcError,
    DecodeError,
    DecodeValueError,
    EncodeError,
    UnknownMessageError,
)

__all__ = [
    "CLASSIC_CAN_MAX_LENGTH",
    "COUNTER_SIGNAL",
    "CRC_SIGNAL",
    "DEFAULT_DBC",
    "DIAGNOSIS",
    "FORCE",
    "FORCE_AXES",
    "HEALTH",
    "SCALE_EVENT",
    "SCALE_OLD",
    "Codec",
    "SignalValue",
    "canopen_conflict",
]

logger = logging.getLogger(__name__)

#: File name of the packaged database (package data of ``dbc``).
DEFAULT_DBC = "accelgw.dbc"

#: Message names the gateway publishes (their IDs and layouts live in the DBC only).
#: The specific force needs one frame per axis (24-bit force and delta-velocity each);
#: ``FORCE`` is the prefix of their names, ``FORCE_AXES`` the names themselves.
FORCE = "SpecificForce"
FORCE_AXES = ("SpecificForceX", "SpecificForceY", "SpecificForceZ")
HEALTH = "Health"
DIAGNOSIS = "Diagnosis"
SCALE_EVENT = "ScaleFactorEvent"
SCALE_OLD = "ScaleFactorOld"

#: The E2E signals (`dbc.e2e`): the CRC in byte 0, the alive counter in the low nibble of byte 1.
CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "Counter"

#: Longest payload of a classic CAN frame; the bus carries classic CANopen nodes.
CLASSIC_CAN_MAX_LENGTH = 8

#: Largest finite float32 (an IEEE single signal cannot carry a larger finite value).
_FLOAT32_MAX = 3.4028234663852886e38
_FLOAT_MAX = 1.7976931348623157e308

#: A decoded or to-be-encoded signal value: a number or a value-table name.
SignalValue = int | float | str

# CANopen pre-defined connection set (CiA 301): (base, name); the object of node n uses the
# COB-ID base + n for n = 1..127.
_PER_NODE: tuple[tuple[int, str], ...] = (
    (0x080, "EMCY"),
    (0x180, "TPDO1"),
    (0x200, "RPDO1"),
    (0x280, "TPDO2"),
    (0x300, "RPDO2"),
    (0x380, "TPDO3"),
    (0x400, "RPDO3"),
    (0x480, "TPDO4"),
    (0x500, "RPDO4"),
    (0x580, "SDO server to client"),
    (0x600, "SDO client to server"),
    (0x700, "NMT error control (heartbeat, boot-up)"),
)
# Single COB-IDs and the ranges CiA 301 restricts (not to be used by any configurable object).
_FIXED: tuple[tuple[int, int, str], ...] = (
    (0x000, 0x000, "NMT"),
    (0x001, 0x07F, "CiA 301 restricted range 0x001-0x07F"),
    (0x080, 0x080, "SYNC"),
    (0x100, 0x100, "TIME"),
    (0x101, 0x180, "CiA 301 restricted range 0x101-0x180"),
    (0x6E0, 0x6FF, "CiA 301 restricted range 0x6E0-0x6FF"),
    (0x780, 0x7FF, "CiA 301 restricted range 0x780-0x7FF (LSS 0x7E4/0x7E5)"),
)


def canopen_conflict(frame_id: int, is_extended: bool = False) -> str | None:
    """The CANopen use of a standard frame ID, or None when it is free.

    Parameters
    ----------
    frame_id : int
        The CAN identifier.
    is_extended : bool
        True for a 29-bit identifier: CANopen uses 11-bit identifiers only, so an extended
        frame never collides with it.

    Returns
    -------
    str or None
        For example ``"TPDO1 of node 5 (0x185)"`` or ``"SYNC (0x080)"``.
    """
    if is_extended:
        return None
    for low, high, name in _FIXED:
        if low <= frame_id <= high:
            return f"{name} (0x{frame_id:03X})"
    for base, name in _PER_NODE:
        node = frame_id - base
        if 1 <= node <= 127:
            return f"{name} of node {node} (0x{frame_id:03X})"
    return None


def _default_text() -> str:
    return resources.files("dbc").joinpath(DEFAULT_DBC).read_text(encoding="utf-8")


class _SignalSpec:
    """What `Codec.encode` checks for one signal, taken from the DBC once."""

    def __init__(self, message: str, sig: Any) -> None:
        self.name: str = sig.name
        self.message = message
        self.where = f"{message}.{sig.name}"
        self.table: dict[str, int] = {str(v): int(k) for k, v in (sig.choices or {}).items()}
        self.is_float = bool(sig.is_float)
        self.float32 = self.is_float and sig.length == 32
        self.minimum: float | None = None if sig.minimum is None else float(sig.minimum)
        self.maximum: float | None = None if sig.maximum is None else float(sig.maximum)
        self.shown = (sig.minimum, sig.maximum)  # the limits as the DBC writes them
        scale, offset = sig.conversion.scale, sig.conversion.offset
        # cantools' own tolerance on the limits
        self.slack = abs(float(scale)) * 1e-6
        # a signal counting in whole steps of 1 carries integers only: 6.5 is not a sensor
        self.integral = not self.is_float and float(scale) == 1.0 and float(offset) % 1.0 == 0.0
        self.codes: dict[int, str] = {int(k): str(v) for k, v in (sig.choices or {}).items()}
        self.scale, self.offset = float(scale), float(offset)
        # where the raw value goes in the payload (`bits`): little-endian fields only
        self.conversion = sig.conversion
        self.start = int(sig.start)
        self.packable = sig.byte_order == "little_endian" and (
            not self.is_float or sig.length in (32, 64)
        )
        self.float_format = ("<f" if sig.length == 32 else "<d") if self.is_float else ""
        length = int(sig.length)
        self.mask = (1 << length) - 1
        self.raw_range: tuple[int, int] = (
            (-(1 << (length - 1)), (1 << (length - 1)) - 1) if sig.is_signed else (0, self.mask)
        )

    def bits(self, value: int | float | str) -> int:
        """A checked value (`checked`) as its raw field, shifted to its place in the payload.

        The raw value is cantools' own (the signal's conversion), so the payload is the one
        cantools packs, bit for bit (``test_encode_is_bit_exact_with_cantools``).
        """
        if isinstance(value, str):
            raw: int | float = self.table[value]
        else:
            raw = self.conversion.numeric_scaled_to_raw(value)
        if self.float_format:
            return int.from_bytes(struct.pack(self.float_format, raw), "little") << self.start
        code = int(raw)
        low, high = self.raw_range
        if not low <= code <= high:
            raise EncodeError(
                f"{self.where}: {value!r} is raw {code}, which does not fit its field "
                f"({low} to {high})"
            )
        return (code & self.mask) << self.start

    def fast_limits(self) -> tuple[float, float]:
        """The limits a number may take on the short path: cantools' tolerance, never inf/NaN."""
        low = -math.inf if self.minimum is None else self.minimum - self.slack
        high = math.inf if self.maximum is None else self.maximum + self.slack
        bound = _FLOAT32_MAX if self.float32 else _FLOAT_MAX
        return max(low, -bound), min(high, bound)

    def _slow_field(self, value: SignalValue) -> int:
        return self.bits(self.checked(value))

    def check_decoded(self, frame: str, raw: int | float) -> None:
        """Refuse a decoded raw value that `checked` would refuse to encode.

        Raises
        ------
        DecodeValueError
            Not a value-table code and outside the limits, or not finite (bounded floats);
            the message names the frame, the signal, the value and the limit.
        """
        where = f"{frame}.{self.name}"
        low, high = self.shown
        if self.is_float:
            number = float(raw)
            bounded = self.minimum is not None or self.maximum is not None
            if bounded and not math.isfinite(number):
                raise DecodeValueError(
                    f"{where}: {number!r} is not finite (limits [{low}, {high}])"
                )
        else:
            code = int(raw)
            if code in self.codes:
                return
            number = code if self.integral else code * self.scale + self.offset
        if (self.minimum is not None and number < self.minimum - self.slack) or (
            self.maximum is not None and number > self.maximum + self.slack
        ):
            codes = f" and is not a code of its value table ({', '.join(self.table)})"
            raise DecodeValueError(
                f"{where}: {number!r} is outside its limits [{low}, {high}]"
                + (codes if self.table else "")
            )

    def checked(self, value: object) -> int | float | str:
        """One value, checked where cantools would fail obscurely or not at all."""
        # the publisher's common cases first, without the error paths below
        if type(value) is int:
            if not self.is_float and self._inside(value):
                return value
        elif type(value) is float and math.isfinite(value) and self._inside(value):
            if self.is_float:
                if not self.float32 or abs(value) <= _FLOAT32_MAX:
                    return value
            elif not self.integral or value.is_integer():
                return value
        return self._checked_slowly(value)

    def _inside(self, number: float) -> bool:
        """Within the limits, with cantools' tolerance."""
        return (self.minimum is None or number >= self.minimum - self.slack) and (
            self.maximum is None or number <= self.maximum + self.slack
        )

    def _checked_slowly(self, value: object) -> int | float | str:
        """`checked` for every other value: names, numpy scalars, and every refusal."""
        if isinstance(value, str):
            if value not in self.table:
                allowed = ", ".join(self.table) or "none: the signal has no value table"
                raise EncodeError(f"{self.where}: {value!r} is not in its value table ({allowed})")
            return value
        if isinstance(value, bool):
            return int(value)
        if not isinstance(value, int | float):
            try:
                value = float(value)  # type: ignore[arg-type]  # numpy scalars
            except (TypeError, ValueError):
                raise EncodeError(f"{self.where}: {value!r} is not a number") from None
        number = value
        low, high = self.shown
        if self.is_float:
            bounded = self.minimum is not None or self.maximum is not None
            if bounded and not math.isfinite(number):
                raise EncodeError(
                    f"{self.where}: {number!r} is not finite (limits [{low}, {high}])"
                )
            if self.float32 and math.isfinite(number) and abs(number) > _FLOAT32_MAX:
                raise EncodeError(
                    f"{self.where}: {number!r} exceeds the float32 range (+-{_FLOAT32_MAX:.7g})"
                )
        elif not math.isfinite(number):
            names = f" (use one of its names: {', '.join(self.table)})" if self.table else ""
            raise EncodeError(f"{self.where}: {number!r} is not finite{names}")
        elif self.integral and not float(number).is_integer():
            raise EncodeError(
                f"{self.where}: {number!r} is not an integer (the signal counts in steps of 1)"
            )
        # cantools skips its range check when the rounded raw value is a value-table code, so
        # that -524.288 would become INVALID; a number must be within the limits, always.
        if self.minimum is not None and number < self.minimum - self.slack:
            raise EncodeError(
                f'Expected signal "{self.name}" value greater than or equal to {low} '
                f'in message "{self.message}", but got {number}.'
            )
        if self.maximum is not None and number > self.maximum + self.slack:
            raise EncodeError(
                f'Expected signal "{self.name}" value smaller than or equal to {high} '
                f'in message "{self.message}", but got {number}.'
            )
        return float(number) if self.is_float else number


def _linear_terms(conversion: Any) -> tuple[float, float] | None:
    """``(offset, scale)`` when cantools turns a number into its raw value as
    ``round((value - offset) / scale)`` (a scaled integer signal), else None.

    A signal with a value table keeps its number conversion inside (cantools binds it as the
    table conversion's ``numeric_scaled_to_raw``), so both kinds are recognised by the method's
    owner. The packer writes that expression out with the same constants, so the raw value is
    cantools' own to the bit and one call per signal is saved.
    """
    owner = getattr(conversion.numeric_scaled_to_raw, "__self__", None)
    if type(owner) is LinearConversion and not owner.is_float:
        return owner.offset, owner.scale
    return None


def _packing_source(specs: Sequence[_SignalSpec], length: int, protected: bool) -> str:
    """The text of one message's packing function (see `Packer`).

    Each signal gets a short path for the values the publisher gives (an int of an integer
    signal, a float within the limits, a name of the value table) with its constants written
    in, and falls back to ``SLOW[i]`` (`_SignalSpec.bits` of `_SignalSpec.checked`) for
    every other value, which gives the same bits or the same refusal.
    """
    n = len(specs)
    names = ", ".join(f"v{i}" for i in range(n))
    lines = [
        "def pack(values):",
        f"    if len(values) != {n}:",
        "        raise COUNT(values)",
        f"    {names}, = values" if n else "    pass",
        "    w = 0",
    ]
    for i, sp in enumerate(specs):
        v = f"v{i}"
        low, high = sp.fast_limits()
        start, mask = sp.start, sp.mask
        raw_low, raw_high = sp.raw_range
        name_path = [
            f"    elif {v}.__class__ is str:",
            f"        b = TABLE[{i}].get({v})",
            f"        w |= b if b is not None else SLOW[{i}]({v})",
        ]
        if sp.float_format:
            lines += [
                f"    if {v}.__class__ is float and {low!r} <= {v} <= {high!r}:",
                f"        w |= int.from_bytes(PACK[{i}](TO_RAW[{i}]({v})), 'little') << {start}",
            ]
        elif sp.integral:
            offset = int(sp.offset)
            lo, hi = max(low, raw_low + offset), min(high, raw_high + offset)
            lines += [
                f"    if {v}.__class__ is int and {lo!r} <= {v} <= {hi!r}:",
                f"        w |= (({v} - {offset}) & {mask}) << {start}",
                *(name_path if sp.table else []),
            ]
        else:
            terms = _linear_terms(sp.conversion)
            to_raw = (
                f"round(({v} - {terms[0]!r}) / {terms[1]!r})"
                if terms is not None
                else f"int(TO_RAW[{i}]({v}))"
            )
            lines += [
                f"    if {v}.__class__ is float and {low!r} <= {v} <= {high!r}:",
                f"        c = {to_raw}",
                f"        w |= (c & {mask}) << {start} if {raw_low} <= c <= {raw_high} "
                f"else SLOW[{i}]({v})",
                *(name_path if sp.table else []),
            ]
        lines += ["    else:", f"        w |= SLOW[{i}]({v})"]
    if protected:
        # byte 0 is the CRC's (no signal of the values is there): put it in front of the rest
        lines += [
            f"    payload = w.to_bytes({length}, 'little')",
            "    return bytes((CRC(payload),)) + payload[1:]",
        ]
    else:
        lines.append(f"    return w.to_bytes({length}, 'little')")
    return "\n".join(lines) + "\n"


class Packer:
    """One message's payload from its signals' values, in a fixed order (`Codec.packer`).

    ``packer(values)`` equals ``codec.encode(name, dict(zip(packer.signals, values)))``, byte
    for byte, refusals included, without building a dictionary per frame: the publisher packs
    every frame it sends this way. The packing function is written out once per message with
    each signal's bit position, mask and limits as constants (`_packing_source`), the way
    `collections.namedtuple` and `dataclasses` write theirs: a loop over per-signal closures
    costs about three times as much per frame.

    Attributes
    ----------
    name : str
        The message.
    signals : tuple of str
        The order of the values: the message's signals as the DBC lists them, without the CRC
        of an E2E-protected message (computed here).
    source : str
        The text of the packing function (for reading and debugging).
    """

    __slots__ = ("_pack", "name", "signals", "source")

    def __init__(self, message: Any, specs: Sequence[_SignalSpec], protected: bool) -> None:
        self.name: str = message.name
        self.signals: tuple[str, ...] = tuple(sp.name for sp in specs)
        self.source = _packing_source(specs, int(message.length), protected)
        namespace: dict[str, Any] = {
            "COUNT": self._count_error,
            "SLOW": tuple(sp._slow_field for sp in specs),
            "TABLE": tuple(
                {name: (code & sp.mask) << sp.start for name, code in sp.table.items()}
                for sp in specs
            ),
            "TO_RAW": tuple(sp.conversion.numeric_scaled_to_raw for sp in specs),
            "PACK": tuple(
                struct.Struct(sp.float_format).pack if sp.float_format else None for sp in specs
            ),
            "CRC": FrameCrc(message.frame_id, message.is_extended_frame) if protected else None,
        }
        exec(compile(self.source, f"<packer {self.name}>", "exec"), namespace)
        self._pack: Callable[[Sequence[SignalValue]], bytes] = namespace["pack"]

    def _count_error(self, values: Sequence[SignalValue]) -> EncodeError:
        return EncodeError(
            f"{self.name}: {len(values)} values, expected {len(self.signals)} "
            f"({', '.join(self.signals)})"
        )

    def __call__(self, values: Sequence[SignalValue]) -> bytes:
        """The payload of ``values`` (one per signal of `signals`, in that order)."""
        return self._pack(values)


class Codec:
    """The gateway's CAN database with strict encoding and checked decoding.

    Parameters
    ----------
    path : str or os.PathLike, optional
        A DBC file; default the packaged ``accelgw.dbc`` (read with `importlib.resources`).
    check_ids : bool
        Refuse a database whose standard frame IDs collide with CANopen (`canopen_conflict`).

    Attributes
    ----------
    database : cantools.database.can.Database
        The loaded database (``database.messages`` lists every message).
    source : str
        Where it was loaded from (the path, or ``"package dbc/accelgw.dbc"``).

    Raises
    ------
    DatabaseError
        The file cannot be read or parsed, a frame is longer than 8 bytes, or (with
        ``check_ids``) a frame ID collides with CANopen.
    """

    def __init__(self, path: str | os.PathLike[str] | None = None, *, check_ids: bool = True):
        database: Any
        try:
            if path is None:
                self.source = f"package dbc/{DEFAULT_DBC}"
                database = cantools.database.load_string(
                    _default_text(), database_format="dbc", strict=True, prune_choices=False
                )
            else:
                self.source = os.fspath(path)
                database = cantools.database.load_file(
                    self.source, database_format="dbc", strict=True, prune_choices=False
                )
        except (OSError, UnicodeError, CantoolsError, ValueError, KeyError) as error:
            raise DatabaseError(f"dbc: cannot load {self.source}: {error}") from error
        self.database: Any = database
        self._by_name: dict[str, Any] = {m.name: m for m in database.messages}
        self._by_id: dict[int, Any] = {m.frame_id: m for m in database.messages}
        self._specs: dict[str, tuple[Any, tuple[_SignalSpec, ...]]] = {}
        self._protected: set[str] = set()
        # per message: the checks of the signals a caller gives, and their names
        self._encoding: dict[str, tuple[tuple[_SignalSpec, ...], frozenset[str]]] = {}
        self._packed: set[str] = set()  # messages `encode` packs itself (`_SignalSpec.bits`)
        self._packers: dict[str, Packer] = {}
        for message in database.messages:
            if any(sig.name == CRC_SIGNAL for sig in message.signals):
                self._check_e2e_layout(message)
                self._protected.add(message.name)
            if message.length > CLASSIC_CAN_MAX_LENGTH:
                raise DatabaseError(
                    f"dbc: message {message.name!r} in {self.source} is {message.length} bytes "
                    f"long, more than classic CAN's {CLASSIC_CAN_MAX_LENGTH}"
                )
            if check_ids:
                use = canopen_conflict(message.frame_id, message.is_extended_frame)
                if use is not None:
                    raise DatabaseError(
                        f"dbc: message {message.name!r} in {self.source} has frame ID "
                        f"0x{message.frame_id:03X}, which CANopen uses: {use}"
                    )
        for message in database.messages:
            given = tuple(
                sp
                for sp in self._spec(message.name)[1]
                if not (message.name in self._protected and sp.name == CRC_SIGNAL)
            )
            self._encoding[message.name] = (given, frozenset(sp.name for sp in given))
            if not (message.is_multiplexed() or message.is_container) and all(
                sp.packable for sp in self._spec(message.name)[1]
            ):
                self._packed.add(message.name)
                self._packers[message.name] = Packer(
                    message, given, message.name in self._protected
                )
        logger.debug("loaded %d messages from %s", len(self._by_name), self.source)

    def _check_e2e_layout(self, message: Any) -> None:
        """A message with a CRC must have it in byte 0 and its counter in byte 1's low nibble."""
        where = {sig.name: sig for sig in message.signals}
        for name, start, length in ((CRC_SIGNAL, 0, 8), (COUNTER_SIGNAL, 8, 4)):
            sig = where.get(name)
            if (
                sig is None
                or (sig.start, sig.length) != (start, length)
                or sig.is_signed
                or sig.is_float
                or sig.byte_order != "little_endian"
                or float(sig.conversion.scale) != 1.0
                or float(sig.conversion.offset) != 0.0
            ):
                raise DatabaseError(
                    f"dbc: message {message.name!r} in {self.source} has a {CRC_SIGNAL} signal, "
                    f"so it needs {name} at bits {start}|{length}, unsigned, little-endian, "
                    "scale 1 (dbc.e2e)"
                )

    # -- look-ups ---------------------------------------------------------------------------

    def is_protected(self, name: str) -> bool:
        """True when the message carries the E2E ``CRC`` and ``Counter`` (`dbc.e2e`)."""
        self.message(name)
        return name in self._protected

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the messages, in the order of the file."""
        return tuple(self._by_name)

    def message(self, name: str) -> Any:
        """The cantools message of that name (raises `UnknownMessageError`)."""
        try:
            return self._by_name[name]
        except (KeyError, TypeError):
            raise UnknownMessageError(
                f"message: {name!r} is not in {self.source} (messages: {', '.join(self.names)})"
            ) from None

    def frame_id(self, name: str) -> int:
        """The frame ID of a message, from the DBC."""
        return int(self.message(name).frame_id)

    def is_extended(self, name: str) -> bool:
        """True when the message uses a 29-bit identifier."""
        return bool(self.message(name).is_extended_frame)

    def signal(self, message: str, signal: str) -> Any:
        """The cantools signal ``signal`` of ``message`` (raises `UnknownMessageError`)."""
        msg = self.message(message)
        for sig in msg.signals:
            if sig.name == signal:
                return sig
        raise UnknownMessageError(
            f"signal: {message} has no signal {signal!r} "
            f"(signals: {', '.join(s.name for s in msg.signals)})"
        )

    def signal_names(self, message: str) -> tuple[str, ...]:
        """Names of a message's signals, in order of their start bits."""
        return tuple(s.name for s in self.message(message).signals)

    def limits(self, message: str, signal: str) -> tuple[float, float]:
        """The physical limits ``[minimum, maximum]`` of a signal (infinite when unset)."""
        sig = self.signal(message, signal)
        low = -math.inf if sig.minimum is None else float(sig.minimum)
        high = math.inf if sig.maximum is None else float(sig.maximum)
        return low, high

    def choices(self, message: str, signal: str) -> dict[str, int]:
        """A signal's value table as name -> raw code (empty when it has none)."""
        table = self.signal(message, signal).choices or {}
        return {str(name): int(code) for code, name in table.items()}

    @property
    def status_codes(self) -> dict[str, int]:
        """Sensor status name -> code, from the value table of ``Health.Status0``."""
        return self.choices(HEALTH, "Status0")

    @property
    def mode_codes(self) -> dict[str, int]:
        """Module mode name -> code, from the value table of ``Health.Mode``."""
        return self.choices(HEALTH, "Mode")

    @property
    def reason_codes(self) -> dict[str, int]:
        """Scale-factor event reason name -> code, from ``ScaleFactorEvent.Reason``."""
        return self.choices(SCALE_EVENT, "Reason")

    # -- encoding and decoding --------------------------------------------------------------

    def encode(self, name: str, values: Mapping[str, SignalValue]) -> bytes:
        """Encode one message, strictly.

        Parameters
        ----------
        name : str
            Message name.
        values : mapping of str to int, float or str
            Every signal of the message: a physical value, or a name of its value table;
            except ``CRC`` in an E2E-protected message, which the codec computes
            (`dbc.crc.frame_crc`) and which must not be given. ``Counter`` is the sender's.

        Returns
        -------
        bytes
            The payload, ``message.length`` bytes.

        Raises
        ------
        EncodeError
            A signal missing or unknown, a name not in the signal's value table, a number that
            is not finite (integer signals), not an integer (signals in steps of 1) or outside
            the signal's limits.
        """
        message = self.message(name)
        specs, given = self._encoding[name]
        protected = name in self._protected
        if protected and CRC_SIGNAL in values:
            raise EncodeError(
                f"{name}: {CRC_SIGNAL} is computed by the codec (E2E), do not give it"
            )
        if values.keys() != given:
            expected = [sp.name for sp in specs]
            missing = [s for s in expected if s not in values]
            if missing:
                raise EncodeError(f"{name}: missing signal(s) {', '.join(missing)}")
            unknown = [s for s in values if s not in expected]
            raise EncodeError(
                f"{name}: no signal(s) {', '.join(map(repr, unknown))} "
                f"(signals: {', '.join(expected)})"
            )
        packer = self._packers.get(name)
        if packer is not None:
            # the payload assembled from each signal's place, precomputed from the DBC: the
            # same bytes as cantools' encode, at a fraction of its cost per frame
            return packer([values[sp.name] for sp in specs])
        data: dict[str, int | float | str] = {sp.name: sp.checked(values[sp.name]) for sp in specs}
        if protected:
            data[CRC_SIGNAL] = 0
        try:
            # Every check cantools' strict mode makes has been made above (all signals given,
            # none unknown, names in their tables, numbers within limits), and more; only
            # multiplexed messages, which this codec does not check itself, keep it.
            strict = bool(message.is_multiplexed() or message.is_container)
            payload = bytearray(message.encode(data, scaling=True, padding=False, strict=strict))
        except (CantoolsError, ValueError, KeyError, OverflowError) as error:
            text = str(error)  # cantools names the signal, the message, the value and the limit
            raise EncodeError(text if f'"{name}"' in text else f"{name}: {text}") from error
        if protected:
            payload[0] = frame_crc(message.frame_id, payload, message.is_extended_frame)
        return bytes(payload)

    def packer(self, name: str) -> Packer:
        """The `Packer` of a message: its payload from a sequence of values (no dictionary).

        Raises
        ------
        UnknownMessageError
            No such message.
        DbcError
            A message the codec leaves to cantools (multiplexed, big-endian or odd-sized
            float signals): use `encode`.
        """
        self.message(name)
        packer = self._packers.get(name)
        if packer is None:
            raise DbcError(f"{name}: not packed by the codec (use encode)")
        return packer

    def _spec(self, name: str) -> tuple[Any, tuple[_SignalSpec, ...]]:
        """The message and the encoding checks of its signals (built once per message)."""
        found = self._specs.get(name)
        if found is None:
            message = self.message(name)
            found = (message, tuple(_SignalSpec(name, sig) for sig in message.signals))
            self._specs[name] = found
        return found

    def decode(
        self, frame_id: int, data: bytes | bytearray, *, names: bool = True, strict: bool = True
    ) -> dict[str, SignalValue]:
        """Decode one frame.

        Parameters
        ----------
        frame_id : int
            The frame's CAN identifier.
        data : bytes
            Its payload; the length must be the message's.
        names : bool
            Give value-table entries as their names (as ``cantools decode`` shows them);
            False gives the physical number instead.
        strict : bool
            Check every value as `encode` would: a number within the signal's limits or a
            code of its value table, a finite float where the signal has limits. False skips
            the checks (to look at a frame that breaks them). The CRC and the counter are not
            checked here: that is `dbc.e2e.E2EChecker`'s job, which knows the previous frame.

        Returns
        -------
        dict of str to int, float or str
            Every signal of the message.

        Raises
        ------
        UnknownMessageError
            The ID is not in the database.
        DecodeError
            The payload has the wrong length.
        DecodeValueError
            (a `DecodeError`; strict only) A value `encode` would refuse; the message names
            the frame, the signal, the value and the limit.
        """
        message = self._by_id.get(frame_id) if isinstance(frame_id, int) else None
        if message is None:
            known = ", ".join(f"0x{i:03X}" for i in self._by_id)
            shown = f"0x{frame_id:03X}" if isinstance(frame_id, int) else repr(frame_id)
            raise UnknownMessageError(f"frame ID {shown} is not in {self.source} (IDs: {known})")
        payload = bytes(data)
        if len(payload) != message.length:
            raise DecodeError(
                f"{message.name} (0x{frame_id:03X}): {len(payload)} data bytes, "
                f"expected {message.length}"
            )
        try:
            if strict:
                raw = message.decode(payload, decode_choices=False, scaling=False)
                where = f"{message.name} (0x{frame_id:03X})"
                for spec in self._spec(message.name)[1]:
                    spec.check_decoded(where, raw[spec.name])
            decoded = message.decode(payload, decode_choices=names, scaling=True)
        except (CantoolsError, ValueError) as error:
            if isinstance(error, DecodeValueError):
                raise
            raise DecodeError(f"{message.name} (0x{frame_id:03X}): {error}") from error
        out: dict[str, SignalValue] = {}
        for key, value in decoded.items():
            out[str(key)] = value if isinstance(value, int | float) else str(value)
        return out
