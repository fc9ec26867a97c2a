"""The simulated rig as a process of its own: ``accelgw simulate``.

Simulated CANopen accelerometer nodes (drivers.simulated_node) serve the raw outputs of a
seeded flight (fdir.scenario) on any python-can interface, so that a gateway in another
process (``accelgw run``, a test, candump) finds a rig on the bus as it would find the bench.
Between processes on one host without SocketCAN, python-can's ``udp_multicast`` interface
joins them; this module sends it with a hop limit of 0 by default, so its datagrams are looped
back inside the host and never reach a network.

The rig produces no SYNC: it follows the SYNC of whoever produces it (the daemon). The flight
advances one sample per SYNC from the first SYNC that an OPERATIONAL node sees, the same sample
for every node: a node that was silent (``--fault silent:...``) or rebooted comes back with the
current sample, not where it left off. Faults on the sensors (scale, bias, stuck) are part of
the scenario; a silent node is a rig fault (no TPDO, heartbeat or SDO answers until it ends).
"""

from __future__ import annotations

import contextlib
import logging
import math
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import can
import numpy as np

from drivers import device_profile as P
from drivers.can_bus import open_bus
from drivers.lifecycle import Lifecycle
from drivers.simulated_node import SimulatedRig
from fdir import Scenario, SensorArray
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.presets import DEFAULT_PRESET
from fdir.scenario import Fault

__all__ = [
    "DEFAULT_CHANNELS",
    "FAULT_SYNTAX",
    "RigSimulation",
    "Silence",
    "SimulationConfig",
    "SimulationReport",
    "build_scenario",
    "bus_options",
    "flight_profile",
    "parse_fault",
    "run_simulation",
]

logger = logging.getLogger(__name__)

#: The channel each interface uses when none is given.
DEFAULT_CHANNELS: dict[str, str] = {
    "virtual": "accelgw",
    # python-can's own default group (UdpMulticastBus.DEFAULT_GROUP_IPv6)
    "udp_multicast": "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173",
    "socketcan": "vcan0",
}
#: python-can's default UDP port of the udp_multicast interface.
UDP_DEFAULT_PORT = 43113

#: The ``--fault`` forms, for help texts and error messages.
FAULT_SYNTAX = (
    "scale:SENSOR:T:SIZE[:T_END], bias:SENSOR:T:SIZE[:T_END], stuck:SENSOR:T[:T_END], "
    "silent:NODE:T[:T_END]"
)
_SENSOR_FAULTS = ("scale", "bias", "stuck")

_DURATION_LIMITS = (10.0, 3600.0)
_RATE_LIMITS = (10.0, 1000.0)
#: Bound on the flight's samples (memory: the scenario keeps every raw output).
_MAX_SAMPLES = 720_000


@dataclass(frozen=True)
class Silence:
    """A node that stops answering at ``start`` (flight seconds) and resumes at ``end``.

    ``node`` is a node ID (int) or the label of the sensor whose node it is.
    """

    node: int | str
    start: float
    end: float = math.inf


