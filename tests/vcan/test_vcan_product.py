"""The product on vcan0 as a bench runs it, checked by the tools bench engineers already trust.

One run for the module: ``candump -L vcan0`` from the start, ``accelgw simulate`` (the rig)
and ``accelgw run --config ...`` (the daemon), each in its own process on SocketCAN. Then, in
this order (the last test stops the daemon):

1. ``cansend`` injects a TPDO of the wrong length and a SYNC from a second producer: the
   daemon counts and logs them, and goes on cycling (``accelgw status``);
2. ``accelgw scale set`` writes a scale factor; once the daemon stopped, a canopen
   ``RemoteNode`` in its own process reads it from the node's object dictionary by SDO;
3. the ``cantools decode`` command line (the console script installed with cantools, not the
   project's codec) decodes the gateway's frames from candump's capture of the whole run.

With ``ACCELGW_VCAN_CAPTURE=FILE`` the capture is copied to FILE at the module's end.

The SYNC rate is 10 Hz: the VM that provides vcan0 runs under software emulation.
"""

from __future__ import annotations

import itertools
import os
import re
import shutil
import signal
import struct
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from gateway.client import ControlClient
from tests.multiprocess.harness import (
    PROCESSES_KEY,
    BusAddress,
    Process,
    Processes,
    daemon_config,
    socket_path,
    start_rig,
    status,
    wait_for,
    wait_until_ready,
    wait_until_serving,
)

RATE_HZ = 10.0
FLIGHT_S = 60.0
S2_NODE = 8  # seed-9: x x' y y' z z' S1 S2 S3, nodes 1..9
TPDO_NODE_1, SYNC_ID = 0x181, 0x080

HERE = Path(__file__).resolve().parent
DBC = HERE.parent.parent / "dbc" / "accelgw.dbc"
#: S2's place in the seed-9 layout: the Sensor signal of its ScaleFactorEvent
S2_INDEX = 7


@dataclass
class ProductRun:
    """The module's processes: the capture, the rig and the daemon on vcan0."""

    processes: Processes
    tmp: Path
    bus: BusAddress
    candump: Process
    rig: Process
    daemon: Process

    @property
    def sock(self) -> Path:
        return socket_path(self.tmp)

    @property
    def capture(self) -> Path:
        return self.candump.stdout


@pytest.fixture(scope="module")
def product(
    tmp_path_factory: pytest.TempPathFactory, vcan_bus: BusAddress, scale: float
) -> Iterator[ProductRun]:
    tmp = tmp_path_factory.mktemp("product")
    (tmp / "logs").mkdir()
    processes = Processes(tmp / "logs", scale)
    capture: Path | None = None
    try:
        # stdbuf: candump's stdout is a file, line-buffered so the capture is readable as it grows
        candump = processes.start_command(
            "candump", ["stdbuf", "-oL", "candump", "-L", vcan_bus.channel]
        )
        capture = candump.stdout
        # the rig's and the daemon's imports (most of their start-up under emulation) run side
        # by side: the daemon reads a node's set-up once it answers, whenever it booted
        rig = start_rig(processes, tmp, vcan_bus, duration=FLIGHT_S, rate_hz=RATE_HZ, wait=False)
        # SDO answers and TPDOs come late from a rig starved of CPU: wait longer for them,
        # and fewer heartbeats to handle (the tier's factor is 10 or more in the VM)
        source = (
            f"sdo_timeout_s = {min(10.0, 0.1 * scale):g}\n"
            f"deadline_s = {max(0.2, min(1.0, 0.05 * scale)):g}\n"
            "heartbeat_ms = 1000\n"
        )
        config = daemon_config(
            tmp, vcan_bus, scale=scale, policy="manual", rate_hz=RATE_HZ, source=source
        )
        daemon = processes.start("run", ["run", "--config", str(config)])
        wait_until_ready(rig, scale)
        wait_until_serving(daemon, socket_path(tmp), scale)
        yield ProductRun(processes, tmp, vcan_bus, candump, rig, daemon)
    finally:
        processes.stop_all()
        keep = os.environ.get("ACCELGW_VCAN_CAPTURE")
        if keep and capture is not None:
            shutil.copyfile(capture, keep)


@pytest.fixture
def run(product: ProductRun, request: pytest.FixtureRequest) -> ProductRun:
    """The module's run; a failing test's report gets every process's log."""
    request.node.stash[PROCESSES_KEY] = product.processes
    return product


def test_cansend_frames_are_counted_logged_and_survived(run: ProductRun) -> None:
    scale = run.processes.scale
    opt = ("--socket", str(run.sock))
    before = status(run.sock, timeout=30 * scale)  # the request `accelgw status` sends
    assert before is not None
    channel = run.bus.channel
    for frame in (f"{TPDO_NODE_1:03X}#0102", f"{SYNC_ID:03X}#05"):  # 2 bytes: a TPDO has 6
        code, _, err = run.processes.run_command("cansend", "cansend", channel, frame)
        assert code == 0, err

    def counted() -> dict[str, object] | None:
        assert run.daemon.alive(), f"accelgw run exited with {run.daemon.returncode}"
        report = status(run.sock)
        if report is None:
            return None
        bus = report["bus"]
        got = bus["foreign_sync"] > before["bus"]["foreign_sync"]
        return report if got and bus["malformed"][0] > before["bus"]["malformed"][0] else None

    report = wait_for(counted, 60 * scale, "the cansend frames in accelgw status")
    foreign = before["bus"]["foreign_sync"] + 1  # only cansend's: SocketCAN keeps our own apart
    assert report["bus"]["foreign_sync"] == foreign  # type: ignore[index]
    wait_for(
        lambda: "SYNC of another producer 1" in run.daemon.errors(),
        60 * scale,
        "the daemon's warning about the frames",
    )
    # and it goes on: cycles after the frames, the status command's human output says so
    cycles = int(report["counters"]["cycles"])  # type: ignore[index]
    wait_for(
        lambda: (
            (status(run.sock) or {"counters": {"cycles": 0}})["counters"]["cycles"]
            > cycles + 2 * RATE_HZ
        ),
        60 * scale,
        "cycles after the cansend frames",
    )
    code, out, err = run.processes.cli("status", *opt)
    assert code == 0, err
    assert f"foreign_sync={foreign}" in out and run.daemon.alive()


