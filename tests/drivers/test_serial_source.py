"""The pyserial reader against the simulated board on a pseudo-terminal."""

from __future__ import annotations

import math
import struct
import time
from contextlib import closing

import numpy as np
import pytest
import serial

from drivers.errors import DriverConfigError
from drivers.sample import Sample
from drivers.serial_protocol import encode_frame
from drivers.serial_source import SerialSource
from drivers.simulated_board import SimulatedBoard


def _rows(n: int, seed: int) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    rows: list[list[float]] = rng.standard_normal((n, 9)).astype(np.float32).astype(float).tolist()
    return rows


def _collect(source: SerialSource, count: int, limit_s: float) -> list[Sample]:
    out: list[Sample] = []
    deadline = time.monotonic() + limit_s
    while len(out) < count and time.monotonic() < deadline:
        sample = source.read(0.1)
        if sample is not None:
            out.append(sample)
    return out


def test_board_frames_arrive_bit_exact_over_a_pty() -> None:
    rows = _rows(120, seed=11)
    board = SimulatedBoard(iter(rows), rate_hz=1000.0)
    with closing(board), SerialSource.open(board.port_name) as source:
        board.start()
        samples = _collect(source, len(rows), 10.0)
    assert [s.seq for s in samples] == list(range(len(rows)))
    for sample, row in zip(samples, rows, strict=True):
        assert struct.pack("<9f", *sample.raw) == struct.pack("<9f", *row)
        assert sample.complete
    assert source.counters().decoder.sequence_gaps == 0


def test_faults_on_the_wire_are_counted() -> None:
    rows = _rows(60, seed=12)
    board = SimulatedBoard(iter(rows), rate_hz=500.0, valid=lambda k: 0x1FF if k != 5 else 0x1FE)
    with closing(board), SerialSource.open(board.port_name) as source:
        board.inject(b"\x00garbage")
        board.start()
        samples = _collect(source, 10, 10.0)
        # A truncated frame, then two sequence numbers skipped, then three frames bit-flipped.
        board.inject(b"\xa5\x5a\x28truncated", skip=2, corrupt=3)
        samples += _collect(source, 45, 10.0)
        assert board.wait_finished(5.0)
        while (extra := source.read(0.1)) is not None:
            samples.append(extra)
    sent = board.sent
    intact = [f for f in sent if f.intact]
    assert len(sent) == 60 and len(intact) == 55
    got = {s.seq: s for s in samples}
    assert sorted(got) == [f.seq for f in intact]
    for frame in intact:
        sample = got[frame.seq]
        for i in range(9):
            assert sample.present[i] == bool(frame.valid >> i & 1)
            if sample.present[i]:
                assert struct.pack("<f", sample.raw[i]) == struct.pack("<f", frame.raw[i])
    assert got[5].present[0] is False and math.isnan(got[5].raw[0])
    counters = source.counters().decoder
    assert counters.crc_errors == 3 + 1  # three flipped frames and the truncated one
    assert (counters.sequence_gaps, counters.frames_lost) == (1, 5)
    assert counters.bytes_discarded == len(b"\x00garbage") + 12 + 3 * 45
    assert board.overruns == 0


def test_frame_sent_twice_on_the_wire_is_delivered_once() -> None:
    rows = _rows(40, seed=13)
    board = SimulatedBoard(iter(rows), rate_hz=500.0)
    with closing(board), SerialSource.open(board.port_name) as source:
        board.start()
        samples = _collect(source, 5, 10.0)
        board.inject(repeat=4)  # the next four frames each go out twice
        samples += _collect(source, 35, 10.0)
        assert board.wait_finished(5.0)
        while (extra := source.read(0.1)) is not None:
            samples.append(extra)
    assert [s.seq for s in samples] == list(range(40))  # every frame once, in order
    counters = source.counters().decoder
    assert counters.duplicates == 4
    assert (counters.sequence_gaps, counters.frames_lost) == (0, 0)
    assert counters.frames == 40


def test_read_never_blocks_past_its_timeout() -> None:
    board = SimulatedBoard(lambda k: [0.0] * 9, rate_hz=1.0)  # never started: a silent line
    with closing(board), SerialSource.open(board.port_name) as source:
        for timeout in (0.0, 0.01, 0.05, 0.2):
            start = time.monotonic()
            assert source.read(timeout) is None
            assert time.monotonic() - start < timeout + 0.05


def test_read_returns_pending_frames_without_waiting() -> None:
    port = serial.serial_for_url("loop://", timeout=0.01)
    port.write(b"".join(encode_frame(k, [float(k)] * 9) for k in range(5)))
    with SerialSource(port) as source:
        first = source.read(1.0)
        assert first is not None and first.seq == 0
        start = time.monotonic()
        rest = [source.read(0.0) for _ in range(4)]
        assert time.monotonic() - start < 0.05
        assert [s.seq for s in rest if s is not None] == [1, 2, 3, 4]


def test_bounded_pending_queue_counts_overruns() -> None:
    port = serial.serial_for_url("loop://", timeout=0.01)
    port.write(b"".join(encode_frame(k, [0.0] * 9) for k in range(10)))
    with SerialSource(port, pending=3) as source:
        got = [source.read(0.5) for _ in range(3)]
        assert [s.seq for s in got if s is not None] == [7, 8, 9]
        assert source.counters().samples_dropped == 7


def test_bad_arguments_and_closed_source() -> None:
    port = serial.serial_for_url("loop://", timeout=0.01)
    with pytest.raises(DriverConfigError, match="poll_s: value 0"):
        SerialSource(port, poll_s=0)
    source = SerialSource(port)
    with pytest.raises(DriverConfigError, match="timeout: value -1"):
        source.read(-1)
    source.close()
    source.close()
    assert source.read(0.1) is None  # closed: nothing queued, and no wait
    with pytest.raises(DriverConfigError, match="rate_hz: value 0"):
        SimulatedBoard(lambda k: [0.0] * 9, rate_hz=0)
