"""``accelgw simulate``: fault options, configuration limits, and the rig in a process of its own.

The cross-process test runs the command in a subprocess on python-can's udp_multicast
interface (hop limit 0: host-local, on a UDP port of its own so that parallel runs do not
meet) and reads it with the gateway's CanopenSource in this process.
"""

from __future__ import annotations

import math
import os
import select
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from drivers.canopen_source import CanopenSource, SourceConfig
from drivers.sample import Sample
from fdir import SensorArray
from fdir.scenario import Fault
from gateway import cli
from gateway.simulate import (
    RigSimulation,
    Silence,
    SimulationConfig,
    build_scenario,
    bus_options,
    parse_fault,
)
from tests.helpers import ACCELGW, wait_until

REPO = Path(__file__).resolve().parents[2]
#: The accelgw entry point as the installed script runs it (``-m gateway.cli`` would load the
#: CLI module twice, as __main__ and as gateway.cli).


# ------------------------------------------------------------------------ the fault options
@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("scale:S1:6:0.005", Fault.scale_step("S1", 6.0, 0.005)),
        ("scale:S1:6:-0.01:20", Fault.scale_step("S1", 6.0, -0.01, 20.0)),
        ("bias:x:10:0.02", Fault.bias_step("x", 10.0, 0.02)),
        ("stuck:z':40", Fault.stuck("z'", 40.0)),
        ("silent:3:12", Silence(3, 12.0)),
        ("silent:3:12:15.5", Silence(3, 12.0, 15.5)),
        ("silent:S2:1:2", Silence("S2", 1.0, 2.0)),
    ],
)
def test_fault_options_parse(text: str, expected: Fault | Silence) -> None:
    parsed = parse_fault(text)
    if isinstance(expected, Fault):  # NaN in a stuck fault's held value: compare field-wise
        assert isinstance(parsed, Fault)
        assert (parsed.kind, parsed.sensor, parsed.start, parsed.end) == (
            expected.kind,
            expected.sensor,
            expected.start,
            expected.end,
        )
        assert parsed.size == expected.size or (
            math.isnan(parsed.size) and math.isnan(expected.size)
        )
    else:
        assert parsed == expected


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("wobble:S1:6", ["kind 'wobble'", "scale:SENSOR"]),
        ("scale:S1:6", ["2 fields", "scale"]),
        ("stuck:z':1:2:3", ["4 fields", "stuck"]),
        ("scale:S1:soon:0.005", ["start", "'soon'", "not a number"]),
        ("scale:S1:-1:0.005", ["start", "-1.0", ">= 0"]),
        ("scale:S1:6:0.9", ["size", "0.9", "(-0.5, 0.5)"]),
        ("bias:S1:6:500", ["size", "500.0", "98.1"]),
        ("silent:3:5:4", ["end", "4.0", "after start 5.0"]),
        ("silent:3:inf", ["start", "'inf'", "not finite"]),
        ("silent::5", ["names no sensor or node"]),
    ],
)
def test_bad_fault_options_are_one_line_errors(text: str, words: list[str]) -> None:
    with pytest.raises(ValueError) as error:
        parse_fault(text)
    message = str(error.value)
    assert "\n" not in message
    for word in words:
        assert word in message


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--duration", "5"], ["duration", "5.0", "[10, 3600]"]),
        (["--rate", "5000"], ["rate", "5000.0", "[10, 1000]"]),
        (["--duration", "3600", "--rate", "1000"], ["3600000 samples", "at most 720000"]),
        (["--port", "0"], ["port", "0", "[1, 65535]"]),
        (["--hop-limit", "300"], ["hop_limit", "300", "[0, 255]"]),
        (["--seed", "-1"], ["seed", "-1", ">= 0"]),
        (["--fault", "scale:S1:6"], ["fault", "scale"]),
        (["--fault", "silent:42:1"], ["silent node", "42", "1, 2, 3"]),
        (["--fault", "silent:q:1"], ["silent node", "'q'", "seed-9"]),
        (["--fault", "silent:3:100"], ["silent start", "100.0", "60 s flight"]),
        (["--node-ids", "1,2,x"], ["node-ids", "'1,2,x'"]),
        (["--node-ids", "1,2,3"], ["node_ids", "3 given", "9 sensors"]),
        (["--interface", "no-such-interface"], ["no-such-interface"]),
    ],
)
def test_bad_command_line_is_one_line_exit_2(
    argv: list[str], words: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["simulate", *argv]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("accelgw simulate: error: ") and err.count("\n") == 1, err
    for word in words:
        assert word in err


def test_the_scenario_carries_the_sensor_faults_and_not_the_silences() -> None:
    array = SensorArray.preset("seed-9")
    config = SimulationConfig(
        duration_s=20.0, rate_hz=50.0, seed=3, faults=("scale:S1:6:0.005", "silent:2:1:2")
    )
    scenario = build_scenario(array, config)
    assert len(scenario) == 1000
    assert [(f.kind, f.sensor) for f in scenario.faults] == [("scale_step", array.index("S1"))]


def test_bus_options_only_for_udp_multicast() -> None:
    assert bus_options("udp_multicast", port=47000, hop_limit=0) == {"port": 47000, "hop_limit": 0}
    assert bus_options("virtual") == {} and bus_options("socketcan") == {}


# ------------------------------------------------------------------------ the rig in a process
def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("", 0))
        port: int = probe.getsockname()[1]
        return port