def test_remote_node_reads_the_scale_factor_the_daemon_wrote(run: ProductRun) -> None:
    scale = run.processes.scale
    opt = ("--socket", str(run.sock))
    code, _, err = run.processes.cli("scale", "set", "S2", "1.001", "--reason", "bench", *opt)
    assert code == 0, err
    reply = ControlClient(run.sock, timeout=30 * scale).request("scale-get", sensor="S2")
    s2 = reply["sensors"][0]
    assert s2["device"] == pytest.approx(1.001, rel=1e-6)

    run.daemon.signal(signal.SIGTERM)
    assert run.daemon.wait(60 * scale) == 0, run.daemon.errors()[-2000:]
    assert run.rig.alive()
    code, out, err = run.processes.run_command(
        "remote-node",
        sys.executable,
        str(HERE / "read_scale.py"),
        "socketcan",
        run.bus.channel,
        str(S2_NODE),
        f"{min(10.0, 1.0 * scale):g}",
        timeout=120,
    )
    assert code == 0, err
    (expected,) = struct.unpack("<f", struct.pack("<f", 1.001))
    assert float(out.strip()) == expected


def _gateway_messages() -> dict[int, str]:
    """CAN id -> message name of every frame the DBC defines, read from the DBC's text."""
    found = re.findall(r"^BO_ (\d+) (\w+):", DBC.read_text(), flags=re.MULTILINE)
    return {int(frame_id): name for frame_id, name in found}


def _signals(decoded: str) -> dict[str, str]:
    """``Name(A: 1, B: OK)`` -> {"A": "1", "B": "OK"} (cantools' --single-line format)."""
    body = decoded[decoded.index("(") + 1 : decoded.rindex(")")]
    return dict(part.split(": ", 1) for part in body.split(", "))


def test_cantools_command_line_decodes_the_gateways_frames(run: ProductRun) -> None:
    """The whole run as candump captured it (the daemon stopped in the test before)."""
    cantools = Path(sys.executable).with_name("cantools")
    assert cantools.exists(), f"{cantools}: cantools' console script is not installed"
    # candump goes on capturing the nodes' heartbeats: decode the capture as it is now
    snapshot = run.tmp / "capture-after-the-daemon.log"
    shutil.copyfile(run.capture, snapshot)
    captured = snapshot.read_text().splitlines()
    code, out, err = run.processes.run_command(
        "cantools-decode",
        str(cantools),
        "decode",
        "--single-line",
        str(DBC),
        stdin_file=snapshot,
        timeout=120,
    )
    assert code == 0, err
    decoded = out.splitlines()
    assert len(decoded) == len(captured) > 0  # one line per frame, each echoed before "::"
    messages = _gateway_messages()
    seen: dict[str, list[dict[str, str]]] = {name: [] for name in messages.values()}
    for line in decoded:
        frame, _, text = line.partition(" :: ")
        frame_id = int(frame.split()[-1].split("#")[0], 16)
        if frame_id not in messages:
            continue  # the nodes' frames, SYNC, cansend's
        name = messages[frame_id]
        # a frame of the wrong length or id reads "wrong data size" or "Unknown frame id"
        assert text.startswith(f"{name}("), line
        seen[name].append(_signals(text))
    for name in ("SpecificForceX", "SpecificForceY", "SpecificForceZ", "Health", "Diagnosis"):
        assert len(seen[name]) >= 2 * RATE_HZ, (name, len(seen[name]))  # every cycle's
        counters = [int(signals["Counter"]) for signals in seen[name]]
        steps = sum((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))
        assert steps >= 0.9 * (len(counters) - 1), (name, counters[:40])
    # the flight reaches the gateway: nominal cycles with every sensor OK, a finite force
    every_sensor_ok = [h for h in seen["Health"] if all(h[f"Status{i}"] == "OK" for i in range(9))]
    assert any(h["Mode"] == "NOMINAL" for h in every_sensor_ok), seen["Health"][-3:]
    valid = [f for f in seen["SpecificForceX"] if f["Valid"] == "VALID"]
    assert valid and all(abs(float(f["ForceX"].split()[0])) < 50.0 for f in valid)
    # the operator's write of the test before, as a bench tool reads it off the bus
    events = [e for e in seen["ScaleFactorEvent"] if int(e["Sensor"]) == S2_INDEX]
    assert [e["Reason"] for e in events] == ["MANUAL"], seen["ScaleFactorEvent"]
    (written,) = struct.unpack("<f", struct.pack("<f", 1.001))
    assert float(events[0]["ScaleFactor"].split()[0]) == pytest.approx(written, rel=1e-6)
    olds = [o for o in seen["ScaleFactorOld"] if int(o["Sensor"]) == S2_INDEX]
    assert [float(o["OldScaleFactor"].split()[0]) for o in olds] == [1.0], olds
