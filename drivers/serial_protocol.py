"""The serial acquisition board's binary protocol: frame layout, CRC and a resynchronising decoder.

Frame (45 bytes; multi-byte fields little-endian except the CRC)::

    offset  size  field
    0       2     sync word 0xA5 0x5A
    2       1     length of the payload that follows: 40
    3       2     sequence number, UNSIGNED16, +1 per frame, wraps 65535 -> 0
    5       2     status, UNSIGNED16: bit i set = channel i valid (i = 0..8); bits 9..15 zero
    7       36    nine IEEE-754 float32 raw outputs, channel 0 first
    43      2     CRC-16/CCITT-FALSE of bytes 2..42 (length through last channel), big-endian

CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection, no final XOR;
the check value of ASCII "123456789" is 0x29B1. ``docs/serial-protocol.md`` explains the
choices and the decoder's counting rules.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.errors import DriverConfigError

__all__ = [
    "FRAME_SIZE",
    "N_CHANNELS",
    "PAYLOAD_LENGTH",
    "SYNC_WORD",
    "BoardFrame",
    "DecoderCounters",
    "FrameDecoder",
    "crc16_ccitt_false",
    "encode_frame",
]

SYNC_WORD = b"\xa5\x5a"
N_CHANNELS = 9
PAYLOAD_LENGTH = 2 + 2 + 4 * N_CHANNELS  # 40
FRAME_SIZE = len(SYNC_WORD) + 1 + PAYLOAD_LENGTH + 2  # 45
_BODY = struct.Struct(f"<BHH{N_CHANNELS}f")  # length, seq, status, channels (bytes 2..42)
_CRC = struct.Struct(">H")
_CRC_START = len(SYNC_WORD)
_CRC_END = _CRC_START + _BODY.size  # 43
_VALID_MASK = (1 << N_CHANNELS) - 1
_SYNC0 = SYNC_WORD[0]


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF, MSB first, no final XOR).

    ``binascii.crc_hqx`` is exactly this CRC when started from 0xFFFF.
    """
    return binascii.crc_hqx(data, crc)


@dataclass(frozen=True, slots=True)
class BoardFrame:
    """One decoded frame.

    Attributes
    ----------
    seq : int
        Sequence number 0..65535.
    raw : tuple of float, shape (9,)
        The float32 channel values as sent (NaN included when the board sent it).
    valid : tuple of bool, shape (9,)
        The board's per-channel status bits.
    """

    seq: int
    raw: tuple[float, ...]
    valid: tuple[bool, ...]


def encode_frame(
    seq: int, raw: Sequence[float], valid: Sequence[bool] | int | None = None
) -> bytes:
    """Build one frame.

    Parameters
    ----------
    seq : int
        Sequence number 0..65535.
    raw : sequence of float, shape (9,)
        Channel values (any float; rounded to float32).
    valid : sequence of bool, shape (9,), or int bit mask, optional
        Channel status bits; all valid when omitted.
    """
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= 0xFFFF:
        raise DriverConfigError(f"seq: value {seq!r} outside 0..65535")
    if len(raw) != N_CHANNELS:
        raise DriverConfigError(f"raw: expected {N_CHANNELS} values, got {len(raw)}")
    if valid is None:
        mask = _VALID_MASK
    elif isinstance(valid, int) and not isinstance(valid, bool):
        if not 0 <= valid <= _VALID_MASK:
            raise DriverConfigError(f"valid: mask 0x{valid:X} outside 0..0x{_VALID_MASK:X}")
        mask = valid
    else:
        flags = list(valid)  # type: ignore[arg-type]
        if len(flags) != N_CHANNELS:
            raise DriverConfigError(f"valid: expected {N_CHANNELS} flags, got {len(flags)}")
        mask = sum(1 << i for i, flag in enumerate(flags) if flag)
    try:
        body = _BODY.pack(PAYLOAD_LENGTH, seq, mask, *raw)
    except (struct.error, OverflowError) as error:
        raise DriverConfigError(f"raw: values {list(raw)!r} do not fit float32: {error}") from None
    return SYNC_WORD + body + _CRC.pack(crc16_ccitt_false(body))


