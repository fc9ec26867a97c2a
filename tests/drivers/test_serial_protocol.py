"""The serial board protocol: CRC, frame layout, and the resynchronising decoder."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from drivers.errors import DriverConfigError
from drivers.serial_protocol import (
    FRAME_SIZE,
    SYNC_WORD,
    BoardFrame,
    FrameDecoder,
    crc16_ccitt_false,
    encode_frame,
)


def crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE straight from its definition, one bit at a time."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def test_crc_check_value() -> None:
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc_bitwise(b"123456789") == 0x29B1


def test_crc_matches_bitwise_definition() -> None:
    rng = np.random.default_rng(1)
    for size in (0, 1, 2, 7, 41, 300):
        for _ in range(20):
            data = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
            assert crc16_ccitt_false(data) == crc_bitwise(data)


def test_frame_layout_by_hand() -> None:
    values = [float(i) + 0.5 for i in range(9)]
    frame = encode_frame(0x1234, values, 0b101010101)
    assert len(frame) == FRAME_SIZE == 45
    assert frame[0:2] == b"\xa5\x5a"
    assert frame[2] == 40
    assert frame[3:5] == b"\x34\x12"
    assert frame[5:7] == bytes([0b01010101, 0b1])
    for i, value in enumerate(values):
        assert frame[7 + 4 * i : 11 + 4 * i] == struct.pack("<f", value)
    crc = crc_bitwise(frame[2:43])
    assert frame[43:45] == bytes([crc >> 8, crc & 0xFF])


def test_round_trip_bit_exact() -> None:
    rng = np.random.default_rng(2)
    decoder = FrameDecoder()
    for seq in range(50):
        bits = rng.integers(0, 2**32, 9, dtype=np.uint64).astype(np.uint32)
        values = list(struct.unpack("<9f", bits.astype("<u4").tobytes()))
        mask = int(rng.integers(0, 512))
        (frame,) = decoder.feed(encode_frame(seq, values, mask))
        assert frame.seq == seq
        for i in range(9):
            assert struct.pack("<f", frame.raw[i]) == struct.pack("<f", values[i]) or (
                math.isnan(frame.raw[i]) and math.isnan(values[i])
            )
            finite = math.isfinite(values[i])
            assert frame.valid[i] == (bool(mask >> i & 1) and finite)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"seq": -1, "raw": [0.0] * 9}, "seq: value -1 outside 0..65535"),
        ({"seq": 65536, "raw": [0.0] * 9}, "seq: value 65536"),
        ({"seq": 0, "raw": [0.0] * 8}, "raw: expected 9 values, got 8"),
        ({"seq": 0, "raw": [0.0] * 9, "valid": 512}, "valid: mask 0x200 outside"),
        ({"seq": 0, "raw": [0.0] * 9, "valid": [True] * 3}, "valid: expected 9 flags, got 3"),
        ({"seq": 0, "raw": [1e39] + [0.0] * 8}, "raw: values"),
    ],
)
def test_encode_rejects_bad_input(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(DriverConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        encode_frame(**kwargs)  # type: ignore[arg-type]


def test_nan_marked_valid_is_delivered_invalid_and_counted() -> None:
    values = [1.0] * 9
    values[4] = float("nan")
    values[7] = float("inf")
    decoder = FrameDecoder()
    (frame,) = decoder.feed(encode_frame(3, values))
    assert frame.valid == (True, True, True, True, False, True, True, False, True)
    assert decoder.counters().nonfinite == 2


def test_reserved_status_bits_rejected() -> None:
    good = bytearray(encode_frame(0, [0.0] * 9))
    good[6] |= 0x80  # status bit 15
    crc = crc16_ccitt_false(bytes(good[2:43]))
    good[43:45] = bytes([crc >> 8, crc & 0xFF])
    decoder = FrameDecoder()
    assert decoder.feed(bytes(good) + encode_frame(1, [2.0] * 9))[0].seq == 1
    assert decoder.counters().reserved_errors == 1


def test_sequence_wrap_is_not_a_gap() -> None:
    decoder = FrameDecoder()
    seqs = [65534, 65535, 0, 1, 3]
    frames = decoder.feed(b"".join(encode_frame(s, [0.0] * 9) for s in seqs))
    assert [f.seq for f in frames] == seqs
    counters = decoder.counters()
    assert (counters.sequence_gaps, counters.frames_lost) == (1, 1)


def test_frame_sent_twice_is_delivered_once_and_counted_as_duplicate() -> None:
    decoder = FrameDecoder()
    first, second = encode_frame(7, [1.0] * 9), encode_frame(8, [2.0] * 9)
    frames = decoder.feed(first + first + second + second + second)
    assert [f.seq for f in frames] == [7, 8]
    counters = decoder.counters()
    assert counters.duplicates == 3
    assert (counters.sequence_gaps, counters.frames_lost) == (0, 0)
    assert counters.bytes_discarded == 3 * FRAME_SIZE


def test_same_sequence_number_with_other_content_is_not_a_duplicate() -> None:
    decoder = FrameDecoder()
    frames = decoder.feed(encode_frame(7, [1.0] * 9) + encode_frame(7, [3.0] * 9))
    assert [f.raw[0] for f in frames] == [1.0, 3.0]  # a reset board restarting at the same seq
    assert decoder.counters().duplicates == 0


def test_byte_by_byte_equals_all_at_once_and_buffer_stays_small() -> None:
    rng = np.random.default_rng(3)
    stream = bytearray()
    for seq in range(40):
        stream += rng.integers(0, 256, int(rng.integers(0, 60)), dtype=np.uint8).tobytes()
        stream += encode_frame(seq, rng.standard_normal(9).tolist())
    whole = FrameDecoder().feed(bytes(stream))
    pieces = FrameDecoder()
    got: list[BoardFrame] = []
    for k in range(len(stream)):
        got += pieces.feed(stream[k : k + 1])
        assert pieces.buffered < FRAME_SIZE
    assert got == whole
    assert [f.seq for f in whole][-1] == 39
    reference = FrameDecoder()
    reference.feed(bytes(stream))
    assert pieces.counters() == reference.counters()


# ---------------------------------------------------------------------------------------------
# 100 000 frames with garbage, truncated frames and flipped bits.

_GARBAGE_BYTES = np.array([b for b in range(256) if b not in SYNC_WORD], dtype=np.uint8)


def _free_of_sync(data: bytes | bytearray) -> bool:
    """No sync word except at offset 0: a rejected candidate then costs exactly one error."""
    return data.find(SYNC_WORD, 1) < 0


def build_stream(n: int, seed: int) -> tuple[bytes, list[tuple[int, bytes, int]], dict[str, int]]:
    """A stream of n frames, some corrupted, with the exact counts the decoder must report.

    Returns the bytes, the intact frames as (seq, 36 value bytes, mask) and the expected counts.
    Garbage never contains a sync byte, and corrupted frames are regenerated until they hold
    no second sync word, so every corruption has exactly one predictable outcome.
    """
    rng = np.random.default_rng(seed)
    kinds = rng.choice(
        ["ok", "garbage", "flip", "length", "sync", "truncate"],
        size=n,
        p=[0.80, 0.08, 0.05, 0.02, 0.02, 0.03],
    )
    kinds[0] = "ok"
    stream = bytearray()
    intact: list[tuple[int, bytes, int]] = []
    expect = {"crc": 0, "length": 0, "gaps": 0, "lost": 0}
    last_intact: int | None = None
    for k in range(n):
        seq = k & 0xFFFF
        kind = str(kinds[k])
        if kind != "ok" and seq == 0x5AA5:  # its own sequence bytes read "A5 5A": keep it intact
            kind = "ok"
        while True:
            values = rng.standard_normal(9).astype(np.float32)
            mask = 0x1FF if rng.random() < 0.9 else int(rng.integers(0, 512))
            frame = bytearray(encode_frame(seq, values.tolist(), mask))
            if kind in ("ok", "garbage"):
                break
            if kind == "flip":
                bit = int(rng.integers(3 * 8, FRAME_SIZE * 8))
                frame[bit // 8] ^= 1 << (bit % 8)
            elif kind == "length":
                frame[2] ^= 1 << int(rng.integers(0, 8))
            elif kind == "sync":
                frame[int(rng.integers(0, 2))] ^= 1 << int(rng.integers(0, 8))
            elif kind == "truncate":
                frame = frame[: int(rng.integers(3, FRAME_SIZE))]
            if _free_of_sync(frame):
                break
        if kind == "garbage":
            stream += rng.choice(_GARBAGE_BYTES, int(rng.integers(1, 31))).tobytes()
        stream += frame
        if kind in ("ok", "garbage"):
            if last_intact is not None and k != last_intact + 1:
                expect["gaps"] += 1
                expect["lost"] += k - last_intact - 1
            last_intact = k
            intact.append((seq, values.tobytes(), mask))
        elif kind in ("flip", "truncate"):
            expect["crc"] += 1
        elif kind == "length":
            expect["length"] += 1
    return bytes(stream), intact, expect


@pytest.mark.slow
def test_hundred_thousand_frames_with_corruption() -> None:
    stream, intact, expect = build_stream(100_000, seed=20261212)
    decoder = FrameDecoder()
    frames: list[BoardFrame] = []
    rng = np.random.default_rng(5)
    pos = 0
    while pos < len(stream):  # arbitrary read sizes, as a serial port delivers them
        size = int(rng.integers(1, 4096))
        frames += decoder.feed(stream[pos : pos + size])
        pos += size
    assert len(frames) == len(intact)
    for frame, (seq, value_bytes, mask) in zip(frames, intact, strict=True):
        assert frame.seq == seq
        assert struct.pack("<9f", *frame.raw) == value_bytes
        assert frame.valid == tuple(bool(mask >> i & 1) for i in range(9))
    counters = decoder.counters()
    assert counters.frames == len(intact)
    assert counters.crc_errors == expect["crc"]
    assert counters.length_errors == expect["length"]
    assert counters.sequence_gaps == expect["gaps"]
    assert counters.frames_lost == expect["lost"]
    assert counters.reserved_errors == 0
    assert expect["crc"] > 1000 and expect["gaps"] > 1000  # the stream really was corrupted
    assert counters.bytes_in == len(stream)
    assert counters.bytes_discarded == len(stream) - FRAME_SIZE * len(intact) - decoder.buffered
