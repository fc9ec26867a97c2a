"""A node that stops answering and comes back, seen from the operator's shell and on the bus.

The rig is one process, so its nodes cannot be killed one by one; ``--fault silent:y:T1:T2``
makes node y answer nothing (no TPDO, heartbeat or SDO) between two flight times instead.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.multiprocess.harness import (
    BusAddress,
    FrameMonitor,
    Processes,
    cli_json,
    daemon_config,
    sensor,
    socket_path,
    start_daemon,
    start_rig,
    wait_for,
)

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

Y_INDEX = 2  # layout order of seed-9: x x' y ...


def test_a_silent_node_goes_offline_and_comes_back(
    tmp_path: Path, processes: Processes, bus_address: BusAddress, monitor: FrameMonitor
) -> None:
    scale = processes.scale
    start_rig(processes, tmp_path, bus_address, faults=("silent:y:6:12",))
    sock = socket_path(tmp_path)
    start_daemon(processes, daemon_config(tmp_path, bus_address, scale=scale), sock)
    opt = ("--socket", str(sock))
    seen: list[str] = []

    def y_is(wanted: str) -> bool:
        report = cli_json(processes, "status", *opt)
        seen.append(f"{report['t']}: {sensor(report, 'y')['status']}")
        return bool(sensor(report, "y")["status"] == wanted)

    timeout = 120 * scale
    wait_for(lambda: y_is("OFFLINE"), timeout, "y OFFLINE", interval=0.2)
    report = cli_json(processes, "status", *opt)
    assert sensor(report, "y")["channel_state"] == "offline", seen
    wait_for(lambda: y_is("OK"), timeout, f"y OK again (seen {seen})", interval=0.2)
    assert sensor(cli_json(processes, "status", *opt), "y")["channel_state"] == "online"

    # the Health frames tell the same story: OK, OFFLINE, then OK again
    codes = [str(signals[f"Status{Y_INDEX}"]) for _, _, signals in monitor.snapshot()]
    runs = [c for i, c in enumerate(codes) if i == 0 or codes[i - 1] != c]
    assert "OFFLINE" in runs and runs[-1] == "OK"
    assert runs.index("OFFLINE") < len(runs) - 1
    assert monitor.bad == []
