"""The main job on an embedded default: a simulated rig and the gateway service on one bus.

Nine simulated CANopen accelerometer nodes (drivers.simulated_node) serve the raw outputs of a
seeded flight (fdir.scenario) on a python-can virtual bus; the gateway is the same
`gateway.service.GatewayService` that ``accelgw run`` runs, with its journal and control
socket in a temporary directory. The demo prints the module's health as it goes, the device
writes of accepted scale factors (journalled, read back, stored), and the answers to an
operator's ``status``, ``recalibrate`` and ``scale get`` requests sent over the socket.

The flight is short and busy on purpose: a 2 g burn along +x with translation pulses on y and z
(so every axis is excited), a 0.5 % scale-factor step on one skew sensor and a stuck sensor.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

import can
import numpy as np

from dbc import COUNTER_SIGNAL, CRC_SIGNAL, SCALE_EVENT, Codec
from dbc.e2e import E2EChecker, E2EStatus
from drivers.canopen_source import CanopenCounters, CanopenSource, SourceConfig
from drivers.errors import DriverConfigError
from drivers.sample import Sample
from drivers.simulated_node import SimulatedRig
from fdir import Scenario, SensorArray
from fdir.estimate import Estimate, Event
from fdir.presets import DEFAULT_PRESET
from fdir.scenario import Fault
from gateway.client import ControlClient
from gateway.commands.journal import format_record
from gateway.config import GatewayConfig
from gateway.journal import read_journal
from gateway.service import GatewayService
from gateway.simulate import flight_profile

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

    layout: str = DEFAULT_PRESET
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
    """The demo's flight (`gateway.simulate.flight_profile`) with two injected faults."""
    scale_sensor, stuck_sensor = fault_sensors(array, config)
    faults = [
        Fault.scale_step(scale_sensor, config.scale_fault_at_s, config.scale_fault_size),
        Fault.stuck(stuck_sensor, config.stuck_at_s),
    ]
    return Scenario(
        array,
        seed=config.seed,
        rate_hz=config.rate_hz,
        profile=flight_profile(config.duration_s),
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
    e2e_problems: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def force_rms(self) -> float:
        e = np.asarray(self.force_errors)
        return float(np.sqrt(np.mean(e**2))) if e.size else math.nan


class _BusMonitor(can.Listener):
    """A third station on the bus: checks the gateway's frames (CRC, counter) and decodes them.

    Memory stays bounded: counts per message, and the decoded scale-factor events only.
    """

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.checker = E2EChecker(codec)
        self.names = {codec.frame_id(m.name): m.name for m in codec.database.messages}
        self.counts: Counter[str] = Counter()
        self.scale_frames: list[dict[str, object]] = []

    def on_message_received(self, msg: can.Message) -> None:
        name = self.names.get(msg.arbitration_id)
        if name is None:
            return  # SYNC, TPDO, SDO, heartbeat: the nodes' traffic
        self.counts[name] += 1
        check = self.checker.check(msg.arbitration_id, msg.data)
        if name == SCALE_EVENT and check is not None and check.usable:
            frame = self.codec.decode(msg.arbitration_id, msg.data)
            self.scale_frames.append(
                {k: v for k, v in frame.items() if k not in (CRC_SIGNAL, COUNTER_SIGNAL)}
            )

    def e2e_problems(self) -> dict[str, dict[str, int]]:
        """Per message, the E2E verdicts other than OK (empty when every frame was sound)."""
        ok = E2EStatus.OK.value
        return {
            name: {status: n for status, n in counts.items() if status != ok and n}
            for name, counts in self.checker.summary().items()
            if any(status != ok and n for status, n in counts.items())
        }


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

    def event(self, ev: Event, now: float) -> None:
        """An event, shown at the time it was reported (``now``); an earlier cause is named."""
        who = self.labels[ev.sensor] if ev.sensor >= 0 else "module"
        extra = []
        if math.isfinite(ev.t) and ev.t < now - 1e-9:
            extra.append(f"since {ev.t:.2f}")
        if ev.fault:
            extra.append(f"fault {ev.fault}")
        if not math.isnan(ev.old) and not math.isnan(ev.new):
            extra.append(f"K {ev.old:.6f} -> {ev.new:.6f}")
        if not math.isnan(ev.confidence):
            extra.append(f"confidence {ev.confidence:.4f}")
        if ev.detail:
            extra.append(ev.detail)
        text = "; ".join(extra)
        self.line(f"{now:7.2f}  event {ev.kind:<12} {who:<6} {text}".rstrip())


def demo_gateway_config(array: SensorArray, config: DemoConfig, workdir: str) -> GatewayConfig:
    """The daemon's configuration for the demo: the virtual bus, files in ``workdir``."""
    sync_hz = config.rate_hz * config.speed
    return GatewayConfig().replace(
        source={
            "interface": "virtual",
            "channel": config.channel,
            "node_ids": list(range(1, array.n + 1)),
            "sync_rate_hz": sync_hz,
            "deadline_s": answer_deadline_s(sync_hz),
            "ready_nodes": array.n,
            "ready_timeout_s": 30.0,
        },
        layout={"preset": array.name},
        fdir={"noise_sigma": 2e-3},
        # every accepted recalibration goes to the device at once (the flight is short)
        writeback={"policy": "auto", "min_interval_s": 0.0},
        state={"journal": f"{workdir}/journal.jsonl"},
        control={"socket": f"{workdir}/control.sock"},
        service={"status_interval_s": 3600.0},
    )


class _Operator:
    """A person at a second shell: control requests over the socket, at given flight times.

    Each request runs on a thread of its own (the cycle thread must stay free to serve it);
    its answer is printed by the cycle thread at the next status line, in time order.
    """

    def __init__(self, socket_path: str) -> None:
        self.client = ControlClient(socket_path, timeout=30.0)
        self.answers: queue.Queue[str] = queue.Queue()
        self.threads: list[threading.Thread] = []

    def ask(
        self, title: str, cmd: str, show: Callable[[dict[str, Any]], str], **fields: Any
    ) -> None:
        def work() -> None:
            try:
                reply = self.client.request(cmd, **fields)
                self.answers.put(f"{title}: {show(reply)}")
            except Exception as error:  # shown, never fatal to the demo
                self.answers.put(f"{title}: {type(error).__name__}: {error}")

        thread = threading.Thread(target=work, name=f"demo-operator-{cmd}", daemon=True)
        thread.start()
        self.threads.append(thread)

    def lines(self) -> list[str]:
        out = []
        while True:
            try:
                out.append(self.answers.get_nowait())
            except queue.Empty:
                return out

    def finish(self, timeout: float) -> None:
        for thread in self.threads:
            thread.join(timeout)


def _show_status(reply: dict[str, Any]) -> str:
    odd = [f"{s['label']}={s['status']}" for s in reply["sensors"] if s["status"] != "OK"]
    return f"mode {reply['mode']}, {reply['samples']} samples; " + (
        " ".join(odd) if odd else "all sensors OK"
    )


def _show_fit(reply: dict[str, Any]) -> str:
    k, se = reply.get("k"), reply.get("std_error")
    if k is None:
        return f"no fit yet ({reply.get('reason')})"
    verdict = "would be accepted" if reply["accepted"] else f"refused: {reply['reason']}"
    return f"{reply['label']} K {k:.6f} +- {se:.2g} over {reply['samples']} samples, {verdict}"


def _show_scales(reply: dict[str, Any]) -> str:
    return ", ".join(
        f"{s['label']} {s['device']:.6f}" + ("" if s["agree"] else " (pipeline differs)")
        for s in reply["sensors"]
    )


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
    codec = Codec()
    monitor = _BusMonitor(codec)
    d = config.duration_s
    # what the operator asks, at flight times: (t, title, command, printer, fields)
    healthy = array.labels[0]
    # an eq. 6 fit needs 2000 samples (10 s of flight); the window is in wall-clock seconds
    # and a busy machine may serve fewer samples than the SYNC rate: 16 s of flight
    window_s = round(16.0 / config.speed, 1)
    plan: list[tuple[float, str, str, Callable[[dict[str, Any]], str], dict[str, Any]]] = [
        (0.25 * d, "accelgw status", "status", _show_status, {}),
        (
            0.40 * d,
            f"accelgw recalibrate {healthy} --window {window_s:g}",
            "recalibrate",
            _show_fit,
            {"sensor": healthy, "window_s": window_s, "apply": False},
        ),
        (0.95 * d, "accelgw scale get", "scale-get", _show_scales, {"sensor": None}),
    ]
    state = {"next_print": 0.0, "last_seq": -1}

    with contextlib.ExitStack() as stack:
        workdir = stack.enter_context(tempfile.TemporaryDirectory(prefix="accelgw-demo-"))
        gw_config = demo_gateway_config(array, config, workdir)
        rig = SimulatedRig.on_virtual_bus(
            config.channel, stream, node_ids=range(1, array.n + 1), store_dir=workdir
        )
        stack.enter_context(rig)
        monitor_bus = stack.enter_context(
            can.Bus(
                interface="virtual",
                channel=config.channel,
                receive_own_messages=False,
                ignore_config=True,
            )
        )
        notifier = can.Notifier(monitor_bus, [monitor], timeout=0.05)
        stack.callback(notifier.stop)
        operator: _Operator | None = None

        def on_estimate(sample: Sample, est: Estimate) -> None:
            k = sample.seq
            state["last_seq"] = k
            report.samples += 1
            report.complete += int(sample.complete)
            truth = scenario.specific_force[min(k, n_samples - 1)]
            error = float(np.linalg.norm(est.specific_force - truth)) if est.valid else math.nan
            if est.valid:
                report.valid += 1
                report.force_errors.append(error)
            for ev in est.events:
                report.events.append(ev)
                screen.event(ev, est.t)
            while plan and est.t >= plan[0][0] and operator is not None:
                _, title, cmd, show, fields = plan.pop(0)
                operator.ask(title, cmd, show, **fields)
            if est.t >= state["next_print"]:
                for text in operator.lines() if operator is not None else ():
                    screen.line(f"{'':7}  {text}")
                screen.status(est, error)
                state["next_print"] += config.print_every_s

        def on_line(text: str) -> None:
            screen.line(f"{'':7}  {text}")

        service = GatewayService(
            gw_config, on_estimate=on_estimate, on_line=on_line, sample_rate_hz=config.rate_hz
        )
        stack.enter_context(service)
        operator = _Operator(gw_config.control.socket)
        kh = service.device_scale
        screen.line(f"  device scale factors read by SDO: {', '.join(f'{k:g}' for k in kh)}")
        screen.line(f"  control socket: {gw_config.control.socket} (journal beside it)")
        screen.line()
        screen.header()
        idle = 0
        while state["last_seq"] < n_samples - 1:
            if service.cycle(timeout=0.5) is None:
                idle += 1
                if idle > 20:  # 10 s without a sample: the rig is gone
                    screen.line("no samples for 10 s: stopping")
                    break
            else:
                idle = 0
        # let the operator's last request be answered (the cycle serves it)
        deadline = time.monotonic() + 30.0
        while any(t.is_alive() for t in operator.threads) and time.monotonic() < deadline:
            service.cycle(timeout=0.05)
        for text in operator.lines():
            screen.line(f"{'':7}  {text}")
        assert service.pipeline is not None and service.publisher is not None
        report.final_status = tuple(service.pipeline.status)
        report.final_mode = service.pipeline.mode
        assert isinstance(service.source, CanopenSource)
        counters = service.source.counters()
        report.publish_errors = service.publisher.send_errors + service.publisher.encode_errors
        report.device_writes = _stored_writes(gw_config.state.journal)
        journal_lines = [
            format_record(r)
            for r in read_journal(gw_config.state.journal).records
            if r.get("kind") != "reconcile" or r.get("action") != "recorded"
        ]
        service.close()
    report.published = dict(monitor.counts)
    report.scale_frames = list(monitor.scale_frames)
    report.e2e_problems = monitor.e2e_problems()
    _summary(screen, report, counters, scenario, array, config, scale_sensor, journal_lines)
    return report


def _stored_writes(journal: str) -> list[tuple[int, float, float]]:
    """(sensor, requested K, K read back) of every stored write in the journal."""
    contents = read_journal(journal)
    intents = {r["id"]: r for r in contents.records if r.get("kind") == "intent"}
    out = []
    for r in contents.records:
        if r.get("kind") == "result" and r.get("outcome") == "stored" and r["id"] in intents:
            intent = intents[r["id"]]
            out.append((int(intent["sensor"]), float(intent["new"]), float(r["device"])))
    return out


def _summary(
    screen: _Printer,
    report: DemoReport,
    counters: CanopenCounters,
    scenario: Scenario,
    array: SensorArray,
    config: DemoConfig,
    scale_sensor: str,
    journal_lines: list[str],
) -> None:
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
    problems = report.e2e_problems
    screen.line(
        "E2E check of every frame (CRC-8, 4-bit counter): "
        + ("all sound" if not problems else f"PROBLEMS {problems}")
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
    screen.line(f"journal (accelgw journal), {len(journal_lines)} records:")
    for text in journal_lines:
        screen.line(text)
    screen.line(
        f"final mode {report.final_mode}: "
        + " ".join(
            f"{label}={status}"
            for label, status in zip(array.labels, report.final_status, strict=True)
        )
    )
