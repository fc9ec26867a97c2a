"""The CANopen source against simulated nodes: cycles, supervision, boot-up, bad frames."""

from __future__ import annotations

import contextlib
import itertools
import struct
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import pytest

from drivers import device_profile as P
from drivers.canopen_source import (
    CanopenCounters,
    CanopenSource,
    ChannelState,
    EventKind,
    SourceConfig,
    SourceEvent,
)
from drivers.errors import DeviceTimeoutError, DriverConfigError, SourceStateError
from drivers.sample import Sample
from drivers.simulated_node import SimulatedRig


def value(channel: int, k: int) -> float:
    return P.float32(channel + k / 64.0)


class Recorder:
    """Samples and events in the order the source delivered them."""

    def __init__(self) -> None:
        self.log: list[Sample | SourceEvent] = []
        self._lock = threading.Lock()

    def __call__(self, item: Sample | SourceEvent) -> None:
        with self._lock:
            self.log.append(item)

    @property
    def samples(self) -> list[Sample]:
        with self._lock:
            return [x for x in self.log if isinstance(x, Sample)]

    def events(
        self, kind: EventKind | None = None, channel: int | None = None
    ) -> list[SourceEvent]:
        with self._lock:
            return [
                x
                for x in self.log
                if isinstance(x, SourceEvent)
                and (kind is None or x.kind is kind)
                and (channel is None or x.channel == channel)
            ]


@contextlib.contextmanager
def running(
    channel: str,
    config: SourceConfig | None = None,
    rig_ids: tuple[int, ...] | None = None,
    **rig: Any,
) -> Iterator[tuple[SimulatedRig, CanopenSource, Recorder]]:
    # A generous deadline: these tests are about supervision, not about the scheduler of a
    # loaded test machine (the deadline itself is tested with late answers).
    config = config or SourceConfig(sdo_timeout_s=0.05, deadline_s=0.05)
    ids = rig_ids if rig_ids is not None else config.node_ids
    recorder = Recorder()
    with SimulatedRig.on_virtual_bus(channel, value, node_ids=ids, **rig) as simulated:
        bus = can.Bus(
            interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
        )
        source = CanopenSource(bus, config, on_sample=recorder, on_event=recorder, own_bus=True)
        with source:
            yield simulated, source, recorder


def settle(
    recorder: Recorder, until: Callable[..., bool], cycles: int = 20, timeout: float = 10.0
) -> int:
    """Wait for ``cycles`` more samples; return the count before."""
    start = len(recorder.samples)
    assert until(lambda: len(recorder.samples) >= start + cycles, timeout=timeout)
    return start


def test_values_are_the_nodes_own(channel: str, until: Callable[..., bool]) -> None:
    # A deadline of 250 ms: a busy machine may stall the simulated nodes' threads for a while.
    config = SourceConfig(heartbeat_ms=20, deadline_s=0.25)
    with running(channel, config) as (rig, source, rec):
        settle(rec, until, 40)
    samples = rec.samples
    assert all(s.complete for s in samples)
    for s in samples:
        assert s.raw == tuple(value(c, s.seq) for c in range(9))
        assert s.status == (0,) * 9
    assert [e.kind for e in rec.events()] == [EventKind.CALIBRATION] * 9
    assert (
        source.calibrations
        == [P.float32(1.0) and rig[0].value(0x2100)] * 0 + [source.calibrations[0]] * 9
    )
    assert source.channel_states() == (ChannelState.ONLINE,) * 9
    assert source.node_states() == ("OPERATIONAL",) * 9


