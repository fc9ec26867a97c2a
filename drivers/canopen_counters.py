"""The CANopen source's counters: the record it reports and the tally its threads keep.

The record joins four sets of counts kept by four parts: the sample queue's (common to every
source, :class:`drivers.source.SourceCounters`), the cycle assembly's answers and cycles, the
heartbeat supervisor's boots and bad heartbeats, and the bus side's own (error frames,
receive errors, SYNC, queue of events).
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.assembly import AssemblyCounters
from drivers.source import SourceCounters
from drivers.supervision import NodeSupervisor

__all__ = ["CanopenCounters", "CanopenTally"]


@dataclass(frozen=True, slots=True)
class CanopenCounters(SourceCounters):
    """Counters since start, after the common ``samples`` and ``samples_dropped``.

    Per-channel tuples have shape (n_channels,).

    Attributes
    ----------
    received : accepted answers.
    late : well-formed answers that came after their cycle closed (or echoed another SYNC).
    missing : cycles in which the channel was absent.
    malformed : answers with a wrong DLC, a non-finite value, or a SYNC echo without SYNC.
    device_fault : answers with the device's fault bit set (channel absent).
    unawaited : answers before their deadline to a cycle that had already closed without
        waiting for them (the channel was OFFLINE, or the cycle was closed early to make room
        for newer ones): not in a sample; an OFFLINE channel is ONLINE again with it.
    duplicate : further answers to a SYNC the channel has already answered, whether its
        cycle is still open or already closed (a station repeating the node's TPDOs).
    boots : boot-up messages.
    heartbeat_errors : heartbeats with a wrong DLC.
    cycles, complete : cycles closed, and those with every channel present.
    error_frames, bus_errors : CAN error frames seen, receive errors of the interface.
    bus_error_episodes : runs of receive errors (a run ends with the next frame received).
    bus_recoveries : attempts to recover the interface (flush or reopen) during such runs.
    foreign_sync : SYNC frames from someone else while producing SYNC ourselves.
    bad_sync : SYNC frames with DLC > 1.
    sync_send_errors : SYNC frames the interface refused.
    overruns : SYNC slots skipped because the scheduler woke up too late.
    events_dropped : events dropped from the bounded event queue.
    internal_errors : exceptions caught in the receive path (should stay 0).
    """

    received: tuple[int, ...]
    late: tuple[int, ...]
    missing: tuple[int, ...]
    malformed: tuple[int, ...]
    device_fault: tuple[int, ...]
    unawaited: tuple[int, ...]
    duplicate: tuple[int, ...]
    boots: tuple[int, ...]
    heartbeat_errors: tuple[int, ...]
    cycles: int
    complete: int
    error_frames: int
    bus_errors: int
    bus_error_episodes: int
    bus_recoveries: int
    foreign_sync: int
    bad_sync: int
    sync_send_errors: int
    overruns: int
    events_dropped: int
    internal_errors: int


@dataclass
class CanopenTally:
    """The counts only the CANopen source's own threads keep (each field has one writer)."""

    error_frames: int = 0
    bus_errors: int = 0
    bus_error_episodes: int = 0
    bus_recoveries: int = 0
    foreign_sync: int = 0
    sync_send_errors: int = 0
    overruns: int = 0
    internal_errors: int = 0

    def snapshot(
        self,
        queue: SourceCounters,
        assembly: AssemblyCounters,
        supervisor: NodeSupervisor,
        events_dropped: int,
    ) -> CanopenCounters:
        """One record of everything, from the other parts' counts and this tally."""
        return CanopenCounters(
            samples=queue.samples,
            samples_dropped=queue.samples_dropped,
            received=assembly.received,
            late=assembly.late,
            missing=assembly.missing,
            malformed=assembly.malformed,
            device_fault=assembly.device_fault,
            unawaited=assembly.unawaited,
            duplicate=assembly.duplicate,
            boots=tuple(supervisor.boots),
            heartbeat_errors=tuple(supervisor.heartbeat_errors),
            cycles=assembly.cycles,
            complete=assembly.complete,
            error_frames=self.error_frames,
            bus_errors=self.bus_errors,
            bus_error_episodes=self.bus_error_episodes,
            bus_recoveries=self.bus_recoveries,
            foreign_sync=self.foreign_sync,
            bad_sync=assembly.bad_sync,
            sync_send_errors=self.sync_send_errors,
            overruns=self.overruns,
            events_dropped=events_dropped,
            internal_errors=self.internal_errors,
        )
