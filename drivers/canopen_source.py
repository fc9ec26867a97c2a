"""The nine-channel source over CANopen: the composition of bus, receive path, SYNC and set-up.

Works on any python-can bus (socketcan, slcan, virtual, ...). One cycle per SYNC:

1. the source sends SYNC (producer mode, default 200 Hz) or sees someone else's (follower);
   the SYNC carries a counter byte 1..``sync_counter_max`` (CiA 301) unless that is 0;
2. each node answers with TPDO1 ``<raw REAL32, status, SYNC echo>`` (see drivers.device_profile);
   the receive thread hands it to the cycle assembly (:class:`drivers.assembly.CycleAssembler`,
   the pure part of this module's job, also used by ``accelgw replay``), which decodes it with
   one ``struct.unpack`` and files it in the open cycle when
   the echo matches the cycle's counter, the payload is well formed and finite, and the
   device's fault bit is clear;
3. the cycle closes when every channel that is not OFFLINE has answered, or at the deadline;
   a channel without an answer is absent from that sample (raw NaN, present False). The
   deadline is judged on each frame's arrival time stamp, not on when the receive thread got
   round to it, so a stall of the gateway's own process does not turn on-time answers late;
   several cycles can be open at once, matched by their SYNC counter;
4. one :class:`drivers.sample.Sample` per cycle goes to the bounded queue of
   :class:`drivers.source.SampleSource` (oldest dropped and counted when the reader falls
   behind) and to an optional callback.

Supervision: a channel goes OFFLINE after ``offline_after_misses`` consecutive absent cycles or
when its heartbeat is not seen for ``heartbeat_timeout_s`` (the heartbeats and NMT states are
watched by :class:`drivers.supervision.NodeSupervisor`); it comes back ONLINE with its next
answer that is on time (before its cycle's deadline). Answers after the deadline never change
the state, so a node that is late every cycle stays OFFLINE instead of flapping, and a LATE
event says so once per episode (an episode ends after ``offline_after_misses`` answers on time
in a row). A second answer to the same SYNC is a duplicate, also after its cycle has closed.
A boot-up message makes a worker thread re-read that node's calibration over SDO and start it
again (NMT); every such change is a :class:`SourceEvent` in a bounded queue and
to an optional callback. Nothing on the bus makes the source raise: bad frames are counted
(:mod:`drivers.canopen_counters`). The configuration is :mod:`drivers.canopen_config`'s.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import queue
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import can
import canopen

from drivers import device_profile as P
from drivers.assembly import QUIET, ChannelState, ClosedCycle, CycleAssembler, EventKind
from drivers.calibration import Calibration
from drivers.can_bus import open_bus, recover_interface
from drivers.canopen_config import SourceConfig
from drivers.canopen_counters import CanopenCounters, CanopenTally
from drivers.errors import DeviceError, DriverConfigError, SourceStateError
from drivers.sample import Sample
from drivers.sdo_store import SdoScaleStore
from drivers.source import DropOldestQueue, SampleSource, check_timeout
from drivers.stop_signal import StopSignal
from drivers.supervision import HeartbeatVerdict, NodeSupervisor

__all__ = [
    "CanopenCounters",
    "CanopenSource",
    "ChannelState",
    "EventKind",
    "SourceConfig",
    "SourceEvent",
]

logger = logging.getLogger(__name__)

_monotonic = time.monotonic


#: Backoff between recovery attempts while receive errors go on: first, then at most.
_RECOVER_BACKOFF_FIRST_S = 0.05
_RECOVER_BACKOFF_MAX_S = 2.0


@dataclass(frozen=True, slots=True)
class SourceEvent:
    """A change the source's user should know about."""

    kind: EventKind
    channel: int
    node_id: int
    t: float
    detail: str = ""
    calibration: Calibration | None = None