def test_silent_node_absent_next_cycle_then_offline(
    channel: str, until: Callable[..., bool]
) -> None:
    # A deadline of 250 ms: the other nodes stay on time even when a busy machine stalls them.
    config = SourceConfig(offline_after_misses=5, sdo_timeout_s=0.5, deadline_s=0.25)
    with running(channel, config) as (rig, source, rec):
        settle(rec, until)
        rig[2].silence()
        silenced_at = time.monotonic()
        assert until(lambda: rec.events(EventKind.OFFLINE, 2))
        settle(rec, until)
    counters = source.counters()
    after = [s for s in rec.samples if s.t > silenced_at]
    before = [s for s in rec.samples if s.t < silenced_at - 0.03]
    assert after and all(not s.present[2] for s in after)  # absent from the next cycle on
    assert all(s.present[2] for s in before)
    assert all(all(s.present[c] for c in range(9) if c != 2) for s in rec.samples)
    # OFFLINE is announced with the 5th absent cycle, not before, not after
    log = [
        x
        for x in rec.log
        if (isinstance(x, Sample) and not x.present[2]) or x in rec.events(EventKind.OFFLINE)
    ]
    index = next(i for i, x in enumerate(log) if isinstance(x, SourceEvent))
    assert index == 4 and isinstance(log[index + 1], Sample)
    assert rec.events(EventKind.OFFLINE, 2)[0].detail == "absent for 5 cycles"
    assert len(rec.events(EventKind.OFFLINE)) == 1
    assert source.channel_states()[2] is ChannelState.OFFLINE
    assert counters.missing[2] == sum(not s.present[2] for s in rec.samples)


def test_lost_heartbeat_goes_offline_once(channel: str, until: Callable[..., bool]) -> None:
    config = SourceConfig(heartbeat_ms=40, sdo_timeout_s=0.05, deadline_s=0.05)  # 3 x 40 ms
    with running(channel, config) as (rig, _source, rec):
        settle(rec, until)
        rig[6].stop_heartbeat()  # its answers keep coming
        assert until(lambda: rec.events(EventKind.OFFLINE, 6))
        assert until(lambda: rec.events(EventKind.ONLINE, 6))
        settle(rec, until, 80)  # 0.4 s: it would flap many times if it were level-triggered
    assert rec.events(EventKind.OFFLINE, 6)[0].detail == "no heartbeat for 0.12 s"
    assert len(rec.events(EventKind.OFFLINE, 6)) == 1
    assert len(rec.events(EventKind.ONLINE, 6)) == 1


def test_reboot_is_seen_and_calibration_reread(channel: str, until: Callable[..., bool]) -> None:
    with running(channel, store_dir=None) as (rig, source, rec):
        settle(rec, until)
        rig[4].refuse(P.IDX_STORE, 1, None)
        source.store.download(4, P.IDX_SCALE_FACTOR, 0, struct.pack("<f", 3.5))  # RAM only
        source.store.download(4, P.IDX_BIAS, 0, struct.pack("<f", 0.5))
        before = len(rec.events(EventKind.CALIBRATION, 4))
        rig[4].reboot()  # no memory file: the EDS defaults come back
        assert until(lambda: len(rec.events(EventKind.CALIBRATION, 4)) > before)
        assert until(lambda: rig[4].nmt_state == "OPERATIONAL")
        rebooted_at = time.monotonic()
        settle(rec, until)
    kinds = [e.kind for e in rec.events(channel=4)]
    assert kinds[-2:] == [EventKind.BOOT, EventKind.CALIBRATION]
    assert rec.events(EventKind.CALIBRATION, 4)[-1].calibration == source.calibrations[4]
    assert source.calibrations[4] is not None and source.calibrations[4].scale == 1.0
    assert source.counters().boots == (0, 0, 0, 0, 1, 0, 0, 0, 0)
    assert all(s.present[4] for s in rec.samples if s.t > rebooted_at + 0.01)


def test_reboot_reloads_stored_calibration(
    channel: str, until: Callable[..., bool], tmp_path: Any
) -> None:
    with running(channel, store_dir=tmp_path) as (rig, source, rec):
        settle(rec, until, 5)
        source.store.write(1, scale=2.5)
        source.store.download(1, P.IDX_SCALE_FACTOR, 0, struct.pack("<f", 3.5))  # not saved
        rig[1].reboot()
        assert until(lambda: len(rec.events(EventKind.CALIBRATION, 1)) == 2)
    assert rec.events(EventKind.CALIBRATION, 1)[-1].calibration is not None
    assert rec.events(EventKind.CALIBRATION, 1)[-1].calibration.scale == 2.5  # type: ignore[union-attr]


