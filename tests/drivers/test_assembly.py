"""The cycle assembly on its own: frames in, samples out, no threads and no clock.

Then a property test: the same frames given to a CANopen source on a virtual bus and, one by
one, to a `CycleAssembler` give the same samples, counters and channel events.
"""

from __future__ import annotations

import math
import struct
import threading
import time

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import device_profile as P
from drivers.assembly import QUIET, ChannelState, ClosedCycle, CycleAssembler, EventKind
from drivers.canopen_source import CanopenSource, SourceConfig, SourceEvent
from drivers.errors import DriverConfigError
from drivers.sample import Sample
from tests.helpers import wait_until

NODES = P.DEFAULT_NODE_IDS
SYNC = P.SYNC_COB_ID
DEADLINE = 0.010


def tpdo(value: float, echo: int, status: int = 0) -> bytes:
    return struct.pack("<fBB", value, status, echo)


def make(**options: object) -> CycleAssembler:
    settings_: dict[str, object] = {"deadline_s": DEADLINE, "offline_after_misses": 3}
    settings_.update(options)
    return CycleAssembler(NODES, **settings_)  # type: ignore[arg-type]


def answer_all(
    assembler: CycleAssembler, echo: int, t: float, skip: tuple[int, ...] = ()
) -> list[Sample]:
    out: list[Sample] = []
    for channel, node_id in enumerate(NODES):
        if channel not in skip:
            out += assembler.feed(P.TPDO1_BASE + node_id, tpdo(channel + echo / 8, echo), t)
    return out


def test_a_complete_cycle_closes_with_its_last_answer() -> None:
    assembler = make()
    assert assembler.feed(SYNC, b"\x01", 0.0) == []
    samples = answer_all(assembler, 1, 0.001)
    assert len(samples) == 1
    sample = samples[0]
    assert sample.seq == 0 and sample.t == 0.0 and sample.complete
    assert sample.raw == tuple(P.float32(c + 1 / 8) for c in range(9))
    assert sample.status == (0,) * 9
    counters = assembler.counters()
    assert counters.cycles == counters.complete == 1
    assert counters.received == (1,) * 9


def test_an_answer_that_changes_no_state_returns_the_one_quiet_object() -> None:
    # the CANopen source tests the answer's news with `is QUIET` on every TPDO
    assembler = make()
    closed: list[ClosedCycle] = []
    assembler.open_cycle(1, 0.0, closed)
    assert assembler.answer(0, tpdo(1.0, 1), 0.001, closed) is QUIET
    assert assembler.answer(0, tpdo(1.0, 1), 0.002, closed) is QUIET  # a duplicate
    assert assembler.answer(1, b"\x00", 0.002, closed) is None  # malformed
    assert closed == []


def test_a_missing_answer_closes_at_the_first_frame_after_the_deadline() -> None:
    assembler = make()
    assembler.feed(SYNC, b"\x01", 0.0)
    assert answer_all(assembler, 1, 0.001, skip=(4,)) == []  # still waiting for channel 4
    # the next SYNC comes after the deadline: the cycle closes without channel 4
    samples = assembler.feed(SYNC, b"\x02", 0.005 + DEADLINE)
    assert [s.seq for s in samples] == [0]
    assert samples[0].present[4] is False and math.isnan(samples[0].raw[4])
    assert sum(samples[0].present) == 8
    assert assembler.counters().missing[4] == 1


def test_a_late_answer_is_counted_and_said_once_per_episode() -> None:
    assembler = make(offline_after_misses=2)
    t = 0.0
    for counter in (1, 2, 3):
        assembler.feed(SYNC, bytes([counter]), t)
        answer_all(assembler, counter, t + 0.001, skip=(2,))
        # channel 2 answers after the deadline, at the next cycle's SYNC time
        t += 2 * DEADLINE
        assembler.feed(SYNC, bytes([counter + 100]), t)  # closes the cycle
        assembler.feed(P.TPDO1_BASE + NODES[2], tpdo(1.0, counter), t + 0.0001)
        answer_all(assembler, counter + 100, t + 0.001)
        t += 2 * DEADLINE
    late = [n for n in assembler.notices if n.kind is EventKind.LATE]
    assert [n.channel for n in late] == [2]  # one episode, one notice
    assert late[0].detail.startswith("answer 0.02") and "deadline 0.01 s" in late[0].detail
    assert assembler.counters().late[2] == 3
    # two answers on time end the episode: the next late answer is said again
    assembler.notices.clear()
    for counter in (10, 11, 12):
        assembler.feed(SYNC, bytes([counter]), t)
        answer_all(assembler, counter, t + 0.001)
        t += 2 * DEADLINE
    assembler.feed(SYNC, b"\x14", t)
    answer_all(assembler, 20, t + 0.001, skip=(2,))
    assembler.feed(SYNC, b"\x15", t + 2 * DEADLINE)
    assembler.feed(P.TPDO1_BASE + NODES[2], tpdo(1.0, 20), t + 2 * DEADLINE)
    assert [n.kind for n in assembler.notices] == [EventKind.LATE]


