"""Heartbeat and NMT supervision of the CANopen nodes, pure: heartbeats and times in, verdicts out.

Each node sends a one-byte heartbeat (its NMT state) every ``heartbeat_ms``. The supervisor
remembers when each was last seen and in which state, and tells its caller what the
heartbeat means: nothing to do, a boot-up (re-read the node's calibration and start it), or a
node that is not running although it should (start it again, at most once a second, since it
may have rebooted unseen). :meth:`NodeSupervisor.lost` names the nodes whose heartbeat has
stopped, once per loss. Times are the caller's monotonic clock; nothing here reads a clock,
starts a thread or touches the bus.
"""

from __future__ import annotations

import enum
import math

from drivers import device_profile as P
from drivers.errors import DriverConfigError

__all__ = ["HeartbeatVerdict", "NodeSupervisor"]

_NMT_NAMES = {
    P.NMT_BOOTUP: "BOOT-UP",
    P.NMT_STOPPED: "STOPPED",
    P.NMT_OPERATIONAL: "OPERATIONAL",
    P.NMT_PRE_OPERATIONAL: "PRE-OPERATIONAL",
}

#: Least time between two NMT starts of a node that reports it is not running.
RESTART_INTERVAL_S = 1.0


class HeartbeatVerdict(enum.Enum):
    """What one heartbeat asks the source to do."""

    MALFORMED = "malformed"  # wrong length: counted, otherwise ignored
    ALIVE = "alive"  # nothing to do
    BOOTED = "booted"  # boot-up: re-read the node's calibration and start it
    NOT_RUNNING = "not running"  # pre-operational or stopped: start it again


class NodeSupervisor:
    """Last heartbeat, NMT state and restart requests of ``n`` nodes.

    Not thread-safe on its own: the CANopen source feeds heartbeats from its receive thread
    and asks :meth:`lost` from its scheduler; each channel's entries are single writes.

    Parameters
    ----------
    n : int
        Number of nodes (channels), >= 1.
    timeout_s : float or None
        Heartbeat silence after which a node counts as lost; None: no heartbeat supervision.
    restart_nodes : bool
        Whether a node found not running should be started again.
    """

    def __init__(self, n: int, *, timeout_s: float | None, restart_nodes: bool) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise DriverConfigError(f"n: value {n!r} must be an integer >= 1")
        if timeout_s is not None and not 0.0 < timeout_s < math.inf:
            raise DriverConfigError(f"timeout_s: value {timeout_s!r} must be > 0 and finite")
        self.timeout_s = timeout_s
        self._restart_nodes = restart_nodes
        self._last_seen = [0.0] * n
        self._state = [-1] * n
        self._lost = [False] * n
        self._restart_asked = [0.0] * n
        self.boots = [0] * n
        self.heartbeat_errors = [0] * n

    def begin(self, now: float) -> None:
        """Start the clocks: every node counts as just seen and just started."""
        n = len(self._last_seen)
        self._last_seen = [now] * n
        self._restart_asked = [now] * n
        self._lost = [False] * n

    def started(self, channel: int, now: float) -> None:
        """The source has just sent this node an NMT start."""
        self._restart_asked[channel] = now

    def heartbeat(self, channel: int, data: bytes | bytearray, now: float) -> HeartbeatVerdict:
        """A heartbeat of ``channel``'s node arrived at ``now``: what it asks for."""
        if len(data) != 1:
            self.heartbeat_errors[channel] += 1
            return HeartbeatVerdict.MALFORMED
        state = data[0] & 0x7F
        self._last_seen[channel] = now
        self._state[channel] = state
        self._lost[channel] = False
        if state == P.NMT_BOOTUP:
            self.boots[channel] += 1
            self._restart_asked[channel] = now
            return HeartbeatVerdict.BOOTED
        if (
            self._restart_nodes
            and state in (P.NMT_PRE_OPERATIONAL, P.NMT_STOPPED)
            and now - self._restart_asked[channel] > RESTART_INTERVAL_S
        ):
            self._restart_asked[channel] = now
            return HeartbeatVerdict.NOT_RUNNING
        return HeartbeatVerdict.ALIVE

    def lost(self, now: float) -> list[int]:
        """Channels whose heartbeat has been silent longer than the timeout, newly so.

        Edge-triggered: a node is named once per loss, and again only after a heartbeat of
        it has been seen and then lost anew. Empty when heartbeats are not supervised.
        """
        timeout = self.timeout_s
        if timeout is None:
            return []
        newly = []
        for channel, last in enumerate(self._last_seen):
            if not self._lost[channel] and now - last > timeout:
                self._lost[channel] = True
                newly.append(channel)
        return newly

    def node_states(self) -> tuple[str | None, ...]:
        """NMT state of every node from its last heartbeat ("OPERATIONAL", ...; None: none yet)."""
        return tuple(
            None if state < 0 else _NMT_NAMES.get(state, f"0x{state:02X}") for state in self._state
        )
