"""Cycle assembly: SYNC and TPDO1 frames in, one nine-channel sample per SYNC out.

A pure state machine: no threads, no bus, no clock of its own. Time comes in with every frame
(its arrival time stamp, on any clock as long as it is the same for every frame), so the live
CANopen source (:mod:`drivers.canopen_source`, which calls it under its lock) and an offline
replay of a recorded log (``accelgw replay``) build the same samples from the same frames.

The rules, per SYNC cycle:

1. a SYNC opens a cycle; its counter byte (1..240, CiA 301) or none at all names it;
2. a TPDO1 answer ``<raw REAL32, status, SYNC echo>`` is filed in the open cycle whose counter
   it echoes when it arrives by that cycle's deadline, is well formed and finite, and has the
   device's fault bit clear;
3. a cycle closes when every channel that is not OFFLINE has answered, when a frame arrives
   after its deadline, or when room is needed for a newer cycle; its sample has NaN and
   ``present`` False for every channel without an answer;
4. a channel absent from ``offline_after_misses`` closed cycles in a row goes OFFLINE; it is
   ONLINE again with its next answer that is on time. An answer after the deadline never
   changes the state, and says LATE once per episode (an episode ends after
   ``offline_after_misses`` on-time answers in a row); a second answer to the same SYNC is a
   duplicate, whether its cycle is still open or closed already.

Two ways in: :meth:`CycleAssembler.feed` takes raw frames (CAN ID, payload, time) and returns
the samples they close, with the channel notices in :attr:`CycleAssembler.notices`; the CANopen
source uses the per-frame methods (:meth:`~CycleAssembler.open_cycle`,
:meth:`~CycleAssembler.sync`, :meth:`~CycleAssembler.answer`,
:meth:`~CycleAssembler.close_ready`), which append closed cycles to a list the caller
delivers outside its lock.

```python
assembler = CycleAssembler(node_ids=range(1, 10), deadline_s=0.01)
for can_id, data, t in frames:
    for sample in assembler.feed(can_id, data, t):
        ...
samples = assembler.finish()          # the cycles still open when the frames end
```
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

from drivers import device_profile as P
from drivers.errors import DriverConfigError
from drivers.sample import Sample

__all__ = [
    "CIA_COUNTER_MAX",
    "QUIET",
    "AssemblyCounters",
    "ChannelNotice",
    "ChannelState",
    "ClosedCycle",
    "CycleAssembler",
    "EventKind",
]

_NAN = float("nan")
_TPDO_SIZE = P.TPDO1.size
_unpack_tpdo = P.TPDO1.unpack
_isfinite = math.isfinite

#: Largest SYNC counter overflow value (CiA 301, object 0x1019).
CIA_COUNTER_MAX = 240


class ChannelState(enum.Enum):
    """Supervision state of one channel."""

    ONLINE = "online"
    OFFLINE = "offline"


class EventKind(enum.Enum):
    """What happened to a channel (the assembly reports OFFLINE, ONLINE and LATE)."""

    BOOT = "boot"  # boot-up message seen
    CALIBRATION = "calibration"  # calibration read (start or after boot); see .calibration
    CALIBRATION_FAILED = "calibration-failed"  # could not read it; see .detail
    OFFLINE = "offline"
    ONLINE = "online"
    LATE = "late"  # answers arrive after the deadline (once per episode of late answers)


@dataclass(frozen=True, slots=True)
class ChannelNotice:
    """A change of a channel seen by the assembly (for :meth:`CycleAssembler.feed` users).

    Attributes
    ----------
    kind : EventKind
        OFFLINE, ONLINE or LATE.
    channel : int
        Channel index.
    t : float
        Time of the frame that caused it, on the frames' clock.
    detail : str
        Why, in words.
    """

    kind: EventKind
    channel: int
    t: float
    detail: str


@dataclass(frozen=True, slots=True)
class AssemblyCounters:
    """Counters of the assembly since it was made. Per-channel tuples have shape (n,).

    Attributes
    ----------
    received : accepted answers.
    late : well-formed answers that came after their cycle closed (or echoed another SYNC).
    missing : cycles in which the channel was absent.
    malformed : answers with a wrong DLC, a non-finite value, or a SYNC echo without SYNC.
    device_fault : answers with the device's fault bit set (channel absent).
    unawaited : on-time answers to a cycle that had already closed without waiting for them.
    duplicate : further answers to a SYNC the channel has already answered.
    cycles, complete : cycles closed, and those with every channel present.
    bad_sync : SYNC frames with DLC > 1 (ignored).
    """

    received: tuple[int, ...]
    late: tuple[int, ...]
    missing: tuple[int, ...]
    malformed: tuple[int, ...]
    device_fault: tuple[int, ...]
    unawaited: tuple[int, ...]
    duplicate: tuple[int, ...]
    cycles: int
    complete: int
    bad_sync: int


#: A closed cycle as the per-frame methods hand it out: its sample and the channels that went
#: OFFLINE when it closed.
ClosedCycle = tuple[Sample, list[int]]

#: What :meth:`CycleAssembler.answer` returns when the answer changed no channel's state (always
#: this one object, so a caller may test it with ``is``).
QUIET: tuple[str, bool] = ("", False)


class _Cycle:
    """One SYNC's answers being collected."""

    __slots__ = ("counter", "deadline_t", "expected", "got", "present", "raw", "seq", "status", "t")

    def __init__(
        self, seq: int, counter: int, t: float, deadline_t: float, n: int, expected: int
    ) -> None:
        self.seq = seq
        self.counter = counter
        self.t = t
        self.deadline_t = deadline_t
        self.raw: list[float] = [_NAN] * n
        self.present: list[bool] = [False] * n
        self.status: list[int] = [0] * n
        self.got = 0
        self.expected = expected