def test_duplicates_while_open_and_after_closing() -> None:
    assembler = make()
    assembler.feed(SYNC, b"\x01", 0.0)
    assembler.feed(P.TPDO1_BASE + NODES[0], tpdo(1.0, 1), 0.001)
    assembler.feed(P.TPDO1_BASE + NODES[0], tpdo(2.0, 1), 0.002)  # open cycle: a duplicate
    samples = answer_all(assembler, 1, 0.003, skip=(0,))
    assert samples[0].raw[0] == 1.0  # the first answer stands
    assembler.feed(P.TPDO1_BASE + NODES[0], tpdo(3.0, 1), 0.004)  # closed cycle: a duplicate
    counters = assembler.counters()
    assert counters.duplicate[0] == 2 and counters.late[0] == 0


def test_echoes_of_counters_never_sent_are_malformed() -> None:
    assembler = make()
    assembler.feed(SYNC, b"\x01", 0.0)
    assembler.feed(P.TPDO1_BASE + NODES[0], tpdo(1.0, 241), 0.001)  # beyond any counter
    assembler.feed(P.TPDO1_BASE + NODES[1], tpdo(1.0, 0), 0.001)  # no-counter echo
    assembler.feed(P.TPDO1_BASE + NODES[2], b"\x00\x00", 0.001)  # wrong DLC
    assembler.feed(P.TPDO1_BASE + NODES[3], tpdo(math.nan, 1), 0.001)  # not finite
    # a counter that could be another SYNC's (an old one, or one this log began after)
    assembler.feed(P.TPDO1_BASE + NODES[4], tpdo(1.0, 7), 0.001)
    counters = assembler.counters()
    assert counters.malformed[:5] == (1, 1, 1, 1, 0) and counters.late[4] == 1
    assert counters.received == (0,) * 9


def test_a_device_fault_answer_leaves_the_channel_absent() -> None:
    assembler = make()
    assembler.feed(SYNC, b"\x01", 0.0)
    answer_all(assembler, 1, 0.001, skip=(5,))
    assembler.feed(P.TPDO1_BASE + NODES[5], tpdo(1.0, 1, P.STATUS_FAULT), 0.002)
    samples = assembler.feed(SYNC, b"\x02", 0.1)
    assert samples[0].present[5] is False
    assert assembler.counters().device_fault[5] == 1


def test_offline_after_misses_then_online_with_an_on_time_answer() -> None:
    assembler = make(offline_after_misses=3)
    t = 0.0
    for counter in range(1, 4):
        assembler.feed(SYNC, bytes([counter]), t)
        answer_all(assembler, counter, t + 0.001, skip=(7,))
        t += 2 * DEADLINE
    assembler.feed(SYNC, b"\x04", t)  # closes cycle 3: the third miss
    assert assembler.states[7] is ChannelState.OFFLINE
    assert [(n.kind, n.channel) for n in assembler.notices] == [(EventKind.OFFLINE, 7)]
    assert assembler.notices[0].detail == "absent for 3 cycles"
    # cycle 4 opened before the third miss was counted: it still waits for channel 7
    assert answer_all(assembler, 4, t + 0.001, skip=(7,)) == []
    t += 2 * DEADLINE
    assert [s.seq for s in assembler.feed(SYNC, b"\x05", t)] == [3]
    # an OFFLINE channel is not waited for: the other eight close cycle 5 at once
    assert [s.seq for s in answer_all(assembler, 5, t + 0.001, skip=(7,))] == [4]
    # its on-time answer to the closed cycle brings it back (unawaited, not in the sample)
    assembler.feed(P.TPDO1_BASE + NODES[7], tpdo(1.0, 5), t + 0.002)
    assert assembler.states[7] is ChannelState.ONLINE
    assert assembler.notices[-1].kind is EventKind.ONLINE
    assert assembler.counters().unawaited[7] == 1
    # and from the next cycle on it is awaited again
    t += 2 * DEADLINE
    assembler.feed(SYNC, b"\x06", t)
    assert answer_all(assembler, 6, t + 0.001, skip=(7,)) == []