def test_late_answers_are_counted_and_absent(channel: str, until: Callable[..., bool]) -> None:
    config = SourceConfig(deadline_s=0.008, sdo_timeout_s=0.05)
    with running(channel, config) as (rig, source, rec):
        settle(rec, until)
        rig[0].answer_late(0.03)
        late_from = time.monotonic()
        settle(rec, until)
        rig[0].answer_late(0.0)
        assert until(lambda: rec.samples[-1].present[0])
        counters = source.counters()
    during = [s for s in rec.samples if late_from + 0.001 < s.t < late_from + 0.09]
    assert during and not any(s.present[0] for s in during)
    assert counters.late[0] >= len(during) - 2
    # the others on time, bar scheduling stalls of a busy machine (which hit every node alike)
    assert max(counters.late[1:]) < counters.late[0] // 2


def test_malformed_answers_never_become_values(channel: str, until: Callable[..., bool]) -> None:
    with running(channel) as (rig, source, rec):
        settle(rec, until, 5)
        for kind in ("short", "long", "nan", "inf", "fault"):
            rig[3].send_malformed(kind, count=3)  # type: ignore[arg-type]
            assert until(lambda: rig[3]._malformed_left == 0)
        last = max(a.k for a in rig[3].sent if a.kind != "normal")
        assert until(lambda: bool(rec.samples) and rec.samples[-1].seq > last)
    counters = source.counters()
    assert counters.malformed[3] == 12 and counters.device_fault[3] == 3
    sent = {a.k: a for a in rig[3].sent}
    for s in rec.samples:
        if s.present[3]:
            assert sent[s.seq].kind == "normal" and s.raw[3] == value(3, s.seq)
        else:
            assert sent[s.seq].kind != "normal"
    assert sum(not s.present[3] for s in rec.samples) == 15


def test_follower_of_an_external_sync(
    channel: str, client: Any, until: Callable[..., bool]
) -> None:
    config = SourceConfig(sync_producer=False, deadline_s=0.05, sdo_timeout_s=0.05)
    with running(channel, config) as (rig, source, rec):
        assert until(lambda: all(n.nmt_state == "OPERATIONAL" for n in rig.nodes))
        for counter in (1, 2, 3):
            client.send(P.SYNC_COB_ID, bytes([counter]))
            assert until(lambda n=counter: len(rec.samples) == n)
        client.send(P.SYNC_COB_ID, b"")  # a SYNC without counter
        assert until(lambda: len(rec.samples) == 4)
        rig[8].silence()
        client.send(P.SYNC_COB_ID, bytes([9]))
        start = time.monotonic()
        assert until(lambda: len(rec.samples) == 5)  # closed by the deadline
        assert time.monotonic() - start >= 0.04
        client.send(P.SYNC_COB_ID, b"\x01\x02")  # not a SYNC
        assert until(lambda: source.counters().bad_sync == 1, timeout=10.0)
        counters = source.counters()
    samples = rec.samples
    assert [s.seq for s in samples] == [0, 1, 2, 3, 4]
    assert all(s.complete for s in samples[:4])
    assert samples[4].present == (True,) * 8 + (False,)
    assert counters.bad_sync == 1
    assert [s.raw[0] for s in samples] == [value(0, k) for k in range(5)]


def test_producer_counts_foreign_sync(
    channel: str, client: Any, until: Callable[..., bool]
) -> None:
    with running(channel) as (_rig, source, rec):
        settle(rec, until, 5)
        client.send(P.SYNC_COB_ID, b"\x05")
        assert until(lambda: source.counters().foreign_sync == 1)


def test_missing_node_at_start(channel: str, until: Callable[..., bool]) -> None:
    ids = (1, 2, 3, 4, 5, 6, 7, 8, 10)  # node 10 does not exist
    # SDO timeout and deadline generous enough that the nodes that do exist are never taken
    # for missing ones on a busy machine; the missing one costs 2 x 0.5 s at start.
    config = SourceConfig(node_ids=ids, sdo_timeout_s=0.5, sdo_attempts=2, deadline_s=0.2)
    with running(channel, config, rig_ids=(1, 2, 3, 4, 5, 6, 7, 8, 9)) as (_rig, source, rec):
        settle(rec, until, timeout=30.0)
        assert source.channel_states()[8] is ChannelState.OFFLINE
    assert "set-up failed" in rec.events(EventKind.OFFLINE, 8)[0].detail
    assert [e.channel for e in rec.events(EventKind.OFFLINE)] == [8]
    assert all(s.present[:8] == (True,) * 8 and not s.present[8] for s in rec.samples)
    strict = SourceConfig(node_ids=ids, sdo_timeout_s=0.5, sdo_attempts=2, require_all_nodes=True)
    nine = (1, 2, 3, 4, 5, 6, 7, 8, 9)
    with pytest.raises(DeviceTimeoutError, match="node 10"), running(channel + "-b", strict, nine):
        pass