def _number(kind: str, what: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"fault {kind} {what}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"fault {kind} {what}: {text!r} is not finite")
    return value


def parse_fault(text: str) -> Fault | Silence:
    """One ``--fault`` option: a scenario fault on a sensor, or a silent node.

    Forms (times in flight seconds, sizes relative for scale and in m/s^2 for bias):
    ``scale:S1:6:0.005`` (a 0.5 % scale-factor step on S1 from 6 s), ``bias:x:10:0.02:20``,
    ``stuck:z':40``, ``silent:3:12:15`` (node 3 silent from 12 s to 15 s; a sensor label
    names its node).

    Raises
    ------
    ValueError
        One line naming the part of the option that is wrong, its value and what is allowed.
    """
    parts = text.split(":")
    kind = parts[0]
    if kind not in (*_SENSOR_FAULTS, "silent"):
        raise ValueError(f"fault: {text!r}: kind {kind!r} is not one of {FAULT_SYNTAX}")
    fields = parts[1:]
    sized = kind in ("scale", "bias")
    least = 3 if sized else 2
    if not least <= len(fields) <= least + 1:
        raise ValueError(f"fault: {text!r} has {len(fields)} fields after {kind}; {FAULT_SYNTAX}")
    target = fields[0]
    if not target:
        raise ValueError(f"fault {kind}: {text!r} names no sensor or node")
    start = _number(kind, "start", fields[1])
    if start < 0.0:
        raise ValueError(f"fault {kind} start: {start!r} s must be >= 0")
    end = _number(kind, "end", fields[least]) if len(fields) > least else math.inf
    if end <= start:
        raise ValueError(f"fault {kind} end: {end!r} s must be after start {start!r} s")
    if kind == "silent":
        node: int | str = int(target) if target.isdigit() else target
        return Silence(node, start, end)
    if kind == "stuck":
        return Fault.stuck(target, start, end=end)
    size = _number(kind, "size", fields[2])
    if kind == "scale":
        if not -0.5 < size < 0.5:
            raise ValueError(f"fault scale size: {size!r} outside (-0.5, 0.5) (relative)")
        return Fault.scale_step(target, start, size, end)
    if not abs(size) <= 10.0 * GRAVITY:
        raise ValueError(f"fault bias size: {size!r} m/s^2 outside [-98.1, 98.1]")
    return Fault.bias_step(target, start, size, end)


@dataclass(frozen=True)
class SimulationConfig:
    """What ``accelgw simulate`` runs: bus, layout, flight, faults and the nodes' memory.

    Attributes
    ----------
    interface, channel : str
        python-can interface and channel; "" picks the interface's default channel.
    port : int
        udp_multicast only: the UDP port (a distinct port keeps separate rigs apart).
    hop_limit : int
        udp_multicast only: the IP hop limit; 0 keeps the traffic inside this host.
    layout : str
        Preset layout name.
    duration_s, rate_hz : float
        Length of the flight and its sample rate (one sample per SYNC).
    seed : int
        Seed of the flight and its noise.
    faults : tuple of str
        ``--fault`` options (see :func:`parse_fault`).
    nvm_dir : str or None
        Directory of the nodes' non-volatile memory; None: a temporary one, removed at exit.
    loop : bool
        Repeat the flight (and its faults) instead of stopping at its end.
    node_ids : tuple of int
        Node ID of each sensor, in layout order; 1..n when empty.
    """

    interface: str = "udp_multicast"
    channel: str = ""
    port: int = UDP_DEFAULT_PORT
    hop_limit: int = 0
    layout: str = DEFAULT_PRESET
    duration_s: float = 60.0
    rate_hz: float = 200.0
    seed: int = 2026
    faults: tuple[str, ...] = ()
    nvm_dir: str | None = None
    loop: bool = False
    node_ids: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not self.interface:
            raise ValueError("interface: empty (virtual, udp_multicast, socketcan, ...)")
        low, high = _DURATION_LIMITS
        if not low <= self.duration_s <= high:
            raise ValueError(f"duration: {self.duration_s!r} s outside [{low:g}, {high:g}]")
        low, high = _RATE_LIMITS
        if not low <= self.rate_hz <= high:
            raise ValueError(f"rate: {self.rate_hz!r} Hz outside [{low:g}, {high:g}]")
        samples = self.duration_s * self.rate_hz
        if samples > _MAX_SAMPLES:
            raise ValueError(
                f"duration: {self.duration_s:g} s at {self.rate_hz:g} Hz is {samples:.0f} "
                f"samples, at most {_MAX_SAMPLES}"
            )
        if self.seed < 0:
            raise ValueError(f"seed: {self.seed!r} must be >= 0")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"port: {self.port!r} outside [1, 65535]")
        if not 0 <= self.hop_limit <= 255:
            raise ValueError(f"hop_limit: {self.hop_limit!r} outside [0, 255]")
        for text in self.faults:
            parse_fault(text)

    @property
    def bus_channel(self) -> str:
        """The channel opened: the given one, else the interface's default."""
        return self.channel or DEFAULT_CHANNELS.get(self.interface, "")


def bus_options(
    interface: str, *, port: int = UDP_DEFAULT_PORT, hop_limit: int = 0
) -> dict[str, Any]:
    """Keyword arguments of ``can.Bus`` for ``interface`` beyond interface and channel.

    For udp_multicast: the port and the hop limit (0 by default: host-local). Every other
    interface takes none. The same options let a gateway in another process meet the rig.
    """
    if interface == "udp_multicast":
        return {"port": port, "hop_limit": hop_limit}
    return {}


def flight_profile(duration_s: float) -> FlightProfile:
    """The demo's short, busy flight: a 2 g burn along +x and lateral pulses on y and z.

    Every axis is excited, so a scale-factor error on any sensor is observable, and so are
    the scale errors of the sensors an eq. 6 recalibration takes for its reference (it waits
    until the window has seen them: `fdir.selfcal`, "reference observed"); the lateral pulses
    of 1.5-2 m/s^2 are what a translation manoeuvre gives.
    """
    d = duration_s
    segments = [
        Segment("burn", 2.0, d - 6.0, (1.0, 0.0, 0.0), 2.0 * GRAVITY, lateral=0.03, ramp=1.0),
        Segment("translation", 0.20 * d, 0.1 * d, (0.0, 1.0, 0.0), 2.0, ramp=0.3),
        Segment("translation", 0.35 * d, 0.1 * d, (0.0, 0.0, 1.0), 2.0, ramp=0.3),
        Segment("translation", 0.50 * d, 0.1 * d, (0.0, -1.0, 0.0), 1.5, ramp=0.3),
        Segment("translation", 0.65 * d, 0.1 * d, (0.0, 0.0, -1.0), 1.5, ramp=0.3),
    ]
    return FlightProfile(segments, d)