@dataclass(frozen=True, slots=True)
class DecoderCounters:
    """What the decoder has seen so far.

    Attributes
    ----------
    frames : int
        Frames with a good CRC delivered.
    crc_errors : int
        Candidates (sync word and length right) whose CRC did not match.
    length_errors : int
        Sync words followed by a length other than 40.
    reserved_errors : int
        CRC-valid frames with reserved status bits set (a protocol mismatch): rejected.
    nonfinite : int
        Channels flagged valid that carried NaN or infinity (delivered as invalid).
    sequence_gaps : int
        Times a frame's sequence number was not the previous one + 1 (mod 65536).
    frames_lost : int
        Sum over gaps of the sequence numbers skipped, ``(seq - last - 1) mod 65536``.
    duplicates : int
        Frames identical, byte for byte, to the frame delivered just before (the same frame
        sent twice): dropped, and neither a gap nor a loss.
    bytes_in : int
        Bytes fed to the decoder.
    bytes_discarded : int
        Bytes that were not part of a delivered frame and are no longer buffered (dropped
        duplicates included).
    """

    frames: int
    crc_errors: int
    length_errors: int
    reserved_errors: int
    nonfinite: int
    sequence_gaps: int
    frames_lost: int
    duplicates: int
    bytes_in: int
    bytes_discarded: int


class FrameDecoder:
    """Turns an arbitrary byte stream into frames, resynchronising after anything bad.

    Every candidate is checked on its own: a bad length or CRC discards only the first byte
    of its sync word, so a good frame that starts inside a bad candidate is still found. The
    buffer never holds more than one frame's worth of bytes between calls.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._last_seq: int | None = None
        self._frames = 0
        self._crc_errors = 0
        self._length_errors = 0
        self._reserved_errors = 0
        self._nonfinite = 0
        self._gaps = 0
        self._lost = 0
        self._duplicates = 0
        self._last_frame = b""  # the last delivered frame's bytes, to recognise a repeat
        self._bytes_in = 0

    def counters(self) -> DecoderCounters:
        """A snapshot of the counters."""
        discarded = self._bytes_in - FRAME_SIZE * self._frames - len(self._buf)
        return DecoderCounters(
            frames=self._frames,
            crc_errors=self._crc_errors,
            length_errors=self._length_errors,
            reserved_errors=self._reserved_errors,
            nonfinite=self._nonfinite,
            sequence_gaps=self._gaps,
            frames_lost=self._lost,
            duplicates=self._duplicates,
            bytes_in=self._bytes_in,
            bytes_discarded=discarded,
        )

    @property
    def buffered(self) -> int:
        """Bytes held back waiting for the rest of a possible frame."""
        return len(self._buf)

    def reset_sequence(self) -> None:
        """Forget the last sequence number (the next frame starts a new count)."""
        self._last_seq = None
        self._last_frame = b""

    def feed(self, data: bytes | bytearray | memoryview) -> list[BoardFrame]:
        """Consume ``data``; return the frames completed by it, in stream order."""
        self._bytes_in += len(data)
        buf = self._buf
        buf += data
        out: list[BoardFrame] = []
        pos = 0
        end = len(buf)
        while True:
            i = buf.find(SYNC_WORD, pos)
            if i < 0:
                # Keep a trailing first sync byte: the second may come with the next read.
                pos = end - 1 if end > pos and buf[end - 1] == _SYNC0 else end
                break
            if end - i < 3:
                pos = i
                break
            if buf[i + 2] != PAYLOAD_LENGTH:
                self._length_errors += 1
                pos = i + 1
                continue
            if end - i < FRAME_SIZE:
                pos = i
                break
            body_start = i + _CRC_START
            body_end = i + _CRC_END
            expected = (buf[body_end] << 8) | buf[body_end + 1]
            if crc16_ccitt_false(memoryview(buf)[body_start:body_end]) != expected:
                self._crc_errors += 1
                pos = i + 1
                continue
            fields = _BODY.unpack_from(buf, body_start)
            seq: int = fields[1]
            mask: int = fields[2]
            if mask & ~_VALID_MASK:
                self._reserved_errors += 1
                pos = i + 1
                continue
            if seq == self._last_seq and buf[i : i + FRAME_SIZE] == self._last_frame:
                # The same frame again (a repeating link or a board re-sending): a sequence
                # number that has not moved is not a wrap of 65535 lost frames.
                self._duplicates += 1
                pos = i + FRAME_SIZE
                continue
            self._last_frame = bytes(buf[i : i + FRAME_SIZE])
            raw = tuple(fields[3:])
            valid = []
            for k in range(N_CHANNELS):
                ok = bool(mask >> k & 1)
                if ok and not math.isfinite(raw[k]):
                    self._nonfinite += 1
                    ok = False
                valid.append(ok)
            self._sequence(seq)
            self._frames += 1
            out.append(BoardFrame(seq, raw, tuple(valid)))
            pos = i + FRAME_SIZE
        del buf[:pos]
        return out

    def _sequence(self, seq: int) -> None:
        last = self._last_seq
        if last is not None:
            skipped = (seq - last - 1) & 0xFFFF
            if skipped:
                self._gaps += 1
                self._lost += skipped
        self._last_seq = seq