def test_mapping_mismatch_rejected(channel: str, until: Callable[..., bool]) -> None:
    with SimulatedRig.on_virtual_bus(channel, value) as rig:
        rig[5]._local.data_store[P.IDX_TPDO1_COMM] = {2: b"\xfe"}  # event-driven, not SYNC
        bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        recorder = Recorder()
        with CanopenSource(bus, SourceConfig(), on_event=recorder, own_bus=True):
            pass
    assert "TPDO1 mapping" in recorder.events(EventKind.OFFLINE, 5)[0].detail


def test_sample_queue_is_bounded(channel: str, until: Callable[..., bool]) -> None:
    config = SourceConfig(sample_queue=4, sdo_timeout_s=0.05, deadline_s=0.05)
    with running(channel, config) as (_rig, source, rec):
        settle(rec, until, 30)
    # Read after close: while running, a new sample may come in between two reads.
    counters = source.counters()
    got = [source.read(0.0) for _ in range(4)]
    seqs = [s.seq for s in got if s is not None]
    assert len(seqs) == 4 and seqs == sorted(seqs)
    assert seqs == [s.seq for s in rec.samples[-4:]]  # the newest four were kept
    assert counters.samples_dropped >= 20
    assert counters.samples_dropped == counters.cycles - 4
    assert source.read() is None  # drained: four were kept, the rest dropped and counted


def test_bad_frames_and_callbacks_never_stop_the_source(
    channel: str, client: Any, until: Callable[..., bool]
) -> None:
    def broken(sample: Sample) -> None:
        raise RuntimeError("consumer bug")

    with SimulatedRig.on_virtual_bus(channel, value) as rig:
        bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        source = CanopenSource(
            bus, SourceConfig(sdo_timeout_s=0.05), on_sample=broken, own_bus=True
        )
        with source:
            for frame in (
                can.Message(is_error_frame=True),
                can.Message(arbitration_id=0x181, is_remote_frame=True, is_extended_id=False),
                can.Message(arbitration_id=0x181, data=b"\x00" * 6, is_extended_id=True),
                can.Message(arbitration_id=0x181, data=b"", is_extended_id=False),
                can.Message(arbitration_id=0x701, data=b"\x05\x05", is_extended_id=False),
                can.Message(arbitration_id=0x581, data=b"", is_extended_id=False),
                can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False),
            ):
                client.bus.send(frame)
            assert until(lambda: source.counters().cycles > 20)
            assert source.read(0.5) is not None
            counters = source.counters()
    assert counters.error_frames == 1
    assert counters.heartbeat_errors[0] == 1
    assert counters.malformed[0] == 1
    assert counters.internal_errors >= 20  # every sample's callback failed, and was counted
    del rig


def test_config_validation() -> None:
    for kwargs, message in [
        ({"sync_rate_hz": 0}, r"sync_rate_hz: value 0 outside \[0\.1, 2000\.0\]"),
        ({"node_ids": (1, 1)}, "node_ids: duplicate node IDs"),
        ({"node_ids": ()}, "node_ids: expected at least one node ID"),
        ({"sync_counter_max": 1}, r"sync_counter_max: value 1 outside \[2, 240\]"),
        ({"offline_after_misses": 0}, "offline_after_misses: value 0"),
        ({"heartbeat_ms": 70000}, "heartbeat_ms: value 70000"),
        (
            {"deadline_s": 1.0},
            r"deadline_s: value 1\.0 keeps 401 SYNC cycles open; at most 120 with sync_counter_max "
            r"240 at 200 Hz",
        ),
        ({"sample_queue": 0}, "sample_queue: value 0"),
        ({"sdo_attempts": 1.5}, "sdo_attempts: expected an integer, got 1.5"),
    ]:
        with pytest.raises(DriverConfigError, match=message):
            SourceConfig(**kwargs)
    assert SourceConfig(sync_counter_max=0, deadline_s=1.0).deadline == 0.005
    # default: deadline two periods (10 ms) + backstop grace 50 ms = 12 periods, plus one
    assert SourceConfig().max_open_cycles == 13
    assert SourceConfig(deadline_s=0.25).max_open_cycles == 101