def build_scenario(array: SensorArray, config: SimulationConfig) -> Scenario:
    """The flight of ``config`` through ``array`` with its sensor faults."""
    faults = [f for f in map(parse_fault, config.faults) if isinstance(f, Fault)]
    return Scenario(
        array,
        seed=config.seed,
        rate_hz=config.rate_hz,
        profile=flight_profile(config.duration_s),
        faults=faults,
    )


def _silences(
    config: SimulationConfig, array: SensorArray, node_ids: Sequence[int]
) -> list[tuple[int, int, bool]]:
    """The silent-node faults as (sample index, channel, silent) switches, in order."""
    n_samples = math.floor(config.duration_s * config.rate_hz + 1e-9)
    switches: list[tuple[int, int, bool]] = []
    for fault in map(parse_fault, config.faults):
        if not isinstance(fault, Silence):
            continue
        if isinstance(fault.node, int):
            if fault.node not in node_ids:
                raise ValueError(
                    f"fault silent node: {fault.node} is not a node of the rig "
                    f"({', '.join(map(str, node_ids))})"
                )
            channel = list(node_ids).index(fault.node)
        else:
            if fault.node not in array.labels:
                raise ValueError(
                    f"fault silent node: {fault.node!r} is neither a node ID nor a sensor of "
                    f"{array.name} ({', '.join(array.labels)})"
                )
            channel = array.labels.index(fault.node)
        begin = math.ceil(fault.start * config.rate_hz - 1e-9)
        if begin >= n_samples:
            raise ValueError(
                f"fault silent start: {fault.start!r} s is not before the end of the "
                f"{config.duration_s:g} s flight"
            )
        switches.append((begin, channel, True))
        if math.isfinite(fault.end) and fault.end < config.duration_s:
            switches.append((math.ceil(fault.end * config.rate_hz - 1e-9), channel, False))
        elif config.loop:  # the next round of the flight starts with every node answering
            switches.append((n_samples, channel, False))
    switches.sort()
    return switches


@dataclass
class SimulationReport:
    """What a run of the rig did.

    Attributes
    ----------
    syncs : int
        SYNC frames followed since the flight began.
    rounds : int
        Complete rounds of the flight (with ``loop``).
    served : list of int
        TPDO answers per channel.
    silences : int
        Silent-node switches applied.
    finished : bool
        True when the flight reached its end (without ``loop``).
    """

    syncs: int = 0
    rounds: int = 0
    served: list[int] = field(default_factory=list)
    silences: int = 0
    finished: bool = False


