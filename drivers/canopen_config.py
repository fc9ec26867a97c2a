"""What the CANopen source can be told: node IDs, SYNC, deadline, supervision, queues, SDO.

Every value is checked when the record is made, with a one-line refusal naming the field, the
value and its limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from drivers import device_profile as P
from drivers.errors import DriverConfigError

__all__ = ["SourceConfig"]


@dataclass(frozen=True)
class SourceConfig:
    """Everything the CANopen source can be told.

    Attributes
    ----------
    node_ids : tuple of int
        Node ID of each channel, channel 0 first.
    sync_rate_hz : float
        SYNC rate in producer mode; the expected rate in follower mode.
    sync_producer : bool
        True: send SYNC. False: follow an external SYNC producer.
    sync_counter_max : int
        SYNC counter overflow value (2..240); 0 sends SYNC without a counter, so answers
        cannot be matched to their SYNC (late ones are then caught only by timing).
    deadline_s : float or None
        Time after the SYNC by which answers must be in; two periods when None. It may exceed
        the period: answers are matched to their SYNC by the counter echo, so several cycles
        can be open at once (samples still come out in SYNC order).
    offline_after_misses : int
        Consecutive absent cycles that make a channel OFFLINE.
    heartbeat_ms : int or None
        Producer heartbeat time written to every node (0x1017) at start; None leaves it.
    heartbeat_timeout_s : float or None
        Heartbeat silence that makes a channel OFFLINE; 3 heartbeat periods when None and
        heartbeat_ms is set, otherwise no heartbeat supervision.
    read_calibration : bool
        Read scale factor and bias of every node at start and after every boot-up.
    check_mapping : bool
        Verify at start that each node's TPDO1 has the profile's mapping and transmission type.
    start_nodes : bool
        Send NMT start to the nodes at start and after their boot-up.
    require_all_nodes : bool
        Make :meth:`CanopenSource.start` fail when a node does not answer; otherwise such a
        node begins OFFLINE and is picked up when it boots.
    sample_queue : int
        Bound of the sample queue.
    event_queue : int
        Bound of the event queue.
    sdo_timeout_s, sdo_attempts :
        SDO answer timeout and attempts (see drivers.sdo_store).
    bus_recover_after : int
        Receive errors in a row after which the source tries to recover the interface (see
        :func:`recover_interface`); further attempts follow with a backoff doubling from
        50 ms to 2 s while the errors go on.
    """

    node_ids: tuple[int, ...] = P.DEFAULT_NODE_IDS
    sync_rate_hz: float = 200.0
    sync_producer: bool = True
    sync_counter_max: int = 240
    deadline_s: float | None = None
    offline_after_misses: int = 20
    heartbeat_ms: int | None = 100
    heartbeat_timeout_s: float | None = None
    read_calibration: bool = True
    check_mapping: bool = True
    start_nodes: bool = True
    require_all_nodes: bool = False
    sample_queue: int = 64
    event_queue: int = 256
    sdo_timeout_s: float = 0.1
    sdo_attempts: int = 3
    bus_recover_after: int = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "node_ids", P.check_node_ids(list(self.node_ids)))
        _in_range("sync_rate_hz", self.sync_rate_hz, 0.1, 2000.0)
        if self.sync_counter_max != 0:
            _in_range("sync_counter_max", self.sync_counter_max, 2, 240, integer=True)
        if self.deadline_s is not None:
            _in_range("deadline_s", self.deadline_s, 1e-4, 10.0)
        _in_range("offline_after_misses", self.offline_after_misses, 1, 1_000_000, integer=True)
        if self.heartbeat_ms is not None:
            _in_range("heartbeat_ms", self.heartbeat_ms, 0, 65535, integer=True)
        if self.heartbeat_timeout_s is not None:
            _in_range("heartbeat_timeout_s", self.heartbeat_timeout_s, 0.001, 3600.0)
        _in_range("sample_queue", self.sample_queue, 1, 1_000_000, integer=True)
        _in_range("event_queue", self.event_queue, 1, 1_000_000, integer=True)
        _in_range("sdo_timeout_s", self.sdo_timeout_s, 0.001, 10.0)
        _in_range("sdo_attempts", self.sdo_attempts, 1, 10, integer=True)
        _in_range("bus_recover_after", self.bus_recover_after, 1, 1000, integer=True)
        if self.sync_counter_max and self.max_open_cycles > self.sync_counter_max // 2:
            raise DriverConfigError(
                f"deadline_s: value {self.deadline_s!r} keeps {self.max_open_cycles} SYNC "
                f"cycles open; at most {self.sync_counter_max // 2} with sync_counter_max "
                f"{self.sync_counter_max} at {self.sync_rate_hz:g} Hz"
            )

    @property
    def period_s(self) -> float:
        """SYNC period."""
        return 1.0 / self.sync_rate_hz

    @property
    def deadline(self) -> float:
        """The effective deadline after the SYNC (two periods when not given).

        Without a SYNC counter answers cannot be matched to their SYNC, so a cycle must close
        before the next SYNC: the deadline is then at most one period.
        """
        deadline = self.deadline_s if self.deadline_s is not None else 2.0 * self.period_s
        return deadline if self.sync_counter_max else min(deadline, self.period_s)

    @property
    def close_grace_s(self) -> float:
        """How long past its deadline a cycle waits for the receive thread to catch up.

        Deadlines are judged on the frames' arrival time stamps, so a cycle normally closes
        when the receive thread handles the first frame that arrived after its deadline (or
        when it is complete). Only when nothing at all arrives does the scheduler close it,
        ``close_grace_s`` after the deadline: max(deadline, 50 ms).
        """
        return max(self.deadline, 0.05)

    @property
    def max_open_cycles(self) -> int:
        """How many SYNC cycles can be collecting answers at once."""
        if not self.sync_counter_max:
            return 1
        return math.ceil((self.deadline + self.close_grace_s) / self.period_s - 1e-9) + 1

    @property
    def heartbeat_timeout(self) -> float | None:
        """The effective heartbeat timeout (None: not supervised)."""
        if self.heartbeat_timeout_s is not None:
            return self.heartbeat_timeout_s
        if self.heartbeat_ms:
            return 3.0 * self.heartbeat_ms / 1000.0
        return None


def _in_range(name: str, value: Any, low: float, high: float, *, integer: bool = False) -> None:
    kind = int if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kind):
        raise DriverConfigError(
            f"{name}: expected {'an integer' if integer else 'a number'}, got {value!r}"
        )
    if not low <= value <= high:
        raise DriverConfigError(f"{name}: value {value!r} outside [{low}, {high}]")