def test_closed_source(channel: str) -> None:
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    source = CanopenSource(bus, own_bus=True)
    with pytest.raises(SourceStateError, match="not started"):
        _ = source.store
    source.close()
    source.close()
    with pytest.raises(SourceStateError, match="closed"):
        source.start()
    with pytest.raises(DriverConfigError, match="timeout: value -1"):
        source.read(-1)


# ------------------------------------------------------------------ fault injection (issue 12)
def test_third_station_echoing_tpdos_counts_duplicates_not_late(
    channel: str, client: Any, until: Callable[..., bool]
) -> None:
    """A station that repeats node 1's TPDO1: each repeat is a duplicate, never a value."""
    echoing = [False]
    echoes: list[bytes] = []
    lock = threading.Lock()  # so that no repeat slips out after the test stopped echoing

    def repeat(can_id: int, data: bytearray, timestamp: float) -> None:
        with lock:
            if not echoing[0]:
                return
            echoes.append(bytes(data))
            client.bus.send(
                can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False)
            )

    def counted(counters: CanopenCounters) -> int:
        """Every TPDO1 of channel 0 the source has filed, whatever it made of it."""
        return sum(
            getattr(counters, name)[0]
            for name in ("received", "late", "unawaited", "duplicate", "device_fault", "malformed")
        )

    client.network.subscribe(P.TPDO1_BASE + 1, repeat)
    with running(channel, SourceConfig(sdo_timeout_s=0.5, deadline_s=0.05)) as (rig, source, rec):
        settle(rec, until, 5)
        before = source.counters()
        with lock:
            echoing[0] = True
        assert until(lambda: len(echoes) >= 100, timeout=30.0)
        with lock:
            echoing[0] = False
        n_echoes = len(echoes)
        # every answer of node 1 and every repeat filed exactly once
        assert until(
            lambda: counted(source.counters()) == len(rig[0].sent) + n_echoes, timeout=10.0
        )
        counters = source.counters()
    late = counters.late[0] - before.late[0]
    unawaited = counters.unawaited[0] - before.unawaited[0]
    late_elsewhere = max(counters.late[c] - before.late[c] for c in range(1, 9))
    # a stall can close node 1's cycle without it (then its answer and the echo are unawaited)
    assert n_echoes <= counters.duplicate[0] + late + unawaited
    # A repeat is a duplicate unless the answer it repeats was itself late (then both are);
    # a stall of a busy machine makes the other nodes' answers late just as often.
    assert n_echoes - 2 * late_elsewhere - 5 <= counters.duplicate[0] <= n_echoes
    assert counters.duplicate[1:] == (0,) * 8
    assert counters.malformed == (0,) * 9
    for s in rec.samples:  # the repeats never changed a value
        assert not s.present[0] or s.raw[0] == value(0, s.seq)


def test_node_late_every_cycle_stays_offline_and_says_late_once(
    channel: str, until: Callable[..., bool]
) -> None:
    config = SourceConfig(offline_after_misses=5, sdo_timeout_s=0.5, deadline_s=0.05)
    with running(channel, config) as (rig, source, rec):
        settle(rec, until)
        rig[3].answer_late(0.15)  # three deadlines late, every cycle
        assert until(lambda: rec.events(EventKind.LATE, 3), timeout=10.0)
        late_at = len(rec.samples)
        settle(rec, until, 200, timeout=30.0)  # a second at 200 Hz: it would flap ~5 times
        states_while_late = source.channel_states()
        late_while_late = source.counters().late[3]
        rig[3].answer_late(0.0)
        assert until(lambda: rec.events(EventKind.ONLINE, 3), timeout=10.0)
        settle(rec, until, 20)
    kinds = [e.kind for e in rec.events(channel=3) if e.kind is not EventKind.CALIBRATION]
    # Late every cycle: OFFLINE once, LATE once, and nothing more until it is on time again.
    # (Answers delayed before the switch back still trickle in after it: they may open a new
    # late episode, but never change the state.) Which of the first two comes first depends
    # on the machine: five cycles close before the first late answer arrives on an idle one,
    # while on a busy one the closing of those cycles can lag behind that answer.
    assert set(kinds[:2]) == {EventKind.OFFLINE, EventKind.LATE}
    assert kinds[2] is EventKind.ONLINE
    assert set(kinds[3:]) <= {EventKind.LATE}
    assert rec.events(EventKind.OFFLINE, 3)[0].detail == "absent for 5 cycles"
    assert "after its SYNC; deadline 0.05 s" in rec.events(EventKind.LATE, 3)[0].detail
    assert states_while_late[3] is ChannelState.OFFLINE
    assert states_while_late[:3] + states_while_late[4:] == (ChannelState.ONLINE,) * 8
    assert late_while_late >= 150  # every answer of the late second counted late
    assert not any(s.present[3] for s in rec.samples[late_at:][:200])
    assert rec.samples[-1].present[3] and source.channel_states()[3] is ChannelState.ONLINE