class _Rig:
    """``accelgw simulate`` in a subprocess: its ready line, its output, its exit."""

    def __init__(self, argv: list[str], log: Path) -> None:
        self.log = log
        self.stderr = log.open("w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.process = subprocess.Popen(
            [*ACCELGW, "simulate", *argv],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=self.stderr,
            text=True,
        )
        self.lines: list[str] = []

    def wait_line(self, start: str, deadline_s: float) -> str:
        assert self.process.stdout is not None
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.process.stdout], [], [], 0.5)
            if ready:
                line = self.process.stdout.readline()
                if not line:
                    break  # the process ended
                self.lines.append(line)
                if line.startswith(start):
                    return line
        pytest.fail(
            f"no line {start!r} from accelgw simulate; output {self.lines}, "
            f"stderr {self.log.read_text()}"
        )

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            out, _ = self.process.communicate(timeout=60)
        finally:
            self.stderr.close()
        self.lines.extend(out.splitlines(keepends=True))
        return self.process.returncode

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(30)
        self.stderr.close()


@pytest.fixture
def rig_process(tmp_path: Path) -> Iterator[list[_Rig]]:
    started: list[_Rig] = []
    yield started
    for rig in started:
        rig.kill()


def _sample_index(sample: Sample, raw32: np.ndarray) -> set[int]:
    """Flight indices that the present channels of ``sample`` carry (one when in step)."""
    found: set[int] = set()
    for channel, (value, present) in enumerate(zip(sample.raw, sample.present, strict=True)):
        if present:
            hits = np.nonzero(raw32[:, channel] == np.float32(value))[0]
            found.add(int(hits[0]) if hits.size == 1 else -1)
    return found


@pytest.mark.slow
def test_a_rig_process_on_udp_multicast_serves_the_flight_and_a_silent_node(
    tmp_path: Path, rig_process: list[_Rig]
) -> None:
    port = _free_udp_port()
    group = "239.74.163.2"  # python-can's IPv4 default; the port keeps this run apart
    rate, duration, seed = 50.0, 20.0, 7
    silent_node, silent_from, silent_to = 3, 1.5, 3.0
    faults = (f"silent:{silent_node}:{silent_from}:{silent_to}", "scale:S1:1:0.005")
    argv = ["--interface", "udp_multicast", "--channel", group, "--port", str(port)]
    argv += ["--duration", str(duration), "--rate", str(rate), "--seed", str(seed)]
    argv += ["--nvm", str(tmp_path / "nvm")]
    for fault in faults:
        argv += ["--fault", fault]
    rig = _Rig(argv, tmp_path / "simulate.stderr")
    rig_process.append(rig)
    ready = rig.wait_line("accelgw simulate: ready:", deadline_s=120.0)
    assert f"port {port} hop limit 0" in ready and "silent:3:1.5:3.0" in ready

    config = SourceConfig(
        sync_rate_hz=rate,
        deadline_s=0.1,  # another process on a busy machine answers later than a thread
        sample_queue=100_000,
        sdo_timeout_s=1.0,
        require_all_nodes=True,
    )
    source = CanopenSource.open(
        "udp_multicast", group, config, port=port, hop_limit=0, receive_own_messages=False
    )
    samples: list[Sample] = []
    array = SensorArray.preset("seed-9")
    scenario = build_scenario(
        array, SimulationConfig(duration_s=duration, rate_hz=rate, seed=seed, faults=faults)
    )
    raw32 = scenario.raw.astype(np.float32)
    wanted = math.ceil((silent_to + 1.5) * rate)  # the silence, and 1.5 s of answers after it
    with source:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            sample = source.read(timeout=1.0)
            if sample is None:
                continue
            samples.append(sample)
            index = _sample_index(sample, raw32)
            if len(index) == 1 and next(iter(index)) >= wanted:
                break
        counters = source.counters()
    assert rig.stop() == 0, rig.log.read_text()
    assert any(line.startswith("accelgw simulate: stopped after") for line in rig.lines)

    channel = silent_node - 1
    indexed = [(s, _sample_index(s, raw32)) for s in samples]
    in_step = [(s, next(iter(i))) for s, i in indexed if len(i) == 1 and -1 not in i]
    # every sample's present channels carry one and the same flight sample, bit-exact
    assert len(in_step) >= 0.9 * len(samples), [i for _, i in indexed if len(i) != 1][:5]
    assert max(i for _, i in in_step) >= wanted
    complete = [i for s, i in in_step if s.complete]
    assert len(complete) >= 100
    # the silence: absent answers of node 3 only, from its first sample to its last
    during = [s for s, i in in_step if silent_from * rate <= i < silent_to * rate]
    assert during and not any(s.present[channel] for s in during)
    assert all(sum(s.present) == array.n - 1 for s in during[:10])
    missing = counters.missing
    others = max(m for c, m in enumerate(missing) if c != channel)
    assert missing[channel] >= 0.8 * (silent_to - silent_from) * rate > others
    # back after the silence, in step with the others (the same flight sample)
    after = [s for s, i in in_step if i >= silent_to * rate + 0.5 * rate]
    assert after and sum(s.present[channel] for s in after) >= 0.9 * len(after)