class RigSimulation(Lifecycle):
    """The rig of ``config`` on its bus, following the SYNC of the bus's producer.

    Parameters
    ----------
    config : SimulationConfig
    bus : can.BusABC, optional
        A bus to use (not shut down on close); by default one is opened from the config.

    Attributes
    ----------
    array, scenario, node_ids, nvm_dir, report
    finished : threading.Event
        Set when the flight reached its end (never with ``loop``).
    """

    def __init__(self, config: SimulationConfig, bus: can.BusABC | None = None) -> None:
        self.config = config
        self.array = SensorArray.preset(config.layout)
        n = self.array.n
        ids = config.node_ids or tuple(range(1, n + 1))
        if len(ids) != n:
            raise ValueError(
                f"node_ids: {len(ids)} given, the layout {self.array.name} has {n} sensors"
            )
        self.node_ids: tuple[int, ...] = P.check_node_ids(list(ids))
        self._switches = _silences(config, self.array, self.node_ids)
        self.scenario = build_scenario(self.array, config)
        self._raw = self.scenario.raw
        self._n_samples = len(self.scenario)
        self.report = SimulationReport(served=[0] * n)
        self.finished = threading.Event()
        self._index = -1  # sample of the SYNC being answered; -1: flight not begun
        self._round_start = 0
        self._next_switch = 0
        self._started = False
        self._stack = contextlib.ExitStack()
        try:
            if config.nvm_dir is None:
                temporary = tempfile.TemporaryDirectory(prefix="accelgw-simulate-")
                self.nvm_dir = Path(self._stack.enter_context(temporary))
            else:
                self.nvm_dir = Path(config.nvm_dir)
                self.nvm_dir.mkdir(parents=True, exist_ok=True)
            if bus is None:
                bus = self._open_bus()
                self._stack.callback(bus.shutdown)
            self.rig = SimulatedRig(
                bus, self._stream, node_ids=self.node_ids, store_dir=self.nvm_dir, history=16
            )
            self._stack.callback(self.rig.close)
            # subscribed before the nodes: on every SYNC the flight advances before any node
            # answers, in the same notifier thread, so every node serves the same sample
            self.rig.network.subscribe(P.SYNC_COB_ID, self._on_sync)
        except BaseException:
            self._stack.close()
            raise

    def _open_bus(self) -> can.BusABC:
        config = self.config
        options = bus_options(config.interface, port=config.port, hop_limit=config.hop_limit)
        try:
            return open_bus(
                config.interface, config.bus_channel, receive_own_messages=False, **options
            )
        except NotImplementedError:  # python-can's answer to an unknown interface name
            raise ValueError(
                f"interface: {config.interface!r} is not a python-can interface "
                "(udp_multicast, socketcan, virtual, ...)"
            ) from None

    # ---------------------------------------------------------------- life cycle
    def start(self) -> RigSimulation:
        """Boot the nodes."""
        if not self._started:
            self._started = True
            self.rig.start()
        return self

    def close(self) -> None:
        """Stop the nodes and release the bus and the temporary memory. Safe to call twice."""
        self._stack.close()

    @property
    def n_samples(self) -> int:
        """Samples in one round of the flight."""
        return self._n_samples

    # ---------------------------------------------------------------- bus callbacks
    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) > 1:
            return  # not a SYNC (CiA 301: DLC 0 or 1); the nodes ignore it too
        if self._index < 0 and not any(n.nmt_state == "OPERATIONAL" for n in self.rig.nodes):
            return  # nobody answers yet: the flight has not begun
        self._index += 1
        self.report.syncs += 1
        position = self._index - self._round_start
        if position >= self._n_samples:
            # the switches at the round's end (a silence that lasts the round) come first
            self._switch_until(self._n_samples)
            if not self.config.loop:
                if not self.finished.is_set():
                    self.report.finished = True
                    self.finished.set()
                return
            self._round_start += self._n_samples
            self._next_switch = 0
            self.report.rounds += 1
            position = 0
        self._switch_until(position)

    def _switch_until(self, position: int) -> None:
        """Silence or resume every node whose switch is due at ``position`` of the round.

        Done here, before the nodes see this SYNC, so a silence begins exactly at its sample.
        It changes the network's SYNC subscriptions while the network walks them; that is safe
        because this callback is the first subscriber and never leaves: a silenced node is
        removed from a later place of the list (nothing is skipped) and a resumed one is
        appended (it answers this SYNC).
        """
        switches = self._switches
        while self._next_switch < len(switches) and switches[self._next_switch][0] <= position:
            _, channel, silent = switches[self._next_switch]
            self._next_switch += 1
            node = self.rig.nodes[channel]
            if silent:
                node.silence()
                logger.info("node %d silent at sample %d", node.node_id, position)
            else:
                node.resume()
                logger.info("node %d answering again at sample %d", node.node_id, position)
            self.report.silences += 1

    def _stream(self, channel: int, k: int) -> float:
        # k (the node's own count of answers) is not used: every node serves the flight's
        # present sample, so a node back from silence or a reboot is in step with the others
        position = min(max(self._index - self._round_start, 0), self._n_samples - 1)
        self.report.served[channel] += 1
        return float(self._raw[position, channel])


def run_simulation(
    config: SimulationConfig, out: TextIO, stop: threading.Event
) -> SimulationReport:
    """Run the rig until ``stop`` is set or the flight ends; one line when ready, one at the end.

    ``stop`` is set by the caller (the command's SIGINT/SIGTERM handler, a test).
    """
    with RigSimulation(config) as simulation:
        array = simulation.array
        ids = simulation.node_ids
        faults = ", ".join(config.faults) or "none"
        extra = ""
        if config.interface == "udp_multicast":
            extra = f" port {config.port} hop limit {config.hop_limit}"
        print(
            f"accelgw simulate: ready: {len(ids)} nodes (IDs {ids[0]}..{ids[-1]}) on "
            f"{config.interface} channel {config.bus_channel!r}{extra}; layout {array.name}, "
            f"{simulation.n_samples} samples of a {config.duration_s:g} s flight at "
            f"{config.rate_hz:g} Hz (one per SYNC){' looped' if config.loop else ''}, "
            f"seed {config.seed}; faults: {faults}; node memory {simulation.nvm_dir}",
            file=out,
            flush=True,
        )
        while not stop.is_set() and not simulation.finished.is_set():
            stop.wait(0.2)
        report = simulation.report
    served = np.asarray(report.served)
    print(
        f"accelgw simulate: {'flight finished' if report.finished else 'stopped'} after "
        f"{report.syncs} SYNC ({report.rounds} full rounds); answers per node "
        f"{int(served.min()) if served.size else 0}..{int(served.max()) if served.size else 0}",
        file=out,
        flush=True,
    )
    return report