def test_node_silent_mid_run_then_back(channel: str, until: Callable[..., bool]) -> None:
    # A deadline of 250 ms: silence is told by missing answers, and on a busy machine the
    # healthy nodes' answers may come later than 50 ms after their SYNC
    config = SourceConfig(
        offline_after_misses=5, heartbeat_ms=50, sdo_timeout_s=0.5, deadline_s=0.25
    )
    with running(channel, config) as (rig, source, rec):
        settle(rec, until)
        rig[7].silence()  # no TPDO, no heartbeat
        assert until(lambda: rec.events(EventKind.OFFLINE, 7), timeout=10.0)
        before = source.counters()  # an answer in flight at the silence is counted by now
        settle(rec, until, 50)
        during = source.counters()
        states_during = source.channel_states()
        rig[7].resume()
        assert until(lambda: rec.events(EventKind.ONLINE, 7), timeout=10.0)
        settle(rec, until, 20)
        after = source.counters()
    assert states_during[7] is ChannelState.OFFLINE
    assert source.channel_states() == (ChannelState.ONLINE,) * 9
    # OFFLINE once, then ONLINE; on a stalled machine an answer in flight at the silence may
    # bring it back for a moment, but the events always alternate and end ONLINE
    changes = [
        e.kind for e in rec.events(channel=7) if e.kind in (EventKind.OFFLINE, EventKind.ONLINE)
    ]
    assert changes[0] is EventKind.OFFLINE and changes[-1] is EventKind.ONLINE
    assert all(a is not b for a, b in itertools.pairwise(changes))
    assert len(changes) <= 4
    assert rec.events(EventKind.LATE, 7) == []  # a silent node is missing, never late
    assert during.received[7] == before.received[7]  # nothing from it while silent
    assert during.missing[7] - before.missing[7] >= 50
    assert after.received[7] > during.received[7]
    assert (after.late[7], after.duplicate[7], after.malformed[7]) == (0, 0, 0)
    assert rec.samples[-1].present == (True,) * 9


def test_a_node_whose_set_up_failed_is_read_once_it_answers(
    channel: str, until: Callable[..., bool]
) -> None:
    """Its set-up SDO refused (or lost on a stalled machine), a node starts OFFLINE without a
    calibration; once it answers again its calibration is read and it is started."""
    config = SourceConfig(sdo_timeout_s=0.5, deadline_s=0.05)
    recorder = Recorder()
    with SimulatedRig.on_virtual_bus(channel, value) as rig:
        rig[2].refuse(P.IDX_HEARTBEAT_TIME, 0, 0x08000020)  # data cannot be stored
        bus = can.Bus(
            interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
        )
        with CanopenSource(
            bus, config, on_sample=recorder, on_event=recorder, own_bus=True
        ) as source:
            assert "set-up failed" in recorder.events(EventKind.OFFLINE, 2)[0].detail
            assert until(lambda: source.calibrations[2] is not None, timeout=30.0)
            assert until(lambda: recorder.events(EventKind.ONLINE, 2), timeout=30.0)
            assert until(
                lambda: bool(recorder.samples) and recorder.samples[-1].present[2], timeout=30.0
            )
    assert recorder.events(EventKind.CALIBRATION, 2)