class CycleAssembler:
    """Samples from SYNC and TPDO1 frames, by the counter echo and the deadline.

    Parameters
    ----------
    node_ids : iterable of int
        Node ID of each channel, channel 0 first (1..127, distinct).
    deadline_s : float
        Time after the SYNC by which answers must be in (> 0).
    offline_after_misses : int
        Consecutive absent cycles that make a channel OFFLINE (>= 1).
    max_open_cycles : int
        How many cycles may collect answers at once (>= 1); opening one more closes the oldest.
    counter_max : int
        The SYNC counter overflow value expected at first (0: SYNC without a counter). A SYNC
        seen by :meth:`sync` sets it: none for a SYNC without counter, 240 for one with.

    Attributes
    ----------
    states : list of ChannelState
        Supervision state of every channel (the owner may set it, see :meth:`set_offline`).
    notices : list of ChannelNotice
        What :meth:`feed` and :meth:`finish` saw happen to channels, oldest first; the caller
        may clear it.
    """

    def __init__(
        self,
        node_ids: Iterable[int],
        *,
        deadline_s: float,
        offline_after_misses: int = 20,
        max_open_cycles: int = 4,
        counter_max: int = CIA_COUNTER_MAX,
    ) -> None:
        ids = P.check_node_ids(list(node_ids))
        if not (isinstance(deadline_s, int | float) and 0.0 < deadline_s < math.inf):
            raise DriverConfigError(f"deadline_s: value {deadline_s!r} must be finite and > 0")
        for name, value, low in (
            ("offline_after_misses", offline_after_misses, 1),
            ("max_open_cycles", max_open_cycles, 1),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise DriverConfigError(f"{name}: value {value!r} must be an integer >= {low}")
        if isinstance(counter_max, bool) or not (
            isinstance(counter_max, int) and 0 <= counter_max <= CIA_COUNTER_MAX
        ):
            raise DriverConfigError(
                f"counter_max: value {counter_max!r} outside 0..{CIA_COUNTER_MAX}"
            )
        n = len(ids)
        self.node_ids: tuple[int, ...] = ids
        self.n = n
        self.deadline_s = float(deadline_s)
        self.offline_after_misses = offline_after_misses
        self.max_open_cycles = max_open_cycles
        self.counter_max = counter_max
        # the open cycles, oldest first, and the same by SYNC counter
        self._cycles: deque[_Cycle] = deque()
        self._by_counter: dict[int, _Cycle] = {}
        # closed cycles by SYNC counter, until the counter is sent again
        self._recent: dict[int, _Cycle] = {}
        self._seq = -1
        self.states: list[ChannelState] = [ChannelState.ONLINE] * n
        self._misses = [0] * n
        # LATE said and not yet offline_after_misses answers on time in a row since
        self._late_reported = [False] * n
        self._on_time = [0] * n
        self.received = [0] * n
        self.late = [0] * n
        self.missing = [0] * n
        self.malformed = [0] * n
        self.device_fault = [0] * n
        self.unawaited = [0] * n
        self.duplicate = [0] * n
        self.cycles = 0
        self.complete = 0
        self.bad_sync = 0
        self.notices: list[ChannelNotice] = []
        self._tpdo_channel = {P.TPDO1_BASE + node_id: k for k, node_id in enumerate(ids)}

    # ---------------------------------------------------------------- frames in, samples out
    def feed(self, can_id: int, data: bytes | bytearray, t: float) -> list[Sample]:
        """One frame of the bus: the samples it closes (often none), oldest first.

        SYNC (0x080) and the nodes' TPDO1 (0x180 + node ID) count; every other frame is
        ignored. Frames must come in arrival order. Channel notices go to :attr:`notices`.
        """
        closed: list[ClosedCycle] = []
        if can_id == P.SYNC_COB_ID:
            self.sync(data, t, closed)
        else:
            channel = self._tpdo_channel.get(can_id)
            if channel is None:
                return []
            news = self.answer(channel, data, t, closed)
            if news is None:
                return []
            late_detail, back_online = news
            if late_detail:
                self.notices.append(ChannelNotice(EventKind.LATE, channel, t, late_detail))
            if back_online:
                self.notices.append(ChannelNotice(EventKind.ONLINE, channel, t, "answering again"))
        return self._samples_of(closed, t)

    def finish(self, t: float = math.inf) -> list[Sample]:
        """Close every cycle still open (the frames have ended); their samples, oldest first."""
        closed: list[ClosedCycle] = []
        self.close_all(closed)
        return self._samples_of(closed, t)

    def _samples_of(self, closed: list[ClosedCycle], t: float) -> list[Sample]:
        samples = []
        for sample, offline_now in closed:
            for channel in offline_now:
                self.notices.append(
                    ChannelNotice(EventKind.OFFLINE, channel, t, self.offline_detail)
                )
            samples.append(sample)
        return samples

    @property
    def offline_detail(self) -> str:
        """The words of an OFFLINE notice caused by misses."""
        return f"absent for {self.offline_after_misses} cycles"

    def counters(self) -> AssemblyCounters:
        """A snapshot of the counters."""
        return AssemblyCounters(
            received=tuple(self.received),
            late=tuple(self.late),
            missing=tuple(self.missing),
            malformed=tuple(self.malformed),
            device_fault=tuple(self.device_fault),
            unawaited=tuple(self.unawaited),
            duplicate=tuple(self.duplicate),
            cycles=self.cycles,
            complete=self.complete,
            bad_sync=self.bad_sync,
        )

    @property
    def open_cycles(self) -> int:
        """Cycles collecting answers now."""
        return len(self._cycles)

    def first_deadline(self) -> float:
        """Deadline of the oldest open cycle (inf when none is open)."""
        return self._cycles[0].deadline_t if self._cycles else math.inf

    # ---------------------------------------------------------------- per-frame methods
    def sync(self, data: bytes | bytearray, t: float, out: list[ClosedCycle]) -> None:
        """A SYNC seen on the bus (follower): opens its cycle, closing what must close first.

        A SYNC whose counter is still open (the producer restarted its count) closes every open
        cycle; one more than ``max_open_cycles`` closes the oldest; a change between SYNC with
        and without counter closes them all. A SYNC with DLC > 1 is counted and ignored.
        """
        if len(data) > 1:
            self.bad_sync += 1
            return
        counter = data[0] if data else 0
        if counter == 0:
            # No counter: answers cannot be told apart, so one cycle at a time.
            self.counter_max = 0
            self.close_all(out)
        else:
            if self.counter_max == 0:  # the cycle of a SYNC without counter ends here
                self.close_all(out)
            self.counter_max = CIA_COUNTER_MAX
            stale = self._by_counter.get(counter)
            if stale is not None or len(self._cycles) >= self.max_open_cycles:
                self.close_all(out, keep=0 if stale else self.max_open_cycles - 1)
        self._open(counter, t)
        self.close_ready(t, out)

    def open_cycle(self, counter: int, t: float, out: list[ClosedCycle]) -> None:
        """A SYNC we send ourselves (producer): open its cycle, closing the oldest if full."""
        if len(self._cycles) >= self.max_open_cycles:
            self.close_all(out, keep=self.max_open_cycles - 1)
        self._open(counter, t)

    def answer(
        self, channel: int, data: bytes | bytearray, t: float, out: list[ClosedCycle]
    ) -> tuple[str, bool] | None:
        """A TPDO1 of ``channel`` arrived at ``t``: file it, count it, close what is due.

        Returns
        -------
        (str, bool) or None
            The detail of a LATE notice ("" when none is due), and whether the channel came
            back ONLINE with this answer; None when the payload is malformed (wrong DLC or a
            value that is not finite: counted, nothing else happens, nothing closes).
        """
        if len(data) != _TPDO_SIZE:
            self.malformed[channel] += 1
            return None
        value, status, echo = _unpack_tpdo(data)
        if not _isfinite(value):
            self.malformed[channel] += 1
            return None
        back_online = False
        late_detail = ""
        cycle = self._by_counter.get(echo)
        # A cycle can close before its deadline (complete), so an answer that finds no open
        # cycle is judged against the record of the closed one with its counter.
        seen = cycle if cycle is not None else self._recent.get(echo)
        if seen is not None and seen.present[channel]:
            self.duplicate[channel] += 1  # the same answer again (a repeating station)
        elif seen is None or cycle is None or t > seen.deadline_t:
            late_detail, back_online = self._outside_open_cycle(channel, echo, seen, t)
        elif status & P.STATUS_FAULT:
            self.device_fault[channel] += 1
        else:
            self.received[channel] += 1
            cycle.raw[channel] = value
            cycle.present[channel] = True
            cycle.status[channel] = status
            cycle.got += 1
            self._on_time[channel] += 1
            if self._on_time[channel] >= self.offline_after_misses:
                self._late_reported[channel] = False  # the late episode is over
            if self.states[channel] is ChannelState.OFFLINE:
                back_online = self.mark_online(channel)
                cycle.expected += 1
        # Frames arrive in order: nothing later can still be on time for a cycle whose deadline
        # is before this frame's arrival. (The test is close_ready's own, made here first
        # because most answers close nothing.)
        cycles = self._cycles
        if cycles:
            head = cycles[0]
            if head.got >= head.expected or t >= head.deadline_t:
                self.close_ready(t, out)
        if late_detail or back_online:
            return late_detail, back_online
        return QUIET

    def _outside_open_cycle(
        self, channel: int, echo: int, seen: _Cycle | None, t: float
    ) -> tuple[str, bool]:
        """An answer for no open cycle, or past its deadline: malformed, unawaited or late.

        Returns the detail of a LATE notice ("" when none is due) and whether the channel came
        back ONLINE.
        """
        if seen is None and (echo > self.counter_max or (echo == 0) != (self.counter_max == 0)):
            self.malformed[channel] += 1  # echo of a counter never sent
            return QUIET
        if seen is not None and t <= seen.deadline_t:
            # On time, but its cycle closed without waiting for it (it was OFFLINE, or the
            # cycle was closed early to make room): await it from now on.
            self.unawaited[channel] += 1
            if self.states[channel] is ChannelState.OFFLINE:
                return "", self.mark_online(channel)
            return QUIET
        self.late[channel] += 1
        self._on_time[channel] = 0
        if seen is None or self._late_reported[channel]:
            return QUIET
        # Really late: it stays in its state (no ONLINE/OFFLINE flapping for a node that is
        # late every cycle), and says so once per episode.
        self._late_reported[channel] = True
        return f"answer {t - seen.t:.3g} s after its SYNC; deadline {self.deadline_s:g} s", False

    def close_ready(self, now: float, out: list[ClosedCycle]) -> None:
        """Close, oldest first, every cycle that is complete or whose deadline is before ``now``."""
        cycles = self._cycles
        while cycles:
            head = cycles[0]
            if head.got < head.expected and now < head.deadline_t:
                return
            out.append(self._close(cycles.popleft()))

    def close_all(self, out: list[ClosedCycle], keep: int = 0) -> None:
        """Close the oldest open cycles until ``keep`` are left."""
        while len(self._cycles) > keep:
            out.append(self._close(self._cycles.popleft()))

    def set_offline(self, channel: int) -> bool:
        """Make an ONLINE channel OFFLINE (heartbeat lost, set-up failed); True if it was ONLINE."""
        if self.states[channel] is ChannelState.ONLINE:
            self.states[channel] = ChannelState.OFFLINE
            return True
        return False

    def mark_online(self, channel: int) -> bool:
        """Make a channel ONLINE with its misses forgotten; returns True."""
        self.states[channel] = ChannelState.ONLINE
        self._misses[channel] = 0
        return True

    # ---------------------------------------------------------------- cycles
    def _open(self, counter: int, t: float) -> None:
        self._seq += 1
        expected = self.states.count(ChannelState.ONLINE)
        cycle = _Cycle(self._seq, counter, t, t + self.deadline_s, self.n, expected)
        self._cycles.append(cycle)
        self._by_counter[counter] = cycle
        self._recent.pop(counter, None)  # the counter is reused: the old cycle is history

    def _close(self, cycle: _Cycle) -> ClosedCycle:
        """Close one cycle (already removed from the deque): misses, OFFLINE, its sample."""
        if self._by_counter.get(cycle.counter) is cycle:
            del self._by_counter[cycle.counter]
            self._recent[cycle.counter] = cycle  # answers after closing: duplicate or late
        self.cycles += 1
        present = cycle.present
        offline_now: list[int] = []
        threshold = self.offline_after_misses
        misses = self._misses
        states = self.states
        for channel in range(self.n):
            if present[channel]:
                misses[channel] = 0
            else:
                self.missing[channel] += 1
                misses[channel] += 1
                if misses[channel] >= threshold and states[channel] is ChannelState.ONLINE:
                    states[channel] = ChannelState.OFFLINE
                    offline_now.append(channel)
        if cycle.got == self.n:
            self.complete += 1
        # consistent by construction (`answer` files finite values with their flags)
        sample = Sample.unchecked(
            cycle.t, tuple(cycle.raw), tuple(present), cycle.seq, tuple(cycle.status)
        )
        return sample, offline_now
