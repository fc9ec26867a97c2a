"""A scripted flight across processes: the rig, the daemon, every operator command, the frames.

`accelgw simulate` serves a seed-9 flight with a +0.5 % scale-factor step on S1 and a stuck
z'; `accelgw run` recalibrates S1 and writes the new K into its node; each operator command
is a process of its own against the daemon's socket; the test process reads the daemon's
Health and ScaleFactorEvent frames with the DBC.
"""

from __future__ import annotations

import json
import signal
import statistics
import struct
from pathlib import Path

import pytest

from fdir.flight_profile import GRAVITY
from gateway.journal import read_journal
from tests.multiprocess.harness import (
    RATE_HZ,
    BusAddress,
    FrameMonitor,
    Processes,
    cli_json,
    daemon_config,
    journal_path,
    sensor,
    socket_path,
    start_daemon,
    start_rig,
    status,
    wait_for,
)

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

S1_INDEX = 6  # layout order of seed-9: x x' y y' z z' S1 S2 S3
S1_NODE = 7
SCALE_STEP = 0.005
STATUS_CODES = {"OK", "SUSPECT", "FAILED", "CALIBRATING", "EXCLUDED", "OFFLINE"}


def _node_scale(nvm: Path, node_id: int) -> float:
    """The scale factor (0x2100:00, float32) a simulated node keeps in its memory file."""
    document = json.loads((nvm / f"node-{node_id}.json").read_text())
    value: float = struct.unpack("<f", bytes.fromhex(document["objects"]["2100:00"]))[0]
    return value


def test_scripted_flight_and_every_operator_command(
    tmp_path: Path, processes: Processes, bus_address: BusAddress, monitor: FrameMonitor
) -> None:
    scale = processes.scale
    start_rig(processes, tmp_path, bus_address, faults=("scale:S1:6:0.005", "stuck:z':10"))
    sock = socket_path(tmp_path)
    daemon = start_daemon(processes, daemon_config(tmp_path, bus_address, scale=scale), sock)

    def recalibrated() -> dict[str, object] | None:
        report = status(sock)
        if report is None or report["counters"]["writes_stored"] < 1:
            return None
        s1, z2 = sensor(report, "S1"), sensor(report, "z'")
        if s1["status"] == "OK" and z2["status"] == "EXCLUDED":
            return report
        return None

    report = wait_for(recalibrated, 120 * scale, "S1 recalibrated and z' excluded", interval=0.5)
    s1 = sensor(report, "S1")
    assert s1["scale_factor"] == pytest.approx(1.0 + SCALE_STEP, rel=5e-4)
    assert s1["device_scale_factor"] == pytest.approx(s1["scale_factor"], rel=1e-6)
    k_new = float(s1["device_scale_factor"])

    # the frames on the bus said it too: S1 left OK and came back, z' EXCLUDED, RECALIBRATED
    frames = monitor.snapshot()
    s1_codes = [str(signals["Status6"]) for _, _, signals in frames]
    assert {str(signals["Status5"]) for _, _, signals in frames} >= {"EXCLUDED"}
    assert set(s1_codes) <= STATUS_CODES and s1_codes[-1] == "OK"
    assert "FAILED" in s1_codes or "CALIBRATING" in s1_codes
    reasons = [(int(e["Sensor"]), str(e["Reason"])) for e in monitor.scale_events]
    assert (S1_INDEX, "RECALIBRATED") in reasons
    # the published force: the flight's 2 g burn along +x (from 2 s to 54 s of 60)
    burn = monitor.force_x[-int(5 * RATE_HZ) :]
    assert len(burn) > RATE_HZ and statistics.median(burn) == pytest.approx(2 * GRAVITY, abs=0.05)

    opt = ("--socket", str(sock))
    # every command, each its own process, with its exit code
    code, out, err = processes.cli("status", *opt)
    assert code == 0 and "S1" in out and err == ""
    assert cli_json(processes, "status", *opt)["counters"]["cycles"] > 0
    got = cli_json(processes, "scale", "get", *opt)
    s1_scale = next(s for s in got["sensors"] if s["label"] == "S1")
    assert s1_scale["device"] == pytest.approx(k_new, rel=1e-6)
    assert s1_scale["journal"] == pytest.approx(k_new, rel=1e-6) and s1_scale["agree"] is True

    code, out, err = processes.cli("scale", "set", "S2", "1.001", "--reason", "bench", *opt)
    assert code == 0, err
    s2 = next(s for s in cli_json(processes, "scale", "get", "S2", *opt)["sensors"])
    assert s2["device"] == pytest.approx(1.001, rel=1e-6) and s2["agree"] is True
    code, _, err = processes.cli("scale", "set", "S2", "1.5", *opt)
    assert code == 1 and err.count("\n") == 1 and "S2" in err

    code, _, err = processes.cli("exclude", "x", *opt)
    assert code == 0, err
    assert sensor(cli_json(processes, "status", *opt), "x")["status"] == "EXCLUDED"
    code, _, err = processes.cli("include", "x", *opt)
    assert code == 0, err
    assert sensor(cli_json(processes, "status", *opt), "x")["status"] == "OK"
    code, _, err = processes.cli("reset-faults", *opt)
    assert code == 0, err

    fit = cli_json(processes, "recalibrate", "y", "--window", "2", *opt)
    assert fit["applied"] is False and fit["k"] is not None
    after = cli_json(processes, "scale", "get", "y", *opt)["sensors"][0]
    assert after["device"] == pytest.approx(1.0, abs=1e-7)  # nothing written without --apply

    code, _, err = processes.cli("exclude", "S12", *opt)
    assert code == 2 and err.count("\n") == 1 and "S12" in err
    code, _, err = processes.cli("status", "--socket", str(sock) + ".absent")
    assert code == 3 and err.count("\n") == 1

    daemon.signal(signal.SIGTERM)
    assert daemon.wait(60 * scale) == 0

    # the node keeps the new K in its non-volatile memory, and the journal says so
    assert _node_scale(tmp_path / "nvm", S1_NODE) == pytest.approx(k_new, rel=1e-6)
    contents = read_journal(journal_path(tmp_path))
    assert contents.errors == []
    intents = [r for r in contents.records if r["kind"] == "intent" and r["label"] == "S1"]
    assert intents and intents[0]["reason"] == "recalibrated"
    results = [r for r in contents.records if r["kind"] == "result" and r["id"] == intents[0]["id"]]
    assert [r["outcome"] for r in results] == ["stored"] and results[0]["stored"] is True
    assert results[0]["device"] == pytest.approx(k_new, rel=1e-6)
