"""Fuzzing the drivers' inputs: CAN frames into the cycle assembly, serial bytes, slcan lines.

Each test checks that no exception escapes the documented error tree (the CANopen source and
the serial decoder raise nothing for what arrives; the slcan bus raises only ``can.CanError``),
that every input is accounted for by exactly one counter, and that the reader still works
afterwards. The number of examples comes from the hypothesis profile: short in ``make test``,
many with ``--hypothesis-profile=long`` (see tests/conftest.py).
"""

from __future__ import annotations

import itertools
import math
import struct
import time
from collections.abc import Iterator

import can
import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import device_profile as P
from drivers.canopen_source import CanopenSource, SourceConfig
from drivers.serial_protocol import FRAME_SIZE, SYNC_WORD, FrameDecoder, encode_frame
from drivers.serial_source import SerialSource
from drivers.slcan import RecoveringSlcanBus, SimulatedSlcanAdapter

NODES = P.DEFAULT_NODE_IDS
COUNTER_MAX = 8  # a small SYNC counter range, so that echoes hit open and closed cycles alike


# ------------------------------------------------------------------ CAN frames -> cycles
def _tpdo(node_id: int, value: float, status: int, echo: int) -> tuple[int, bytes]:
    return P.TPDO1_BASE + node_id, struct.pack("<fBB", value, status, echo)


can_frames = st.one_of(
    st.builds(
        _tpdo,
        st.sampled_from(NODES),
        st.floats(width=32, allow_nan=True, allow_infinity=True),
        st.sampled_from([0, 1, P.STATUS_FAULT, 0xFF]),
        st.integers(0, COUNTER_MAX + 2),
    ),
    st.tuples(st.sampled_from([P.TPDO1_BASE + n for n in NODES]), st.binary(max_size=8)),
    st.tuples(
        st.just(P.SYNC_COB_ID),
        st.one_of(
            st.integers(0, COUNTER_MAX).map(lambda c: bytes([c]) if c else b""),
            st.binary(max_size=8),
        ),
    ),
    st.tuples(st.sampled_from([P.HEARTBEAT_BASE + n for n in NODES]), st.binary(max_size=8)),
    st.tuples(st.sampled_from([P.EMCY_BASE + n for n in NODES]), st.binary(max_size=8)),
    st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)),
)


@pytest.fixture
def follower(channel: str) -> Iterator[CanopenSource]:
    """A started follower source whose frames the test hands to the receive path directly."""
    config = SourceConfig(
        sync_producer=False,
        sync_rate_hz=1.0,
        deadline_s=5.0,  # cycles close on SYNCs or when complete, never by the clock
        offline_after_misses=1_000_000,
        heartbeat_ms=None,
        read_calibration=False,
        check_mapping=False,
        start_nodes=False,
        sample_queue=1_000_000,
    )
    source = CanopenSource(
        can.Bus(interface="virtual", channel=channel, ignore_config=True), config, own_bus=True
    )
    source.start()
    yield source
    source.close()


