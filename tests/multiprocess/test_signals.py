"""The daemon's life under a service manager: SIGHUP, SIGTERM and the notify protocol.

Each test runs the rig and `accelgw run` as processes of their own and signals the daemon
as systemd would.
"""

from __future__ import annotations

import itertools
import signal
import socket
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from gateway.journal import Journal, read_journal
from tests.multiprocess.harness import (
    RATE_HZ,
    BusAddress,
    FrameMonitor,
    Processes,
    cli_json,
    daemon_config,
    journal_path,
    socket_path,
    start_daemon,
    start_rig,
    status,
    wait_for,
)

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

#: Cycles each measuring window spans (2 s at the SYNC rate).
WINDOW_CYCLES = int(2 * RATE_HZ)


def _cycles_after(sock: Path, least: int, timeout: float) -> tuple[float, dict[str, Any]]:
    """The first status (and when it came) whose cycle count reaches ``least``."""

    def reached() -> tuple[float, dict[str, Any]] | None:
        report = status(sock)
        if report is not None and report["counters"]["cycles"] >= least:
            return time.time(), report  # the clock of the frames' receive times
        return None

    return wait_for(reached, timeout, f"{least} cycles", interval=0.05)


def _counter_steps(health: list[tuple[float, int, dict[str, Any]]], t0: float, t1: float) -> int:
    """Cycles the Health frames received between t0 and t1 account for: each frame advances
    the counter by one, a jump of d says d - 1 frames were lost on the way (E2E)."""
    counters = [counter for t, counter, _ in health if t0 <= t <= t1]
    return sum((b - a) % 16 or 16 for a, b in itertools.pairwise(counters))


def test_sighup_reloads_threshold_and_policy_without_a_missed_cycle(
    tmp_path: Path, processes: Processes, bus_address: BusAddress, monitor: FrameMonitor
) -> None:
    scale = processes.scale
    start_rig(processes, tmp_path, bus_address)
    sock = socket_path(tmp_path)
    config = daemon_config(tmp_path, bus_address, scale=scale)
    daemon = start_daemon(processes, config, sock)
    report = status(sock)
    assert report is not None and report["policy"] == "auto"

    # a baseline window, then a window of the same length with the reload in it
    t0, r0 = _cycles_after(sock, report["counters"]["cycles"] + int(RATE_HZ), 60 * scale)
    c0 = r0["counters"]["cycles"]
    t1, r1 = _cycles_after(sock, c0 + WINDOW_CYCLES, 60 * scale)
    c1 = r1["counters"]["cycles"]
    daemon_config(tmp_path, bus_address, scale=scale, policy="manual", fdir="confirm_samples = 7\n")
    daemon.signal(signal.SIGHUP)
    t2, r2 = _cycles_after(sock, c1 + WINDOW_CYCLES, 60 * scale)
    c2 = r2["counters"]["cycles"]
    reloaded = cli_json(processes, "status", "--socket", str(sock))
    assert reloaded["counters"]["reloads"] == 1 and reloaded["counters"]["reloads_refused"] == 0
    assert reloaded["policy"] == "manual"
    assert "configuration reloaded" in daemon.errors() + daemon.output()

    # the cycle kept its pace through the reload: about as many cycles per second as before
    before = (c1 - c0) / (t1 - t0)
    across = (c2 - c1) / (t2 - t1)
    # (the baseline may run above the SYNC rate while the daemon works off the samples
    # queued at its start: the SYNC rate is the most it can be asked for)
    assert before >= 0.5 * RATE_HZ and across >= 0.75 * min(before, RATE_HZ), (before, across)
    # and the frames kept coming through the reload, with valid CRCs and counters: the Health
    # frames received in the window, plus those E2E counts as lost, are at most the daemon's
    # cycles (a few more at the window's edges) and at least half of them (the monitor, a
    # process on a loaded machine too, may drop 16 frames or more in a row, which the 4-bit
    # counter cannot see)
    steps = _counter_steps(monitor.snapshot(), t1, t2)
    assert 0.5 * (c2 - c1) <= steps <= 1.05 * (c2 - c1) + 10, (steps, c2 - c1)
    assert monitor.bad == []