class _Listener(can.Listener):
    """The receive path: one dict lookup per frame, then the frame's own handler."""

    def __init__(self, source: CanopenSource) -> None:
        self._source = source
        self._dispatch: dict[int, Callable[[bytearray, float], None]] = {}
        # receive-error episode; only the notifier thread touches these
        self._errors_in_row = 0
        self._episode_recoveries = 0
        self._backoff = _RECOVER_BACKOFF_FIRST_S
        self._next_recovery = 0.0

    def on_message_received(self, msg: can.Message) -> None:
        source = self._source
        if self._errors_in_row:
            self._end_error_episode()
        try:
            if msg.is_error_frame:
                source._counts.error_frames += 1
                return
            if msg.is_remote_frame or msg.is_extended_id:
                return
            handler = self._dispatch.get(msg.arbitration_id)
            if handler is not None:
                # Arrival on the monotonic clock, from the interface's time stamp when it is
                # plausible (wall clock, not in the future, under a second old).
                now = _monotonic()
                arrival = msg.timestamp - source._clock_offset
                if not now - 1.0 < arrival <= now:
                    arrival = now
                handler(msg.data, arrival)
            else:
                source._network.notify(msg.arbitration_id, msg.data, msg.timestamp)
        except Exception:  # the receive thread must survive anything
            source._counts.internal_errors += 1
            logger.exception("CANopen source: error handling frame 0x%X", msg.arbitration_id)

    def on_error(self, exc: Exception) -> None:
        """An interface receive error: count it, recover after a run of them, keep receiving.

        Runs in the notifier's receive thread, so a recovery (flush, reopen) never races the
        interface's own reading. Logged once per episode (a run of errors ended by the next
        frame received), with the recoveries counted.
        """
        source = self._source
        counts = source._counts
        counts.bus_errors += 1
        self._errors_in_row += 1
        if self._errors_in_row == 1:
            counts.bus_error_episodes += 1
            logger.warning("CANopen source: interface receive error, recovering: %s", exc)
        else:
            logger.debug("CANopen source: receive error %d in a row: %s", self._errors_in_row, exc)
        now = _monotonic()
        if self._errors_in_row >= source.config.bus_recover_after and now >= self._next_recovery:
            counts.bus_recoveries += 1
            self._episode_recoveries += 1
            self._next_recovery = now + self._backoff
            self._backoff = min(2.0 * self._backoff, _RECOVER_BACKOFF_MAX_S)
            try:
                source._recover_bus(source._bus)
            except Exception as error:  # a failed attempt is retried after the backoff
                logger.debug("CANopen source: interface recovery failed: %s", error)
        time.sleep(0.01)  # a persistent error must not spin the thread

    def _end_error_episode(self) -> None:
        logger.info(
            "CANopen source: receiving again after %d receive errors and %d recoveries",
            self._errors_in_row,
            self._episode_recoveries,
        )
        self._errors_in_row = 0
        self._episode_recoveries = 0
        self._backoff = _RECOVER_BACKOFF_FIRST_S
        self._next_recovery = 0.0

    def stop(self) -> None:
        """Nothing to release."""