def test_an_offline_channel_answering_an_open_cycle_is_in_its_sample() -> None:
    assembler = make(offline_after_misses=1)
    assembler.feed(SYNC, b"\x01", 0.0)
    answer_all(assembler, 1, 0.001, skip=(0,))
    assembler.feed(SYNC, b"\x02", 0.1)  # closes 1: channel 0 OFFLINE after one miss
    assert assembler.states[0] is ChannelState.OFFLINE
    answer_all(assembler, 2, 0.101, skip=(0,))
    assembler.feed(SYNC, b"\x03", 0.2)  # a cycle opened with channel 0 OFFLINE
    assembler.feed(P.TPDO1_BASE + NODES[0], tpdo(5.0, 3), 0.201)
    assert assembler.states[0] is ChannelState.ONLINE
    samples = answer_all(assembler, 3, 0.202, skip=(0,))
    assert samples and samples[0].present[0] and samples[0].raw[0] == 5.0


def test_sync_without_counter_keeps_one_cycle_open_and_bad_sync_is_ignored() -> None:
    assembler = make(max_open_cycles=4)
    assembler.feed(SYNC, b"", 0.0)
    assembler.feed(SYNC, b"\x01\x02", 0.0001)  # DLC 2: not a SYNC
    assert assembler.counters().bad_sync == 1 and assembler.open_cycles == 1
    assembler.feed(P.TPDO1_BASE + NODES[0], tpdo(1.0, 0), 0.001)
    samples = assembler.feed(SYNC, b"", 0.002)  # closes the previous cycle at once
    assert [s.seq for s in samples] == [0] and samples[0].present[0]
    assert assembler.counter_max == 0
    samples = assembler.feed(SYNC, b"\x01", 0.003)  # a counter again: the old cycle ends
    assert [s.seq for s in samples] == [1] and assembler.counter_max == 240


def test_a_reused_counter_closes_every_open_cycle_and_room_is_made_for_new_ones() -> None:
    assembler = make(deadline_s=1.0, max_open_cycles=3, offline_after_misses=100)
    for k, counter in enumerate((1, 2, 3)):
        assembler.feed(SYNC, bytes([counter]), k * 0.005)
    assert assembler.open_cycles == 3
    samples = assembler.feed(SYNC, b"\x04", 0.015)  # a fourth: the oldest closes
    assert [s.seq for s in samples] == [0] and assembler.open_cycles == 3
    samples = assembler.feed(SYNC, b"\x03", 0.020)  # 3 is still open: the producer restarted
    assert [s.seq for s in samples] == [1, 2, 3] and assembler.open_cycles == 1


def test_producer_open_cycle_and_finish() -> None:
    assembler = make(deadline_s=1.0, max_open_cycles=2, offline_after_misses=100)
    closed: list[tuple[Sample, list[int]]] = []
    for counter in (1, 2, 3):
        assembler.open_cycle(counter, counter * 0.005, closed)
    assert [s.seq for s, _ in closed] == [0]
    assert [s.seq for s in assembler.finish()] == [1, 2]
    assert assembler.open_cycles == 0 and assembler.first_deadline() == math.inf


def test_frames_of_other_ids_are_ignored() -> None:
    assembler = make()
    assembler.feed(SYNC, b"\x01", 0.0)
    assert assembler.feed(0x7FF, b"\x01", 0.001) == []
    assert assembler.feed(P.TPDO1_BASE + 100, tpdo(1.0, 1), 0.001) == []  # not our node
    assert assembler.counters().received == (0,) * 9


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"deadline_s": 0.0}, "deadline_s"),
        ({"deadline_s": math.inf}, "deadline_s"),
        ({"offline_after_misses": 0}, "offline_after_misses"),
        ({"max_open_cycles": True}, "max_open_cycles"),
        ({"counter_max": 241}, "counter_max"),
    ],
)
def test_bad_settings_are_refused_naming_the_field(options: dict[str, object], field: str) -> None:
    with pytest.raises(DriverConfigError, match=f"^{field}: value"):
        make(**options)
    with pytest.raises(DriverConfigError, match="node_ids"):
        CycleAssembler([1, 1], deadline_s=0.01)


