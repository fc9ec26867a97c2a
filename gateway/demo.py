"""The main job on an embedded default: a simulated rig, the CANopen source and the FDIR pipeline.

Nine simulated CANopen accelerometer nodes (drivers.simulated_node) serve the raw outputs of a
seeded flight (fdir.scenario) on a python-can virtual bus; the gateway side reads them with the
CANopen source exactly as it would read a bench rig, runs `fdir.Pipeline` on every sample,
prints the module's health as it goes, and writes every accepted new scale factor into the
device's object dictionary by SDO (read back and stored).

The flight is short and busy on purpose: a 2 g burn along +x with translation pulses on y and z
(so every axis is excited), a 0.5 % scale-factor step on one skew sensor and a stuck sensor.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from typing import TextIO

import can
import numpy as np

from dbc import SCALE_EVENT, Codec
from drivers.canopen_source import CanopenSource, SourceConfig
from drivers.errors import DriverConfigError, DriverError
from drivers.simulated_node import SimulatedRig
from fdir import Pipeline, Scenario, SensorArray
from fdir.estimate import Estimate, Event
from fdir.profile import GRAVITY, FlightProfile, Segment
from fdir.scenario import Fault
from fdir.selfcal import SelfCalibration
from gateway.publisher import Publisher

logger = logging.getLogger(__name__)

#: One character per health state, for the status column.
STATUS_MARK = {
    "OK": ".",
    "SUSPECT": "s",
    "FAILED": "F",
    "CALIBRATING": "C",
    "EXCLUDED": "X",
    "OFFLINE": "o",
}


#: The answer deadline the demo would like: the simulated nodes are threads of this process on
#: a possibly busy machine, so it is generous (answers are matched to their SYNC by the counter
#: echo anyway): this many seconds, or this many SYNC periods when that is shorter.
ANSWER_DEADLINE_S = 0.25
ANSWER_DEADLINE_PERIODS = 50


def answer_deadline_s(sync_hz: float) -> float:
    """The answer deadline the demo gives the CANopen source at a SYNC rate of ``sync_hz``.

    A deadline longer than the SYNC period keeps several cycles collecting answers at once,
    and `SourceConfig` refuses more open cycles than half the SYNC counter range. The wish
    (``ANSWER_DEADLINE_S`` or ``ANSWER_DEADLINE_PERIODS`` periods, the shorter) is shortened
    one period at a time until `SourceConfig` accepts it: the source's own check is the only
    rule, so every rate the demo accepts gives a source that starts.

    Parameters
    ----------
    sync_hz : float
        SYNC rate, Hz (the flight's sample rate times the speed).

    Returns
    -------
    float
        Deadline after the SYNC, seconds: at least one SYNC period.

    Raises
    ------
    ValueError
        When the source refuses even a one-period deadline at this rate (the message names
        the SYNC rate and the source's limit).
    """
    period = 1.0 / sync_hz
    deadline = min(ANSWER_DEADLINE_S, ANSWER_DEADLINE_PERIODS * period)
    while True:
        try:
            SourceConfig(sync_rate_hz=sync_hz, deadline_s=deadline)
        except DriverConfigError as error:
            if deadline <= period:
                raise ValueError(f"speed: SYNC rate {sync_hz:g} Hz: {error}") from None
            deadline = max(period, deadline - period)
            continue
        return deadline


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs: layout, flight length, bus speed and the injected faults."""

    layout: str = "seed-9"
    duration_s: float = 60.0
    rate_hz: float = 200.0
    speed: float = 2.0
    seed: int = 2026
    #: sensors of the injected faults; by default the (n-3)-th and (n-4)-th (S1 and z' on seed-9)
    scale_fault_sensor: str | None = None
    scale_fault_size: float = 5e-3
    scale_fault_at_s: float = 6.0
    stuck_sensor: str | None = None
    stuck_at_s: float = 40.0
    print_every_s: float = 2.0
    channel: str = "accelgw-demo"

    def __post_init__(self) -> None:
        if not 10.0 <= self.duration_s <= 3600.0:
            raise ValueError(f"duration: {self.duration_s!r} s outside [10, 3600]")
        if not 0.1 <= self.speed <= 10.0:
            raise ValueError(f"speed: {self.speed!r} outside [0.1, 10] (times real time)")
        if not 10.0 <= self.rate_hz * self.speed <= 2000.0:
            raise ValueError(
                f"speed: SYNC rate {self.rate_hz * self.speed:g} Hz outside [10, 2000] Hz"
            )
        # the source checks the deadline the run will give it: refused here, not mid-start
        answer_deadline_s(self.rate_hz * self.speed)


def fault_sensors(array: SensorArray, config: DemoConfig) -> tuple[str, str]:
    """Labels of the scale-faulted and the stuck sensor."""
    scale = config.scale_fault_sensor or array.labels[array.n - 3]
    stuck = config.stuck_sensor or array.labels[array.n - 4]
    for field_name, label in (("scale_fault_sensor", scale), ("stuck_sensor", stuck)):
        if label not in array.labels:
            raise ValueError(f"{field_name}: {label!r} is not a sensor of {array.name}")
    return scale, stuck


def demo_flight(array: SensorArray, config: DemoConfig) -> Scenario:
    """The demo's flight: a burn along +x, lateral pulses, two injected faults."""
    scale_sensor, stuck_sensor = fault_sensors(array, config)
    d = config.duration_s
    segments = [
        Segment("burn", 2.0, d - 6.0, (1.0, 0.0, 0.0), 2.0 * GRAVITY, lateral=0.03, ramp=1.0),
        Segment("translation", 0.20 * d, 0.1 * d, (0.0, 1.0, 0.0), 0.4, ramp=0.3),
        Segment("translation", 0.35 * d, 0.1 * d, (0.0, 0.0, 1.0), 0.4, ramp=0.3),
        Segment("translation", 0.50 * d, 0.1 * d, (0.0, -1.0, 0.0), 0.3, ramp=0.3),
        Segment("translation", 0.65 * d, 0.1 * d, (0.0, 0.0, -1.0), 0.3, ramp=0.3),
    ]
    faults = [
        Fault.scale_step(scale_sensor, config.scale_fault_at_s, config.scale_fault_size),
        Fault.stuck(stuck_sensor, config.stuck_at_s),
    ]
    return Scenario(
        array,
        seed=config.seed,
        rate_hz=config.rate_hz,
        profile=FlightProfile(segments, d),
        faults=faults,
    )


@dataclass
class DemoReport:
    """What the run produced, for the summary and the tests."""

    samples: int = 0
    complete: int = 0
    valid: int = 0
    events: list[Event] = field(default_factory=list)
    device_writes: list[tuple[int, float, float]] = field(default_factory=list)
    force_errors: list[float] = field(default_factory=list)
    final_status: tuple[str, ...] = ()
    final_mode: str = ""
    published: dict[str, int] = field(default_factory=dict)
    scale_frames: list[dict[str, object]] = field(default_factory=list)
    publish_errors: int = 0

    @property
    def force_rms(self) -> float:
        e = np.asarray(self.force_errors)
        return float(np.sqrt(np.mean(e**2))) if e.size else math.nan


class _BusMonitor(can.Listener):
    """A third station on the bus: counts the gateway's frames and decodes them with the DBC.

    Memory stays bounded: counts per message, and the decoded scale-factor events only.
    """

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.names = {codec.frame_id(m.name): m.name for m in codec.database.messages}
        self.counts: Counter[str] = Counter()
        self.scale_frames: list[dict[str, object]] = []

    def on_message_received(self, msg: can.Message) -> None:
        name = self.names.get(msg.arbitration_id)
        if name is None:
            return  # SYNC, TPDO, SDO, heartbeat: the nodes' traffic
        self.counts[name] += 1
        if name == SCALE_EVENT:
            self.scale_frames.append(dict(self.codec.decode(msg.arbitration_id, msg.data)))


class _Printer:
    """The demo's screen: a header, one status line every few seconds, every event."""

    def __init__(self, out: TextIO, array: SensorArray) -> None:
        self.out = out
        self.labels = array.labels

    def line(self, text: str = "") -> None:
        print(text, file=self.out, flush=True)

    def header(self) -> None:
        cols = " ".join(f"{label:>3}" for label in self.labels)
        self.line(f"{'t [s]':>7}  {'mode':<10} {'|f| m/s^2':>10} {'err mm/s^2':>10}  {cols}")

    def status(self, est: Estimate, error: float) -> None:
        marks = " ".join(f"{STATUS_MARK.get(s, '?'):>3}" for s in est.status)
        force = float(np.linalg.norm(est.specific_force))
        self.line(f"{est.t:7.1f}  {est.mode:<10} {force:10.3f} {1e3 * error:10.3f}  {marks}")

    def event(self, ev: Event) -> None:
        who = self.labels[ev.sensor] if ev.sensor >= 0 else "module"
        extra = []
        if ev.fault:
            extra.append(f"fault {ev.fault}")
        if not math.isnan(ev.old) and not math.isnan(ev.new):
            extra.append(f"K {ev.old:.6f} -> {ev.new:.6f}")
        if not math.isnan(ev.confidence):
            extra.append(f"confidence {ev.confidence:.4f}")
        if ev.detail:
            extra.append(ev.detail)
        text = "; ".join(extra)
        self.line(f"{ev.t:7.2f}  event {ev.kind:<12} {who:<6} {text}".rstrip())


def run_demo(config: DemoConfig, out: TextIO) -> DemoReport:
    """Run the demo; print to ``out``; return what happened."""
    array = SensorArray.preset(config.layout)
    scale_sensor, stuck_sensor = fault_sensors(array, config)
    scenario = demo_flight(array, config)
    screen = _Printer(out, array)
    n_samples = len(scenario)
    raw = scenario.raw

    def stream(channel: int, k: int) -> float:
        # the node's k-th answered SYNC carries sample k of the flight (held at the end)
        return float(raw[min(k, n_samples - 1), channel])

    sync_hz = config.rate_hz * config.speed
    screen.line(
        f"accelgw demo: layout {array.name} ({' '.join(array.labels)}), {n_samples} samples "
        f"of a {config.duration_s:g} s flight at {config.rate_hz:g} Hz"
    )
    screen.line(
        f"  bus: python-can virtual channel {config.channel!r}, {array.n} simulated CANopen "
        f"nodes, SYNC {sync_hz:g} Hz ({config.speed:g}x real time)"
    )
    screen.line(
        f"  injected: {100 * config.scale_fault_size:.2g} % scale step on "
        f"{scale_sensor} at {config.scale_fault_at_s:g} s, "
        f"{stuck_sensor} stuck at {config.stuck_at_s:g} s"
    )
    screen.line("  status: . OK  s SUSPECT  F FAILED  C CALIBRATING  X EXCLUDED  o OFFLINE")
    screen.line()

    report = DemoReport()
    source_config = SourceConfig(
        node_ids=tuple(range(1, array.n + 1)),
        sync_rate_hz=sync_hz,
        deadline_s=answer_deadline_s(sync_hz),
        # bounded, but deep enough for the stalls of a busy machine (10 s at 200 Hz)
        sample_queue=2048,
    )
    # the nodes' non-volatile memory ("store" 0x1010) lives in a directory of the run's own
    nvm = tempfile.TemporaryDirectory(prefix="accelgw-demo-")
    rig = SimulatedRig.on_virtual_bus(
        config.channel, stream, node_ids=range(1, array.n + 1), store_dir=nvm.name
    )

    def connect() -> can.BusABC:
        bus: can.BusABC = can.Bus(
            interface="virtual",
            channel=config.channel,
            receive_own_messages=False,
            ignore_config=True,
        )
        return bus

    codec = Codec()
    monitor = _BusMonitor(codec)
    source = CanopenSource(connect(), source_config, own_bus=True)
    with contextlib.ExitStack() as stack:
        stack.enter_context(nvm)
        stack.enter_context(rig)
        stack.enter_context(source)
        publish_bus = stack.enter_context(connect())
        monitor_bus = stack.enter_context(connect())
        notifier = can.Notifier(monitor_bus, [monitor], timeout=0.05)
        stack.callback(notifier.stop)
        publisher = Publisher(codec, publish_bus)
        calibration = source.store.read_all()
        kh = np.array([c.scale for c in calibration])
        pipeline = Pipeline(
            array,
            kh,
            noise_sigma=2e-3,
            rate_hz=config.rate_hz,
            recovery=SelfCalibration(),
        )
        screen.line(f"  device scale factors read by SDO: {', '.join(f'{k:g}' for k in kh)}")
        screen.line()
        screen.header()
        next_print = 0.0
        for _ in itertools.count():
            sample = source.read(timeout=1.0)
            if sample is None:
                break
            k = sample.seq
            if k >= n_samples:
                break
            report.samples += 1
            report.complete += int(sample.complete)
            t = k / config.rate_hz
            est = pipeline.step(t, np.asarray(sample.raw), np.asarray(sample.present))
            publisher.publish(est)
            truth = scenario.specific_force[k]
            if est.valid:
                report.valid += 1
                report.force_errors.append(float(np.linalg.norm(est.specific_force - truth)))
            for ev in est.events:
                report.events.append(ev)
                screen.event(ev)
                if ev.kind == "recalibrated" and ev.sensor >= 0:
                    node = source.node_ids[ev.sensor]
                    try:
                        stored = source.store.write(ev.sensor, scale=float(ev.new))
                    except DriverError as failure:  # reported, and the run goes on
                        screen.line(f"{'':7}  SDO: node {node}: write failed: {failure}")
                        continue
                    report.device_writes.append((ev.sensor, float(ev.new), stored.scale))
                    screen.line(
                        f"{'':7}  SDO: node {node} scale factor {stored.scale:.6f} "
                        "written, read back and stored"
                    )
            if t >= next_print:
                shown = float(np.linalg.norm(est.specific_force - truth)) if est.valid else math.nan
                screen.status(est, shown)
                next_print += config.print_every_s
        report.final_status = tuple(pipeline.status)
        report.final_mode = pipeline.mode
        counters = source.counters()
        report.publish_errors = publisher.send_errors + publisher.encode_errors
    report.published = dict(monitor.counts)
    report.scale_frames = list(monitor.scale_frames)

    screen.line()
    screen.line(
        f"samples {report.samples} (complete {report.complete}), valid estimates {report.valid}; "
        f"late {sum(counters.late)}, missing {sum(counters.missing)}, "
        f"malformed {sum(counters.malformed)}, dropped by a slow consumer "
        f"{counters.samples_dropped}"
    )
    screen.line(
        f"specific force error RMS over valid samples: {1e3 * report.force_rms:.3f} mm/s^2 "
        f"(noise sigma 2 mm/s^2 per sensor)"
    )
    published = ", ".join(f"{name} {count}" for name, count in sorted(report.published.items()))
    screen.line(
        f"published (decoded by a bus monitor with dbc/accelgw.dbc): {published}; "
        f"errors {report.publish_errors}"
    )
    for frame in report.scale_frames:
        screen.line("  ScaleFactorEvent " + " ".join(f"{k}={v}" for k, v in frame.items()))
    true_k = scenario.scale_factors * (1.0 + scenario.scale_error)
    for sensor, new, written in report.device_writes:
        label = array.labels[sensor]
        fault_gain = 1.0 + config.scale_fault_size if label == scale_sensor else 1.0
        truth_k = float(true_k[sensor]) * fault_gain
        screen.line(
            f"device write {label}: K {written:.6f} (true {truth_k:.6f}, "
            f"error {1e6 * (new / truth_k - 1.0):+.0f} ppm)"
        )
    screen.line(
        f"final mode {report.final_mode}: "
        + " ".join(
            f"{label}={status}"
            for label, status in zip(array.labels, report.final_status, strict=True)
        )
    )
    return report