def test_rig_on_a_virtual_bus_in_this_process_is_set_up_and_closed(tmp_path: Path) -> None:
    config = SimulationConfig(
        interface="virtual", channel=f"sim-{os.getpid()}", duration_s=10.0, nvm_dir=str(tmp_path)
    )
    with RigSimulation(config) as simulation:
        assert simulation.n_samples == 2000
        assert [node.nmt_state for node in simulation.rig.nodes] == ["PRE-OPERATIONAL"] * 9
    assert simulation.report.syncs == 0 and not simulation.finished.is_set()


def _virtual_source(channel: str, rate_hz: float) -> CanopenSource:
    # the simulated nodes are threads of this process: on a machine whose cores are all busy
    # an SDO answer can take longer than the default 0.1 s (a real node answers in ms)
    config = SourceConfig(
        sync_rate_hz=rate_hz, sample_queue=100_000, require_all_nodes=True, sdo_timeout_s=2.0
    )
    return CanopenSource.open("virtual", channel, config, receive_own_messages=False)


def test_without_loop_the_flight_finishes_and_holds_its_last_sample(tmp_path: Path) -> None:
    channel = f"sim-end-{os.getpid()}"
    config = SimulationConfig(
        interface="virtual", channel=channel, duration_s=10.0, rate_hz=10.0, nvm_dir=str(tmp_path)
    )
    with RigSimulation(config) as simulation, _virtual_source(channel, 200.0) as source:
        assert simulation.finished.wait(60.0)
        last = simulation.scenario.raw[-1].astype(np.float32)
        wait_until(
            lambda: (
                (s := source.read(1.0)) is not None
                and s.complete
                and np.array_equal(np.float32(s.raw), last)
            ),
            60.0,
            what="a complete sample holding the flight's last values",
        )
    assert simulation.report.finished and simulation.report.rounds == 0
    assert simulation.report.syncs >= simulation.n_samples


def test_with_loop_the_flight_and_its_silences_repeat(tmp_path: Path) -> None:
    channel = f"sim-loop-{os.getpid()}"
    config = SimulationConfig(
        interface="virtual",
        channel=channel,
        duration_s=10.0,
        rate_hz=20.0,
        faults=("silent:S1:5",),  # no end: silent for the rest of each round
        loop=True,
        nvm_dir=str(tmp_path),
    )
    with RigSimulation(config) as simulation, _virtual_source(channel, 400.0) as source:
        wait_until(lambda: simulation.report.rounds >= 2, 60.0, what="two rounds of the flight")
        assert not simulation.finished.is_set()
        counters = source.counters()
    # S1 silent from 5 s to the round's end, then answering again: two switches a round
    assert simulation.report.silences >= 4
    s1 = simulation.array.index("S1")
    assert counters.missing[s1] >= 2 * 0.5 * simulation.n_samples * 0.8


@pytest.mark.slow
def test_sigint_stops_a_waiting_rig_process_cleanly(
    tmp_path: Path, rig_process: list[_Rig]
) -> None:
    # nobody produces SYNC on this virtual channel: the rig waits until it is interrupted
    rig = _Rig(["--interface", "virtual", "--duration", "10"], tmp_path / "simulate.stderr")
    rig_process.append(rig)
    rig.wait_line("accelgw simulate: ready:", deadline_s=120.0)
    rig.process.send_signal(signal.SIGINT)
    assert rig.stop() == 0, rig.log.read_text()
    assert rig.lines[-1].startswith("accelgw simulate: stopped after 0 SYNC")
    assert "Traceback" not in rig.log.read_text()