_TPDO_COUNTERS = ("received", "late", "unawaited", "duplicate", "device_fault", "malformed")


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(batch=st.lists(can_frames, max_size=40))
def test_can_frames_every_tpdo_counted_once_and_cycles_keep_closing(
    follower: CanopenSource, batch: list[tuple[int, bytes]]
) -> None:
    receive = follower._listener.on_message_received  # the notifier thread's entry point
    before = follower.counters()
    _drain(follower)  # what earlier examples left
    receive(can.Message(arbitration_id=P.SYNC_COB_ID, data=b"", is_extended_id=False))
    tpdos = [0] * len(NODES)
    for can_id, data in batch:
        receive(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        if P.TPDO1_BASE < can_id <= P.TPDO1_BASE + max(NODES) and can_id - P.TPDO1_BASE in NODES:
            tpdos[NODES.index(can_id - P.TPDO1_BASE)] += 1
    # a SYNC without counter closes whatever the batch left open
    receive(can.Message(arbitration_id=P.SYNC_COB_ID, data=b"", is_extended_id=False))
    after = follower.counters()
    assert after.internal_errors == 0
    for channel in range(len(NODES)):
        counted = sum(
            getattr(after, name)[channel] - getattr(before, name)[channel]
            for name in _TPDO_COUNTERS
        )
        assert counted == tpdos[channel], f"channel {channel}: {counted} of {tpdos[channel]}"
    samples = _drain(follower)
    received = [after.received[c] - before.received[c] for c in range(len(NODES))]
    present = [sum(s.present[c] for s in samples) for c in range(len(NODES))]
    assert present == received  # a value in a sample is an accepted answer, and vice versa
    for sample in samples:
        for c in range(len(NODES)):
            assert sample.present[c] == math.isfinite(sample.raw[c])
    # still assembling: one clean cycle with a counter is complete
    counter = bytes([1])
    receive(can.Message(arbitration_id=P.SYNC_COB_ID, data=counter, is_extended_id=False))
    for node_id in NODES:
        can_id, data = _tpdo(node_id, node_id / 4, 0, 1)
        receive(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
    clean = _drain(follower)
    assert clean and clean[-1].complete and clean[-1].raw == tuple(n / 4 for n in NODES)


def _drain(source: CanopenSource) -> list[object]:
    out = []
    while (sample := source.read()) is not None:
        out.append(sample)
    return out


# ------------------------------------------------------------------ serial byte stream
frame_bytes = st.builds(
    encode_frame,
    st.integers(0, 0xFFFF),
    st.lists(st.floats(width=32, allow_nan=True), min_size=9, max_size=9),
    st.integers(0, 511),
)
stream_pieces = st.one_of(
    st.binary(max_size=64),
    frame_bytes,
    frame_bytes.map(lambda f: f + f),  # sent twice
    frame_bytes.flatmap(lambda f: st.integers(0, len(f)).map(lambda k: f[:k])),
    st.just(SYNC_WORD + bytes([40])),
)


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.lists(stream_pieces, max_size=16).map(b"".join),
    cuts=st.lists(st.integers(0, 5000), max_size=10),
)
def test_serial_stream_accounts_for_every_byte(data: bytes, cuts: list[int]) -> None:
    decoder = FrameDecoder()
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    frames = []
    for a, b in itertools.pairwise(points):
        frames += decoder.feed(data[a:b])
        assert decoder.buffered < FRAME_SIZE
    counters = decoder.counters()
    assert counters.frames == len(frames)
    assert counters.bytes_in == len(data)
    assert counters.bytes_discarded == len(data) - FRAME_SIZE * len(frames) - decoder.buffered
    assert counters.bytes_discarded >= 0
    # still decoding: a frame after everything is found
    tail = encode_frame(12345, [1.5] * 9)
    assert decoder.feed(b"\x00" * FRAME_SIZE + tail)[-1].raw == (1.5,) * 9


@settings(max_examples=max(20, settings.default.max_examples // 5))
@given(data=st.lists(stream_pieces, max_size=8).map(b"".join))
def test_serial_reader_never_raises_and_keeps_reading(data: bytes) -> None:
    port = serial.serial_for_url("loop://", timeout=0.001)
    tail = encode_frame(4321, [2.5] * 9)
    port.write(data + b"\x00" * FRAME_SIZE + tail)
    with SerialSource(port, poll_s=0.001) as source:
        last = None
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            sample = source.read(0.01)
            if sample is not None:
                last = sample
                if sample.seq == 4321 and sample.raw == (2.5,) * 9:
                    break
        assert last is not None and last.seq == 4321


# ------------------------------------------------------------------ slcan lines
slcan_lines = st.one_of(
    st.binary(max_size=40),
    st.text(alphabet="tTrRdDbBx0123456789ABCDEFabcdefzZ\a", max_size=30).map(str.encode),
    st.sampled_from([b"t18", b"t1239", b"T1", b"r12", b"t12380011", b"d1239", b"\xff", b"z"]),
).map(lambda line: line + b"\r")


@pytest.fixture(scope="module")
def loop_bus() -> Iterator[RecoveringSlcanBus]:
    """An slcan bus on a loop-back port: what the test writes is what it reads."""
    bus = RecoveringSlcanBus(channel="loop://", bitrate=500_000, sleep_after_open=0.0)
    yield bus
    bus.shutdown()


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(lines=st.lists(slcan_lines, max_size=10))
def test_slcan_lines_raise_only_can_errors_and_never_stop_the_bus(
    loop_bus: RecoveringSlcanBus, lines: list[bytes]
) -> None:
    port = loop_bus.serialPortOrig
    port.write(b"".join(lines) + b"t1232AABB\r")
    received = None
    for _ in range(len(lines) + 50):
        try:
            message = loop_bus.recv(0.05)
        except can.CanError:
            continue  # one bad line: dropped, reported, the next one is read
        if message is not None and message.arbitration_id == 0x123 and message.dlc == 2:
            received = message
            if bytes(message.data) == b"\xaa\xbb":
                break
    assert received is not None and bytes(received.data) == b"\xaa\xbb"


@given(line=st.text(max_size=40))
def test_simulated_adapter_answers_every_command_line(line: str) -> None:
    adapter = SimulatedSlcanAdapter(can.Bus(interface="virtual", channel="fuzz-adapter"))
    try:
        adapter._command("O")
        reply = adapter._command(line)
    finally:
        adapter.close()
        adapter._bus.shutdown()
    assert reply in (b"\r", b"\a", b"z\r", b"Z\r", b"V1013\r", b"NA123\r", b"F00\r")
