"""Property test: arbitrary frames on the accelerometer COB-IDs never break the CANopen source.

Whatever arrives (wrong DLC, NaN, stray echoes, bogus SYNCs, heartbeats, SDO answers, error
and remote frames, unknown IDs), the source must not raise or stop, and every value it marks
present must be the payload of a well-formed TPDO1 from that channel's node that answered the
SYNC which opened the sample's cycle, with the fault bit clear.
"""

from __future__ import annotations

import math
import struct
import time

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import device_profile as P
from drivers.canopen_source import CanopenSource, SourceConfig
from tests.helpers import wait_until

NODES = P.DEFAULT_NODE_IDS


def tpdo_payload() -> st.SearchStrategy[bytes]:
    well_formed = st.builds(
        lambda v, status, echo: struct.pack("<fBB", v, status, echo),
        st.floats(width=32, allow_nan=True, allow_infinity=True),
        st.sampled_from([0, 1, 2, 0x80, 0xFF]),
        st.integers(0, 4),
    )
    return st.one_of(well_formed, st.binary(max_size=8))


frames = st.one_of(
    st.tuples(st.sampled_from([P.TPDO1_BASE + n for n in NODES]), tpdo_payload()),
    st.tuples(
        st.just(P.SYNC_COB_ID),
        st.one_of(st.sampled_from([b"", b"\x01", b"\x02", b"\x03"]), st.binary(max_size=8)),
    ),
    st.tuples(st.sampled_from([P.HEARTBEAT_BASE + n for n in NODES]), st.binary(max_size=8)),
    st.tuples(st.sampled_from([P.SDO_TX_BASE + n for n in NODES]), st.binary(max_size=8)),
    st.tuples(st.sampled_from([P.EMCY_BASE + n for n in NODES]), st.binary(max_size=8)),
    st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)),
    st.tuples(st.sampled_from([-1, -2]), st.just(b"")),  # -1 error frame, -2 remote frame
)


def to_message(can_id: int, data: bytes) -> can.Message:
    if can_id == -1:
        return can.Message(is_error_frame=True)
    if can_id == -2:
        return can.Message(arbitration_id=0x181, is_remote_frame=True, is_extended_id=False)
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def test_arbitrary_frames_never_raise_and_never_yield_a_wrong_sample(channel: str) -> None:
    config = SourceConfig(
        sync_producer=False,
        sync_rate_hz=1.0,
        deadline_s=5.0,  # cycles close on the next SYNC or when complete: no timing involved
        offline_after_misses=1_000_000,
        heartbeat_ms=None,
        read_calibration=False,
        check_mapping=False,
        start_nodes=False,
        sample_queue=100_000,
    )
    sender = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    source = CanopenSource(
        can.Bus(interface="virtual", channel=channel, ignore_config=True), config, own_bus=True
    )
    counters_of_sync: list[int] = []  # counter byte of every cycle-opening SYNC, by seq

    def send(can_id: int, data: bytes) -> None:
        sender.send(to_message(can_id, data))
        if can_id == P.SYNC_COB_ID and len(data) <= 1:
            counters_of_sync.append(data[0] if data else 0)

    def wait_closed() -> None:
        expected = len(counters_of_sync) - 1  # the last SYNC's cycle stays open
        wait_until(
            lambda: source.counters().cycles >= expected,
            what=f"the source to close {expected} cycles",
            poll_s=0.001,
        )

    @settings(
        max_examples=max(100, settings.default.max_examples // 4),  # more under a long profile
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(st.lists(frames, max_size=30))
    def check(batch: list[tuple[int, bytes]]) -> None:
        history: list[tuple[int, int, bytes]] = []  # (cycle seq open when sent, cob, data)
        send(P.SYNC_COB_ID, b"")  # a fresh cycle, no counter: closes whatever was open
        for can_id, data in batch:
            history.append((len(counters_of_sync) - 1, can_id, data))
            send(can_id, data)
        send(P.SYNC_COB_ID, b"")  # closes everything this batch opened
        wait_closed()
        while (sample := source.read()) is not None:
            counter = counters_of_sync[sample.seq]
            for channel_index, node_id in enumerate(NODES):
                if not sample.present[channel_index]:
                    assert math.isnan(sample.raw[channel_index])
                    continue
                wire = struct.pack("<f", sample.raw[channel_index])
                assert any(
                    cob == P.TPDO1_BASE + node_id
                    and len(data) == 6
                    and data[:4] == wire
                    and data[5] == counter
                    and not data[4] & P.STATUS_FAULT
                    and math.isfinite(struct.unpack("<f", data[:4])[0])
                    # sent after the SYNC that opened the cycle, while it could still be open
                    and sample.seq <= seq_sent < sample.seq + config.max_open_cycles
                    for seq_sent, cob, data in history
                ), f"channel {channel_index}: value {sample.raw[channel_index]!r} never sent"
        assert source.counters().internal_errors == 0

    try:
        source.start()
        check()
        # Still alive: a clean cycle after all that.
        send(P.SYNC_COB_ID, b"\x03")
        for node_id in NODES:
            send(P.TPDO1_BASE + node_id, struct.pack("<fBB", node_id / 8, 0, 3))
        deadline = time.monotonic() + 5.0
        sample = None
        while sample is None or sample.seq != len(counters_of_sync) - 1:
            assert time.monotonic() < deadline
            sample = source.read(0.1) or sample
        assert sample.complete and sample.raw == tuple(n / 8 for n in NODES)
    finally:
        source.close()
        sender.shutdown()
