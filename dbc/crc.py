"""The CRC of the gateway's protected frames: CRC-8H2F over the data ID and payload bytes 1..7.

CRC-8H2F (polynomial 0x2F, initial value 0xFF, final XOR 0xFF, not reflected; the AUTOSAR
``Crc_CalculateCRC8H2F``) over the frame ID as two bytes, low byte first (the "data ID": a
frame of one message can never pass for another), then payload bytes 1 to 7. `dbc.codec`
fills it in when encoding and `dbc.e2e` checks it on reception; both import it from here.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "CRC8H2F_CHECK",
    "FrameCrc",
    "crc8",
    "crc8h2f",
    "data_id",
    "frame_crc",
]

#: CRC-8H2F of the ASCII bytes "123456789" (the catalogue's check value).
CRC8H2F_CHECK = 0xDF

_H2F_POLY, _H2F_INIT, _H2F_XOROUT = 0x2F, 0xFF, 0xFF


def _table(poly: int) -> tuple[int, ...]:
    """The byte-wise lookup table of a non-reflected CRC-8 with this polynomial."""
    rows = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        rows.append(crc)
    return tuple(rows)


_H2F_TABLE = _table(_H2F_POLY)


def crc8(data: Iterable[int], poly: int, init: int, xorout: int) -> int:
    """A non-reflected CRC-8, bit by bit (the reference `crc8h2f` is checked against).

    Parameters
    ----------
    data : iterable of int
        The bytes.
    poly, init, xorout : int
        The generator polynomial without its x^8 term, the initial register and the final XOR
        (0x1D, 0xFF, 0xFF is CRC-8/SAE-J1850; 0x2F, 0xFF, 0xFF is CRC-8H2F).
    """
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xorout


def crc8h2f(data: bytes | bytearray | memoryview) -> int:
    """CRC-8H2F (AUTOSAR): polynomial 0x2F, initial value 0xFF, final XOR 0xFF, by table."""
    crc = _H2F_INIT
    for byte in bytes(data):
        crc = _H2F_TABLE[crc ^ byte]
    return crc ^ _H2F_XOROUT


def data_id(frame_id: int, is_extended: bool = False) -> bytes:
    """The data ID the CRC covers first: the frame ID, low byte first (2 bytes, 4 extended)."""
    return int(frame_id).to_bytes(4 if is_extended else 2, "little")


def frame_crc(frame_id: int, payload: bytes | bytearray, is_extended: bool = False) -> int:
    """The CRC byte a protected frame carries in byte 0: over the data ID and bytes 1..7."""
    return crc8h2f(data_id(frame_id, is_extended) + bytes(payload[1:]))


class FrameCrc:
    """`frame_crc` of one frame ID, its data ID's part of the register computed once.

    ``FrameCrc(frame_id)(payload) == frame_crc(frame_id, payload)`` for every payload; the
    publisher calls it on every frame it sends.
    """

    __slots__ = ("_state",)

    def __init__(self, frame_id: int, is_extended: bool = False) -> None:
        crc = _H2F_INIT
        for byte in data_id(frame_id, is_extended):
            crc = _H2F_TABLE[crc ^ byte]
        self._state = crc

    def __call__(self, payload: bytes | bytearray) -> int:
        """The CRC byte over the data ID and bytes 1..7 of ``payload``."""
        crc = self._state
        table = _H2F_TABLE
        for byte in payload[1:]:
            crc = table[crc ^ byte]
        return crc ^ _H2F_XOROUT