# -- the same frames through the live source and through the assembly ----------------------------

payloads = st.one_of(
    st.builds(
        lambda v, status, echo: struct.pack("<fBB", v, status, echo),
        st.floats(width=32, allow_nan=True, allow_infinity=False),
        st.sampled_from([0, 0, 0, 1, 2]),
        st.integers(0, 4),
    ),
    st.binary(max_size=8),
)
frames = st.one_of(
    st.tuples(st.sampled_from([P.TPDO1_BASE + n for n in NODES]), payloads),
    st.tuples(
        st.just(SYNC), st.sampled_from([b"", b"\x01", b"\x02", b"\x03", b"\x04", b"\x01\x02"])
    ),
    st.tuples(st.integers(0x681, 0x6DF), st.binary(max_size=8)),  # nobody's frames
)


def _same(a: Sample, b: Sample) -> bool:
    """Equal but for the time (the source's is on its monotonic clock)."""
    return (
        a.seq == b.seq
        and a.present == b.present
        and a.status == b.status
        and [struct.pack("<d", x) for x in a.raw] == [struct.pack("<d", x) for x in b.raw]
    )


def test_frames_one_by_one_give_what_the_source_gave(channel: str) -> None:
    config = SourceConfig(
        sync_producer=False,
        sync_rate_hz=1.0,
        # cycles close on SYNC or when complete; the backstop (deadline + grace: 20 s) stays out
        deadline_s=10.0,
        offline_after_misses=2,  # so that OFFLINE, ONLINE and unawaited answers happen
        heartbeat_ms=None,
        read_calibration=False,
        check_mapping=False,
        start_nodes=False,
        sample_queue=100_000,
    )
    assembler = CycleAssembler(
        NODES,
        deadline_s=config.deadline,
        offline_after_misses=config.offline_after_misses,
        max_open_cycles=config.max_open_cycles,
        counter_max=config.sync_counter_max,
    )
    events: list[SourceEvent] = []
    lock = threading.Lock()

    def on_event(event: SourceEvent) -> None:
        with lock:
            events.append(event)

    def bus() -> can.BusABC:
        return can.Bus(
            interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
        )

    sender, recorder = bus(), bus()
    source = CanopenSource(bus(), config, on_event=on_event, own_bus=True)
    mine: list[Sample] = []
    taken = [0]  # samples of `mine` already compared

    @settings(
        max_examples=max(60, settings.default.max_examples // 4),
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(st.lists(frames, max_size=40))
    def check(batch: list[tuple[int, bytes]]) -> None:
        # a SYNC without counter before and after: each example starts and ends clean
        for can_id, data in [(SYNC, b""), *batch, (SYNC, b"")]:
            sender.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            message = recorder.recv(timeout=10.0)
            assert message is not None, "the recorder lost a frame"
            mine.extend(assembler.feed(message.arbitration_id, message.data, message.timestamp))
        wanted = mine[taken[0] :]
        taken[0] = len(mine)
        theirs: list[Sample] = []
        deadline = time.monotonic() + 10.0
        while len(theirs) < len(wanted):
            assert time.monotonic() < deadline, "the source stopped delivering samples"
            sample = source.read(timeout=0.1)
            if sample is not None:
                theirs.append(sample)
        assert source.read() is None  # and no more than the assembly gave
        assert all(map(_same, theirs, wanted))
        # the frames after the last closing one may still be on their way through the source
        expected = assembler.counters()
        names = type(expected).__dataclass_fields__
        wait_until(
            lambda: all(getattr(source.counters(), k) == getattr(expected, k) for k in names),
            what=f"the source's counters to equal the assembly's {expected}",
            poll_s=0.001,
        )
        deadline = time.monotonic() + 10.0
        while True:
            with lock:
                got = [(e.kind.value, e.channel, e.detail) for e in events]
            if len(got) >= len(assembler.notices) or time.monotonic() > deadline:
                break
            time.sleep(0.001)
        assert got == [(n.kind.value, n.channel, n.detail) for n in assembler.notices]
        assert [s.value for s in source.channel_states()] == [s.value for s in assembler.states]

    try:
        source.start()
        check()
        assert source.counters().internal_errors == 0
    finally:
        source.close()
        sender.shutdown()
        recorder.shutdown()