class CanopenSource(SampleSource):
    """Nine (or n) accelerometer channels over CANopen.

    Parameters
    ----------
    bus : can.BusABC
        Any python-can bus. Shut down on :meth:`close` only when ``own_bus``.
    config : SourceConfig
        Node IDs, rates, deadline, supervision, queues.
    on_sample : callable, optional
        Called with every :class:`Sample` from the thread that closes the cycle; keep it short.
    on_event : callable, optional
        Called with every :class:`SourceEvent` (from the receive, scheduler or worker thread).
    own_bus : bool
        Whether :meth:`close` shuts the bus down.
    recover_bus : callable, optional
        ``recover_bus(bus)`` after ``config.bus_recover_after`` receive errors in a row (then
        with backoff while they go on); :func:`recover_interface` when omitted. Called from
        the receive thread; an exception it raises is logged at DEBUG and retried.

    Examples
    --------
    >>> source = CanopenSource(open_bus("socketcan", "can0"), own_bus=True)  # doctest: +SKIP
    >>> with source:  # doctest: +SKIP
    ...     sample = source.read(timeout=0.1)
    """

    def __init__(
        self,
        bus: can.BusABC,
        config: SourceConfig | None = None,
        *,
        on_sample: Callable[[Sample], None] | None = None,
        on_event: Callable[[SourceEvent], None] | None = None,
        own_bus: bool = False,
        recover_bus: Callable[[can.BusABC], None] | None = None,
    ) -> None:
        self.config = config or SourceConfig()
        super().__init__(queue_bound=self.config.sample_queue, queue_field="sample_queue")
        self._recover_bus = recover_bus or recover_interface
        cfg = self.config
        self._bus = bus
        self._own_bus = own_bus
        self._on_sample = on_sample
        self._on_event = on_event
        self._ids = cfg.node_ids
        n = len(self._ids)
        self._n = n
        self._counts = CanopenTally()
        self._events: DropOldestQueue[SourceEvent] = DropOldestQueue(
            cfg.event_queue, name="event_queue"
        )
        self._listener = _Listener(self)
        self._network = _network_on(bus, self._listener)
        self._store: SdoScaleStore | None = None
        self.calibrations: list[Calibration | None] = [None] * n
        # cycle assembly and channel states, guarded by _lock
        self._lock = threading.Lock()
        self._assembly = CycleAssembler(
            self._ids,
            deadline_s=cfg.deadline,
            offline_after_misses=cfg.offline_after_misses,
            max_open_cycles=cfg.max_open_cycles,
            counter_max=cfg.sync_counter_max,
        )
        self._supervisor = NodeSupervisor(
            n, timeout_s=cfg.heartbeat_timeout, restart_nodes=cfg.start_nodes
        )
        # nodes whose set-up failed before their calibration was read, and when a read was
        # last asked for them
        self._uncalibrated: list[bool] = [False] * n
        self._calibration_asked: list[float] = [0.0] * n
        # threads
        self._stop = StopSignal()  # the SYNC thread sleeps on it once per cycle
        self._wake = threading.Condition(self._lock)
        self._delivery = threading.Lock()  # taken under _lock, released after delivery
        self._grace = cfg.close_grace_s
        self._clock_offset = time.time() - _monotonic()  # bus time stamps are wall clock
        self._scheduler: threading.Thread | None = None
        self._worker: threading.Thread | None = None
        self._jobs: queue.Queue[tuple[int, bool] | None] = queue.Queue(4 * n + 4)
        self._pending_jobs: set[tuple[int, bool]] = set()
        self._started = False
        self._closed = False

    @classmethod
    def open(
        cls, interface: str, channel: str, config: SourceConfig | None = None, **kwargs: Any
    ) -> CanopenSource:
        """A source on its own bus (``open_bus(interface, channel, **kwargs)``)."""
        bus = open_bus(interface, channel, **kwargs)
        try:
            return cls(bus, config, own_bus=True)
        except BaseException:
            bus.shutdown()
            raise

    # ---------------------------------------------------------------- public API
    @property
    def n_channels(self) -> int:
        """Number of channels."""
        return self._n

    @property
    def node_ids(self) -> tuple[int, ...]:
        """Node ID of each channel."""
        return self._ids

    @property
    def store(self) -> SdoScaleStore:
        """The SDO scale-factor store on this source's network (after :meth:`start`)."""
        if self._store is None:
            raise SourceStateError("CANopen source not started: no SDO store yet")
        return self._store

    @property
    def bus(self) -> can.BusABC:
        """The python-can bus the source runs on (others may send on it: it is thread-safe)."""
        return self._bus

    @property
    def network(self) -> Any:
        """The canopen network (for other SDO or NMT use; never block its callbacks)."""
        return self._network

    def channel_states(self) -> tuple[ChannelState, ...]:
        """Supervision state of every channel."""
        return tuple(self._assembly.states)

    def node_states(self) -> tuple[str | None, ...]:
        """NMT state of every node from its last heartbeat ("OPERATIONAL", ...; None: none yet)."""
        return self._supervisor.node_states()

    def counters(self) -> CanopenCounters:
        """A snapshot of the counters."""
        return self._counts.snapshot(
            self._queue_counters(),
            self._assembly.counters(),
            self._supervisor,
            self._events.dropped,
        )

    def next_event(self, timeout: float | None = None) -> SourceEvent | None:
        """The oldest undelivered event, waiting up to ``timeout`` s (None or 0: no wait)."""
        check_timeout(timeout)
        if not timeout:
            return self._events.get_nowait()
        return self._events.get(timeout)

    def start(self) -> CanopenSource:
        """Connect, configure and start the nodes, then start the cycle.

        Raises DeviceError when ``require_all_nodes`` and a node fails its set-up.
        """
        if self._closed:
            raise SourceStateError("CANopen source is closed")
        if self._started:
            return self
        self._started = True
        cfg = self.config
        self._install_dispatch()
        self._network.connect()
        self._store = SdoScaleStore(
            self._network, self._ids, timeout_s=cfg.sdo_timeout_s, attempts=cfg.sdo_attempts
        )
        self._supervisor.begin(_monotonic())  # set-up starts the nodes itself
        try:
            for channel in range(self._n):
                self._set_up(channel)
        except BaseException:
            self.close()
            raise
        self._worker = threading.Thread(target=self._work, name="canopen-source-sdo", daemon=True)
        self._worker.start()
        target = self._produce if cfg.sync_producer else self._supervise
        self._scheduler = threading.Thread(target=target, name="canopen-source-sync", daemon=True)
        self._scheduler.start()
        return self

    def close(self) -> None:
        """Stop the threads and the notifier; shut the bus down if owned. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._close_queue()
        self._events.close()
        self._stop.set()
        with self._lock:
            self._wake.notify_all()
        if self._scheduler is not None:
            self._scheduler.join(5.0)
        if self._worker is not None:
            with contextlib.suppress(queue.Full):
                self._jobs.put_nowait(None)
            self._worker.join(5.0)
        if self._store is not None:
            self._store.close()
        notifier = self._network.notifier
        if notifier is not None:
            notifier.stop(2.0)
        if self._own_bus:
            self._bus.shutdown()

    # ---------------------------------------------------------------- set-up
    def _install_dispatch(self) -> None:
        table = self._listener._dispatch
        for channel, node_id in enumerate(self._ids):
            table[P.TPDO1_BASE + node_id] = functools.partial(self._on_tpdo, channel)
            table[P.HEARTBEAT_BASE + node_id] = functools.partial(self._on_heartbeat, channel)
            table[P.EMCY_BASE + node_id] = _ignore
        table[P.SYNC_COB_ID] = self._on_sync

    def _set_up(self, channel: int) -> None:
        """Heartbeat time, mapping check, calibration, NMT start of one node."""
        cfg = self.config
        node_id = self._ids[channel]
        store = self.store
        try:
            if cfg.heartbeat_ms is not None:
                store.download(
                    channel, P.IDX_HEARTBEAT_TIME, 0, struct.pack("<H", cfg.heartbeat_ms)
                )
            if cfg.check_mapping:
                self._check_mapping(channel)
            if cfg.read_calibration:
                self._read_calibration(channel)
        except (DeviceError, DriverConfigError) as error:
            if cfg.require_all_nodes:
                raise
            logger.warning("node %d: set-up failed, starting OFFLINE: %s", node_id, error)
            self._uncalibrated[channel] = (
                cfg.read_calibration and self.calibrations[channel] is None
            )
            self._assembly.states[channel] = ChannelState.OFFLINE
            self._emit(EventKind.OFFLINE, channel, f"set-up failed: {error}")
            return
        if cfg.start_nodes:
            self._supervisor.started(channel, _monotonic())
            self._nmt(P.NMT_CMD_START, node_id)

    def _check_mapping(self, channel: int) -> None:
        store = self.store
        node_id = self._ids[channel]
        count = store.upload(channel, P.IDX_TPDO1_MAP, 0)[:1]
        entries = tuple(
            struct.unpack("<I", store.upload(channel, P.IDX_TPDO1_MAP, sub)[:4])[0]
            for sub in range(1, (count[0] if count else 0) + 1)
        )
        kind = store.upload(channel, P.IDX_TPDO1_COMM, 2)[:1]
        if entries != P.TPDO1_MAPPING or kind != bytes([P.TPDO1_TRANSMISSION_TYPE]):
            raise DriverConfigError(
                f"node {node_id}: TPDO1 mapping {[hex(e) for e in entries]} / transmission type "
                f"{kind.hex()} differ from the profile's {[hex(e) for e in P.TPDO1_MAPPING]} / 01"
            )

    def _read_calibration(self, channel: int) -> None:
        calibration = self.store.read(channel)
        self.calibrations[channel] = calibration
        self._uncalibrated[channel] = False
        self._emit(EventKind.CALIBRATION, channel, "", calibration)

    def _nmt(self, command: int, node_id: int) -> None:
        try:
            self._network.send_message(P.NMT_COB_ID, bytes([command, node_id]))
        except (can.CanError, RuntimeError) as error:
            logger.warning("node %d: NMT 0x%02X not sent: %s", node_id, command, error)

    # ---------------------------------------------------------------- receive path
    def _on_tpdo(self, channel: int, data: bytearray, arrival: float) -> None:
        # nine times per cycle: _hand_off, _want_calibration and _finish are written out here
        # for the usual answer, which closes nothing and changes no state
        closed: list[ClosedCycle] = []
        with self._lock:
            news = self._assembly.answer(channel, data, arrival, closed)
            if closed:
                self._delivery.acquire()  # `_hand_off`
        if news is None:  # malformed: counted by the assembly, nothing else to do
            return
        if news is not QUIET:
            late_news, back_online = news
            if late_news:
                self._emit(EventKind.LATE, channel, late_news)
            if back_online:
                self._emit(EventKind.ONLINE, channel, "answering again")
        if self._uncalibrated[channel]:
            self._want_calibration(channel, arrival)
        if closed:
            self._finish(closed)

    def _want_calibration(self, channel: int, now: float) -> None:
        """A node that answers but whose calibration was never read (its set-up SDO failed,
        e.g. on a stalled machine): ask the worker to read it, at most once a second."""
        if self._uncalibrated[channel] and now - self._calibration_asked[channel] > 1.0:
            self._calibration_asked[channel] = now
            self._queue_job(channel, True)

    def _on_heartbeat(self, channel: int, data: bytearray, arrival: float) -> None:
        verdict = self._supervisor.heartbeat(channel, data, arrival)
        if verdict is HeartbeatVerdict.MALFORMED:
            return
        self._want_calibration(channel, arrival)
        if verdict is HeartbeatVerdict.BOOTED:
            self._emit(EventKind.BOOT, channel, "boot-up message")
            self._queue_job(channel, True)
        elif verdict is HeartbeatVerdict.NOT_RUNNING:
            # Not running although it should: it may have rebooted without us seeing it.
            self._queue_job(channel, False)

    def _on_sync(self, data: bytearray, arrival: float) -> None:
        if self.config.sync_producer:
            self._counts.foreign_sync += 1
            return
        closed: list[ClosedCycle] = []
        with self._lock:
            self._assembly.sync(data, arrival, closed)
            self._wake.notify_all()
            self._hand_off(closed)
        self._finish(closed)

    # ---------------------------------------------------------------- delivery
    def _hand_off(self, closed: list[ClosedCycle]) -> None:
        """Under the lock: reserve the delivery turn, so samples leave in SYNC order."""
        if closed:
            self._delivery.acquire()

    def _finish(self, closed: list[ClosedCycle]) -> None:
        """Deliver closed cycles' samples and events (outside the lock, turn reserved)."""
        if not closed:
            return
        try:
            for sample, offline_now in closed:
                for channel in offline_now:
                    self._emit(EventKind.OFFLINE, channel, self._assembly.offline_detail)
                self._deliver(sample)
        finally:
            self._delivery.release()

    def _deliver(self, sample: Sample) -> None:
        self._queue_sample(sample)
        if self._on_sample is not None:
            try:
                self._on_sample(sample)
            except Exception:
                self._counts.internal_errors += 1
                logger.exception("CANopen source: on_sample callback failed")

    def _emit(
        self, kind: EventKind, channel: int, detail: str, calibration: Calibration | None = None
    ) -> None:
        event = SourceEvent(kind, channel, self._ids[channel], _monotonic(), detail, calibration)
        logger.info("node %d (channel %d): %s %s", event.node_id, channel, kind.value, detail)
        self._events.put(event)
        if self._on_event is not None:
            try:
                self._on_event(event)
            except Exception:
                self._counts.internal_errors += 1
                logger.exception("CANopen source: on_event callback failed")

    # ---------------------------------------------------------------- threads
    def _produce(self) -> None:
        """Producer mode: SYNC at the configured rate; backstop closing; heartbeats."""
        cfg = self.config
        period = cfg.period_s
        counter = 0
        next_t = _monotonic()
        next_clock_sync = next_t + 1.0
        sync = can.Message(arbitration_id=P.SYNC_COB_ID, is_extended_id=False, data=b"")
        closed: list[ClosedCycle] = []
        while not self._stop.is_set():
            now = _monotonic()
            if now >= next_clock_sync:  # follow steps of the wall clock the time stamps use
                self._clock_offset = time.time() - _monotonic()
                next_clock_sync = now + 1.0
            closed.clear()
            with self._lock:
                # Normally the receive thread closes cycles by arrival time; this is the
                # backstop for a bus on which nothing arrives any more.
                self._assembly.close_ready(now - self._grace, closed)
                head_deadline = self._assembly.first_deadline() + self._grace
                if now >= next_t:
                    behind = int((now - next_t) / period)
                    if behind:  # woke up too late: skip the lost slots, never burst
                        self._counts.overruns += behind
                        next_t += behind * period
                    if cfg.sync_counter_max:
                        counter = counter % cfg.sync_counter_max + 1
                    self._assembly.open_cycle(counter, now, closed)
                    next_t += period
                    send = True
                else:
                    send = False
                self._hand_off(closed)
            self._finish(closed)
            if send:
                sync.data = bytearray([counter]) if cfg.sync_counter_max else bytearray()
                sync.dlc = len(sync.data)
                try:
                    with self._network.send_lock:
                        self._bus.send(sync)
                except (can.CanError, ValueError) as error:
                    self._counts.sync_send_errors += 1
                    logger.debug("SYNC not sent: %s", error)
                self._check_heartbeats(now - self._grace)
                continue
            self._stop.wait(max(0.0, min(next_t, head_deadline) - _monotonic()))

    def _supervise(self) -> None:
        """Follower mode: the backstop closing of cycles; watch the heartbeats."""
        tick = 0.05
        grace = self._grace
        closed: list[ClosedCycle] = []
        next_clock_sync = _monotonic() + 1.0
        while not self._stop.is_set():
            closed.clear()
            with self._lock:
                now = _monotonic()
                if now >= next_clock_sync:
                    self._clock_offset = time.time() - now
                    next_clock_sync = now + 1.0
                self._assembly.close_ready(now - grace, closed)
                if not closed:
                    # no open cycle: inf, so the tick
                    wake = self._assembly.first_deadline() + grace - now
                    self._wake.wait(min(max(wake, 0.0), tick))
                self._hand_off(closed)
            self._finish(closed)
            self._check_heartbeats(_monotonic() - grace)

    def _check_heartbeats(self, now: float) -> None:
        """OFFLINE for every node whose heartbeat stopped (once per loss, see NodeSupervisor)."""
        timeout = self._supervisor.timeout_s
        if timeout is None:  # not supervised: spare the scheduler the lock
            return
        with self._lock:
            lost = [c for c in self._supervisor.lost(now) if self._assembly.set_offline(c)]
        for channel in lost:
            self._emit(EventKind.OFFLINE, channel, f"no heartbeat for {timeout:g} s")

    def _queue_job(self, channel: int, reread: bool) -> None:
        job = (channel, reread)
        if job in self._pending_jobs:
            return
        self._pending_jobs.add(job)
        try:
            self._jobs.put_nowait(job)
        except queue.Full:
            self._pending_jobs.discard(job)
            logger.warning("channel %d: re-initialisation queue full", channel)

    def _work(self) -> None:
        """Worker: after a boot-up, re-read calibration and start the node (SDO may block)."""
        while True:
            job = self._jobs.get()
            if job is None or self._stop.is_set():
                return
            self._pending_jobs.discard(job)
            channel, reread = job
            node_id = self._ids[channel]
            if reread and self.config.read_calibration:
                try:
                    self._read_calibration(channel)
                except (DeviceError, DriverConfigError) as error:
                    logger.warning("node %d: calibration not re-read: %s", node_id, error)
                    self._emit(EventKind.CALIBRATION_FAILED, channel, str(error))
                    continue
            if self.config.start_nodes and not self._stop.is_set():
                self._nmt(P.NMT_CMD_START, node_id)


def _network_on(bus: can.BusABC, listener: can.Listener) -> Any:
    """A canopen network on ``bus`` whose only listener is the source's receive path."""
    network: Any = cast(Any, canopen.Network(bus))
    network.NOTIFIER_CYCLE = 0.05
    network.listeners = [listener]  # replaces canopen's MessageListener
    return network


def _ignore(data: bytearray, arrival: float) -> None:
    """EMCY and other frames the source does not act on."""
