"""Property tests: arbitrary byte streams into the serial decoder and reader."""

from __future__ import annotations

import itertools
import math
import struct
import time

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.serial_protocol import FRAME_SIZE, SYNC_WORD, BoardFrame, FrameDecoder, encode_frame
from drivers.serial_source import SerialSource

SETTINGS = settings(
    max_examples=max(300, settings.default.max_examples),  # more under --hypothesis-profile
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def oracle(data: bytes) -> list[tuple[int, bytes]]:
    """Every position holding a CRC-valid frame, by brute force over all offsets."""
    out = []
    for o in range(len(data) - FRAME_SIZE + 1):
        chunk = data[o : o + FRAME_SIZE]
        if chunk[:2] != SYNC_WORD or chunk[2] != 40:
            continue
        crc = 0xFFFF
        for byte in chunk[2:43]:
            crc ^= byte << 8
            for _ in range(8):
                crc = (((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)) & 0xFFFF
        status = chunk[5] | chunk[6] << 8
        if crc == (chunk[43] << 8 | chunk[44]) and status < 512:
            out.append((o, chunk))
    return out


def same_frame(frame: BoardFrame, chunk: bytes) -> bool:
    seq, status = struct.unpack_from("<HH", chunk, 3)
    values = struct.unpack_from("<9f", chunk, 7)
    if frame.seq != seq:
        return False
    for i in range(9):
        finite = math.isfinite(values[i])
        if frame.valid[i] != (bool(status >> i & 1) and finite):
            return False
        if finite and struct.pack("<f", frame.raw[i]) != chunk[7 + 4 * i : 11 + 4 * i]:
            return False
    return True


def decode_in_pieces(data: bytes, cuts: list[int]) -> list[BoardFrame]:
    decoder = FrameDecoder()
    frames: list[BoardFrame] = []
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    for a, b in itertools.pairwise(points):
        frames += decoder.feed(data[a:b])
    assert decoder.buffered < FRAME_SIZE
    return frames


def frame_bytes() -> st.SearchStrategy[bytes]:
    return st.builds(
        encode_frame,
        st.integers(0, 0xFFFF),
        st.lists(st.floats(width=32, allow_nan=True), min_size=9, max_size=9),
        st.integers(0, 511),
    )


# A stream built from frames, garbage and frame fragments, so that sync words are common.
pieces = st.one_of(
    st.binary(max_size=60),
    frame_bytes(),
    frame_bytes().flatmap(lambda f: st.integers(0, len(f)).map(lambda k: f[:k])),
    st.just(SYNC_WORD + bytes([40])),
)


@pytest.mark.slow
@SETTINGS
@given(st.lists(pieces, max_size=12).map(b"".join), st.lists(st.integers(0, 10_000), max_size=8))
def test_decoder_never_raises_and_never_invents_a_frame(data: bytes, cuts: list[int]) -> None:
    frames = decode_in_pieces(data, cuts)
    candidates = oracle(data)
    # Every delivered frame is a CRC-valid frame of the stream, in stream order.
    k = 0
    for frame in frames:
        while k < len(candidates) and not same_frame(frame, candidates[k][1]):
            k += 1
        assert k < len(candidates), f"decoded {frame} is not in the stream"
        k += 1


@pytest.mark.slow
@SETTINGS
@given(st.lists(st.tuples(st.binary(max_size=50), frame_bytes()), max_size=8))
def test_every_embedded_frame_is_found(parts: list[tuple[bytes, bytes]]) -> None:
    data = b"".join(garbage + frame for garbage, frame in parts)
    frames = FrameDecoder().feed(data)
    # a frame identical to the one before (garbage between or not) is the same frame sent
    # twice: delivered once
    embedded = [frame for k, (_, frame) in enumerate(parts) if k == 0 or frame != parts[k - 1][1]]
    # each embedded frame appears among the decoded ones, in order
    k = 0
    for chunk in embedded:
        while k < len(frames) and not same_frame(frames[k], chunk):
            k += 1
        assert k < len(frames), "an intact frame was lost"
        k += 1


@settings(max_examples=max(40, settings.default.max_examples // 10), deadline=None)
@given(st.lists(pieces, max_size=8).map(b"".join))
def test_reader_never_raises_on_arbitrary_bytes(data: bytes) -> None:
    port = serial.serial_for_url("loop://", timeout=0.001)
    port.write(data)
    with SerialSource(port, poll_s=0.001) as source:
        reference = FrameDecoder().feed(data)
        got = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            sample = source.read(0.01)
            if sample is not None:
                got.append(sample)
            elif source.counters().decoder.bytes_in == len(data):
                break  # every byte read and nothing more to deliver
    assert [s.seq for s in got] == [f.seq for f in reference]