def test_sigterm_stops_cleanly(
    tmp_path: Path, processes: Processes, bus_address: BusAddress, monitor: FrameMonitor
) -> None:
    scale = processes.scale
    start_rig(processes, tmp_path, bus_address)
    sock = socket_path(tmp_path)
    daemon = start_daemon(processes, daemon_config(tmp_path, bus_address, scale=scale), sock)
    code, _, err = processes.cli("exclude", "x", "--socket", str(sock))  # a journal record
    assert code == 0, err
    wait_for(monitor.snapshot, 30 * scale, "Health frames")

    signalled = time.time()  # the clock of the frames' receive times
    daemon.signal(signal.SIGTERM)
    assert daemon.wait(60 * scale) == 0
    assert not sock.exists()
    # the last frames went out after the signal
    assert monitor.snapshot()[-1][0] > signalled
    # the journal parses and is no longer held: another writer may open it
    contents = read_journal(journal_path(tmp_path))
    assert contents.errors == [] and contents.torn_lines == 0
    assert [r["kind"] for r in contents.records].count("exclude") == 1
    Journal(journal_path(tmp_path)).close()
    code, _, err = processes.cli("status", "--socket", str(sock))
    assert code == 3 and err.count("\n") == 1


class _NotifySink:
    """A fake service manager: the datagrams sent to NOTIFY_SOCKET, in order, with the pid
    of their sender (the kernel's credentials, as systemd reads them)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.messages: list[tuple[int, str]] = []
        self.pid: int | None = None  # only this sender's messages count, once known
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self._socket.bind(str(path))
        self._socket.settimeout(0.1)
        self._running = True
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()

    def _listen(self) -> None:  # as systemd does: read as they come
        while self._running:
            try:
                data, ancillary, _, _ = self._socket.recvmsg(4096, socket.CMSG_SPACE(12))
            except TimeoutError:
                continue
            pid = -1
            for level, kind, payload in ancillary:
                if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
                    pid = struct.unpack("=iII", payload[:12])[0]
            self.messages.append((pid, data.decode()))

    def firsts(self) -> list[str]:
        """The first field name of each message (READY, STATUS, ...) from ``pid``."""
        return [
            text.splitlines()[0].split("=")[0]
            for pid, text in list(self.messages)
            if self.pid is None or pid == self.pid
        ]

    def close(self) -> None:
        self._running = False
        self._thread.join(5.0)
        self._socket.close()


@pytest.fixture
def notify_sink(tmp_path: Path) -> Iterator[_NotifySink]:
    sink = _NotifySink(tmp_path / "notify")
    try:
        yield sink
    finally:
        sink.close()


def test_the_notify_socket_hears_ready_status_watchdog_reloading_stopping_in_order(
    tmp_path: Path, processes: Processes, bus_address: BusAddress, notify_sink: _NotifySink
) -> None:
    scale = processes.scale
    start_rig(processes, tmp_path, bus_address)
    sock = socket_path(tmp_path)
    env = {"NOTIFY_SOCKET": str(notify_sink.path), "WATCHDOG_USEC": "3000000"}
    daemon = start_daemon(
        processes, daemon_config(tmp_path, bus_address, scale=scale), sock, env=env
    )
    notify_sink.pid = daemon.pid  # not those of a start that gave up (see start_daemon)
    wait_for(
        lambda: {"READY", "STATUS", "WATCHDOG"} <= set(notify_sink.firsts()),
        60 * scale,
        "READY, STATUS and WATCHDOG",
    )
    daemon.signal(signal.SIGHUP)
    wait_for(lambda: notify_sink.firsts().count("READY") >= 2, 60 * scale, "READY after reload")

    def watchdog_after_reloading() -> bool:
        firsts = notify_sink.firsts()
        return "RELOADING" in firsts and "WATCHDOG" in firsts[firsts.index("RELOADING") :]

    # the cycle goes on after the reload (WATCHDOG_USEC / 3 = 1 s between pings)
    wait_for(watchdog_after_reloading, 30 * scale, "RELOADING, then WATCHDOG")
    daemon.signal(signal.SIGTERM)
    assert daemon.wait(60 * scale) == 0
    wait_for(lambda: "STOPPING" in notify_sink.firsts(), 10 * scale, "STOPPING")

    firsts = notify_sink.firsts()
    assert firsts[0] in ("READY", "STATUS")  # STATUS= "waiting for nodes" may come first
    order = [firsts.index(kind) for kind in ("READY", "WATCHDOG", "RELOADING")]
    assert order == sorted(order), firsts
    reloading = firsts.index("RELOADING")
    assert "READY" in firsts[reloading:] and firsts.count("RELOADING") == 1
    assert firsts[-1] == "STOPPING" and firsts.count("STOPPING") == 1, firsts
