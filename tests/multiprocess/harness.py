"""Helpers and fixtures of the cross-process tiers (tests/multiprocess and tests/vcan).

The rig, the daemon, the operator CLI and a bus monitor, each in its own process.

By default python-can's ``udp_multicast`` interface joins processes on one host without
SocketCAN. Every test gets its own multicast group and UDP port (a socket bound to a port
hears every group on that port, so the port is what keeps concurrent tests apart) and hop
limit 0, so nothing leaves the host. pytest's ``--interface`` and ``--channel`` options
(tests/conftest.py) put the same tests on another bus, a real one on a bench or ``vcan0``;
the SocketCAN tier (tests/vcan) uses these helpers on ``vcan0``.

Each process started here writes its stdout and stderr to files under the test's ``tmp_path``;
when a test fails, those logs are added to its report.

Timeouts are condition-based waits with generous deadlines, multiplied by a factor: the
environment variable ``ACCELGW_TEST_TIMEOUT_SCALE`` when set (a number >= 1), else one measured
once per session from how long a fixed piece of pure-Python work takes on this machine now,
so that a loaded machine gives slow passes rather than failures.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import random
import select
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import can
import pytest

from dbc import Codec, E2EChecker, E2EStatus
from gateway.client import ControlClient, DaemonUnreachable

T = TypeVar("T")

#: The repository root: the processes import the code of this checkout.
REPO_ROOT = Path(__file__).resolve().parents[2]

#: Runs ``accelgw ARGS`` from this checkout whatever is installed.
CLI_BOOTSTRAP = "from gateway.cli import main; import sys; sys.exit(main(sys.argv[1:]))"

#: Seconds a fixed pure-Python workload takes on an idle development machine.
_REFERENCE_WORK_S = 0.02
#: A loaded two-core host measures up to about 8; a VM under software emulation on it, 40.
_SCALE_LIMITS = (1.0, 60.0)

_PORT_RANGE = (20000, 60000)
_used_ports: set[int] = set()

#: udp_multicast: SYNC rate of the daemon and sample rate of the rig's flight (one per SYNC).
RATE_HZ = 200.0


@functools.cache
def timeout_scale() -> float:
    """The factor every deadline of the cross-process tiers is multiplied by.

    ``ACCELGW_TEST_TIMEOUT_SCALE`` when set (a number >= 1); else measured once per process:
    the median time of a fixed pure-Python workload divided by what it takes on an idle
    development machine, clamped to ``_SCALE_LIMITS``.
    """
    raw = os.environ.get("ACCELGW_TEST_TIMEOUT_SCALE", "").strip()
    if raw:
        try:
            value = float(raw)
        except ValueError:
            raise pytest.UsageError(
                f"ACCELGW_TEST_TIMEOUT_SCALE: {raw!r} is not a number (a factor >= 1)"
            ) from None
        if not math.isfinite(value) or value < 1.0:
            raise pytest.UsageError(f"ACCELGW_TEST_TIMEOUT_SCALE: {raw!r} must be finite and >= 1")
        return value

    def work() -> float:
        start = time.perf_counter()
        sum(i * i for i in range(300_000))
        return time.perf_counter() - start

    measured = statistics.median(work() for _ in range(5))
    low, high = _SCALE_LIMITS
    return min(high, max(low, measured / _REFERENCE_WORK_S))


@pytest.fixture(scope="session")
def scale() -> float:
    """The factor every deadline of this tier is multiplied by (see `timeout_scale`)."""
    return timeout_scale()


def scale_header() -> str:
    """The line pytest's header shows: the factor and where it came from."""
    given = os.environ.get("ACCELGW_TEST_TIMEOUT_SCALE", "").strip()
    origin = "ACCELGW_TEST_TIMEOUT_SCALE" if given else "measured"
    return f"accelgw: timeouts scaled by {timeout_scale():.2f} ({origin})"


def wait_for(
    condition: Callable[[], T | None], timeout: float, what: str, interval: float = 0.1
) -> T:
    """Poll ``condition`` until it returns a truthy value (returned) or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(interval)


@dataclass
class Process:
    """One child process with its log files."""

    name: str
    popen: subprocess.Popen[bytes]
    stdout: Path
    stderr: Path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def output(self) -> str:
        return self.stdout.read_text(errors="replace")

    def errors(self) -> str:
        return self.stderr.read_text(errors="replace")

    @property
    def returncode(self) -> int | None:
        return self.popen.returncode

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait(self, timeout: float) -> int:
        """The exit code (minus the signal number that ended it); TimeoutExpired if alive."""
        return self.popen.wait(timeout)

    def signal(self, signum: int) -> None:
        if self.alive():
            self.popen.send_signal(signum)


class ForkServer:
    """tests/multiprocess/forkserver.py: forks daemons that are already past their imports."""

    def __init__(self, process: Process) -> None:
        self.process = process

    def request(self, message: dict[str, Any], timeout: float) -> dict[str, Any]:
        popen = self.process.popen
        assert popen.stdin is not None and popen.stdout is not None
        popen.stdin.write((json.dumps(message) + "\n").encode())
        popen.stdin.flush()
        ready, _, _ = select.select([popen.stdout], [], [], timeout)
        if not ready:
            raise subprocess.TimeoutExpired(f"fork server {message}", timeout)
        line = popen.stdout.readline()
        assert line, f"the fork server ended (exit {popen.poll()})"
        reply: dict[str, Any] = json.loads(line)
        return reply


@dataclass
class ForkedProcess:
    """A daemon forked by the fork server: the same interface as `Process`."""

    name: str
    server: ForkServer
    pid: int
    stdout: Path
    stderr: Path
    returncode: int | None = None

    def output(self) -> str:
        return self.stdout.read_text(errors="replace")

    def errors(self) -> str:
        return self.stderr.read_text(errors="replace")

    def alive(self) -> bool:
        if self.returncode is not None:
            return False
        try:  # a child that ended stays a zombie until the server reaps it
            state = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            return False
        return state != "Z"

    def wait(self, timeout: float) -> int:
        if self.returncode is None:
            if self.alive():
                deadline = time.monotonic() + timeout
                while self.alive():  # the server's wait blocks it: ask once the child ended
                    if time.monotonic() > deadline:
                        raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
                    time.sleep(0.02)
            reply = self.server.request({"wait": self.pid}, timeout)
            self.returncode = int(reply["status"])
        return self.returncode

    def signal(self, signum: int) -> None:
        if self.alive():
            os.kill(self.pid, signum)


@dataclass
class Processes:
    """Starts the tier's processes and cleans them up (SIGTERM, then SIGKILL)."""

    directory: Path
    scale: float
    started: list[Process | ForkedProcess] = field(default_factory=list)
    _count: int = 0
    _forkserver: ForkServer | None = None

    def environment(self, extra: dict[str, str] | None = None) -> dict[str, str]:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(REPO_ROOT), *filter(None, [env.get("PYTHONPATH")])]
        )
        env.pop("NOTIFY_SOCKET", None)
        env.pop("WATCHDOG_USEC", None)
        env.pop("WATCHDOG_PID", None)
        env.pop("ACCELGW_SOCKET", None)
        env.update(extra or {})
        return env

    def _logs(self, name: str) -> tuple[Path, Path]:
        self._count += 1
        stem = self.directory / f"{self._count:03d}-{name}"
        return stem.with_suffix(".out"), stem.with_suffix(".err")

    def start(self, name: str, args: Sequence[str], env: dict[str, str] | None = None) -> Process:
        """``accelgw ARGS`` in a new process, its output in ``NAME-N.out`` / ``.err``."""
        return self.start_command(name, [sys.executable, "-c", CLI_BOOTSTRAP, *args], env)

    def start_command(
        self,
        name: str,
        argv: Sequence[str],
        env: dict[str, str] | None = None,
        pipe: bool = False,
        stdin_file: Path | None = None,
    ) -> Process:
        """Any command (candump, a client script) in a new process, logged like `start`.

        ``pipe``: its stdin is a pipe this process holds open (closed when this process ends);
        ``stdin_file``: its stdin reads that file; neither: /dev/null.
        """
        out, err = self._logs(name)
        with contextlib.ExitStack() as files:
            stdout = files.enter_context(out.open("wb"))
            stderr = files.enter_context(err.open("wb"))
            stdin: Any = subprocess.PIPE if pipe else subprocess.DEVNULL
            if stdin_file is not None:
                stdin = files.enter_context(stdin_file.open("rb"))
            popen = subprocess.Popen(
                list(argv),
                cwd=REPO_ROOT,
                env=self.environment(env),
                stdin=stdin,
                stdout=stdout,
                stderr=stderr,
            )
        process = Process(name, popen, out, err)
        self.started.append(process)
        return process

    def start_forked(self, name: str, args: Sequence[str]) -> ForkedProcess:
        """``accelgw ARGS`` forked by the fork server (started at the first call)."""
        if self._forkserver is None:
            out, err = self._logs("forkserver")
            with err.open("wb") as stderr:
                popen = subprocess.Popen(
                    [sys.executable, str(Path(__file__).with_name("forkserver.py"))],
                    cwd=REPO_ROOT,
                    env=self.environment(),
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    stderr=stderr,
                )
            out.write_text("(replies on a pipe to the test)\n")
            server = Process("forkserver", popen, out, err)
            self.started.append(server)
            self._forkserver = ForkServer(server)
        out, err = self._logs(name)
        request = {"start": list(args), "stdout": str(out), "stderr": str(err)}
        reply = self._forkserver.request(request, 120 * self.scale)
        process = ForkedProcess(name, self._forkserver, int(reply["pid"]), out, err)
        self.started.append(process)
        return process

    def cli(self, *args: str, timeout: float = 60.0) -> tuple[int, str, str]:
        """Run one operator command to its end: exit code, stdout, stderr."""
        return self.finish(self.start(args[0], args), timeout)

    def run_command(
        self, name: str, *argv: str, timeout: float = 60.0, stdin_file: Path | None = None
    ) -> tuple[int, str, str]:
        """Run any command to its end (`start_command`): exit code, stdout, stderr."""
        return self.finish(self.start_command(name, argv, stdin_file=stdin_file), timeout)

    def finish(self, process: Process, timeout: float) -> tuple[int, str, str]:
        """Wait ``timeout`` (times the factor) for ``process`` to end; killed if it does not."""
        try:
            code = process.wait(timeout * self.scale)
        except subprocess.TimeoutExpired:
            process.popen.kill()
            process.wait(30)
            command = " ".join(map(str, process.popen.args))[-200:]  # type: ignore[arg-type]
            raise AssertionError(f"{process.name} did not finish: {command}") from None
        return code, process.output(), process.errors()

    def stop(self, process: Process | ForkedProcess) -> int:
        """SIGTERM to one process and wait (SIGKILL after a deadline); its exit code."""
        process.signal(signal.SIGTERM)
        try:
            return process.wait(20 * self.scale)
        except subprocess.TimeoutExpired:
            process.signal(signal.SIGKILL)
            return process.wait(30)
        finally:
            if isinstance(process, Process) and process.popen.stdin is not None:
                process.popen.stdin.close()

    def stop_all(self) -> None:
        """SIGTERM to every process, then wait, last started first (the fork server's
        children before the server, the daemon before the rig); SIGKILL after a deadline."""
        for process in self.started:
            if process.name != "forkserver":
                process.signal(signal.SIGTERM)
        for process in reversed(self.started):
            if process.name == "forkserver":
                process.signal(signal.SIGTERM)
            try:
                process.wait(20 * self.scale)
            except subprocess.TimeoutExpired:
                process.signal(signal.SIGKILL)
                process.wait(30)
            if isinstance(process, Process) and process.popen.stdin is not None:
                process.popen.stdin.close()

    def logs(self) -> str:
        parts = []
        for process in self.started:
            code = process.returncode
            # the daemon and the rig in full (their last lines), a CLI command's reply briefly
            keep = 20000 if process.name in ("run", "simulate", "rig") else 600
            parts.append(f"==== {process.name} (pid {process.pid}, exit {code}): {process.stdout}")
            parts.append(process.output()[-keep:])
            parts.append(f"---- stderr {process.stderr}")
            parts.append(process.errors()[-keep:])
        return "\n".join(parts)


#: Where a test keeps its processes, for the report of a failure (conftest.py).
PROCESSES_KEY = pytest.StashKey[Processes]()


def add_process_logs(item: pytest.Item, report: pytest.TestReport) -> None:
    """A failing test's report gets the stdout and stderr of every process it started
    (called from the tiers' ``pytest_runtest_makereport`` hook wrappers)."""
    procs = item.stash.get(PROCESSES_KEY, None)
    if report.failed and procs is not None:
        report.sections.append(("process logs", procs.logs()))


@pytest.fixture
def processes(request: pytest.FixtureRequest, tmp_path: Path, scale: float) -> Iterator[Processes]:
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = Processes(logs, scale)
    request.node.stash[PROCESSES_KEY] = procs
    try:
        yield procs
    finally:
        procs.stop_all()


@dataclass(frozen=True)
class BusAddress:
    """The bus a test's processes meet on: python-can interface and channel.

    For ``udp_multicast``, a group and a UDP port of the test's own (hop limit 0); any other
    interface is shared by whatever else is on it (a bench's bus, ``vcan0``).
    """

    interface: str
    channel: str
    port: int = 0

    @property
    def multicast(self) -> bool:
        return self.interface == "udp_multicast"

    def rig_args(self) -> list[str]:
        """The bus options of ``accelgw simulate``."""
        args = ["--interface", self.interface, "--channel", self.channel]
        if self.multicast:
            args += ["--port", str(self.port), "--hop-limit", "0"]
        return args

    def source_toml(self) -> str:
        """The bus keys of the daemon's ``[source]`` table."""
        text = f'interface = "{self.interface}"\nchannel = "{self.channel}"\n'
        if self.multicast:
            text += f"multicast_port = {self.port}\nmulticast_hop_limit = 0\n"
        return text

    def open(self) -> can.BusABC:
        """A bus of the test process's own on the same channel (a monitor, a second station)."""
        if self.multicast:
            return can.Bus(
                interface="udp_multicast",
                channel=self.channel,
                port=self.port,
                hop_limit=0,
                receive_own_messages=False,
            )
        return can.Bus(
            interface=self.interface,
            channel=self.channel,
            receive_own_messages=False,
            ignore_config=True,
        )


def multicast_address() -> BusAddress:
    """A udp_multicast group and port no other test of this session uses."""
    # not seeded: concurrent test runs on one host must not pick the same port
    chooser = random.SystemRandom()
    while True:
        port = chooser.randint(*_PORT_RANGE)
        if port not in _used_ports:
            _used_ports.add(port)
            break
    group = f"239.{chooser.randint(1, 254)}.{chooser.randint(0, 255)}.{chooser.randint(1, 254)}"
    return BusAddress("udp_multicast", group, port)


@pytest.fixture
def bus_address(request: pytest.FixtureRequest) -> BusAddress:
    """The test's bus: from ``--interface`` and ``--channel``, else its own multicast group."""
    interface = str(request.config.getoption("--interface", default="udp_multicast"))
    channel = str(request.config.getoption("--channel", default="") or "")
    if interface == "udp_multicast" and not channel:
        return multicast_address()
    if not channel:
        raise pytest.UsageError(f"--channel: empty for --interface {interface}; give one (can0)")
    if interface == "udp_multicast":
        return BusAddress(interface, channel, multicast_address().port)
    return BusAddress(interface, channel)


def daemon_config(
    tmp: Path,
    bus: BusAddress,
    *,
    scale: float = 1.0,
    policy: str = "auto",
    fdir: str = "",
    ready_timeout_s: float = 20.0,
    rate_hz: float = RATE_HZ,
    source: str = "",
    extra: str = "",
) -> Path:
    """A configuration file for ``accelgw run`` on the test's bus, with its own state files.

    ``source`` is added to its ``[source]`` table, ``extra`` at its end (whole tables).
    """
    text = (
        "[source]\n"
        f"{bus.source_toml()}"
        f"{source}"
        f"sync_rate_hz = {rate_hz:g}\n"
        f"ready_timeout_s = {ready_timeout_s * scale:g}\n"
        "[fdir]\n"
        f"{fdir}"
        "[writeback]\n"
        f'policy = "{policy}"\n'
        "min_interval_s = 0.0\n"
        "[state]\n"
        f'journal = "{tmp / "state" / "journal.jsonl"}"\n'
        "[control]\n"
        f'socket = "{tmp / "run" / "control.sock"}"\n'
        "[service]\n"
        "status_interval_s = 1.0\n"
        f"{extra}"
    )
    path = tmp / "accelgw.toml"
    path.write_text(text)
    return path


def socket_path(tmp: Path) -> Path:
    return tmp / "run" / "control.sock"


def journal_path(tmp: Path) -> Path:
    return tmp / "state" / "journal.jsonl"


def start_rig(
    processes: Processes,
    tmp: Path,
    bus: BusAddress,
    faults: Sequence[str] = (),
    duration: float = 60.0,
    rate_hz: float = RATE_HZ,
    wait: bool = True,
) -> Process:
    """``accelgw simulate --loop`` on the test's bus; returns once it said it is ready
    (at once with ``wait=False``: `wait_until_ready` then waits for it)."""
    args = [
        "simulate",
        *bus.rig_args(),
        "--rate",
        f"{rate_hz:g}",
        "--duration",
        f"{duration:g}",
        "--nvm",
        str(tmp / "nvm"),
        "--loop",
    ]
    for fault in faults:
        args += ["--fault", fault]
    rig = processes.start("simulate", args)
    if wait:
        wait_until_ready(rig, processes.scale)
    return rig


def wait_until_ready(rig: Process, scale: float) -> None:
    """Until ``accelgw simulate`` printed its ready line (its nodes booted)."""

    def ready() -> bool:
        assert rig.alive(), f"accelgw simulate exited with {rig.returncode}"
        return "ready:" in rig.output()

    wait_for(ready, 60 * scale, "the rig's ready line")


def status(sock: Path, timeout: float = 5.0) -> dict[str, Any] | None:
    """The daemon's status reply, or None while it does not answer."""
    try:
        return ControlClient(sock, timeout=timeout).request("status")
    except DaemonUnreachable:
        return None


#: Starts of a daemon that gave up on a node's set-up (see start_daemon), tried again.


def start_daemon(
    processes: Processes,
    config: Path,
    sock: Path,
    env: dict[str, str] | None = None,
    forked: bool = False,
) -> Process | ForkedProcess:
    """``accelgw run --config CONFIG``; returns once its control socket answers.

    A node that misses the SDO answers of its set-up on a loaded machine is read again by the
    CANopen source once it answers (heartbeat or TPDO), so one start is enough.
    """
    args = ["run", "--config", str(config)]
    if forked:
        daemon: Process | ForkedProcess = processes.start_forked("run", args)
    else:
        daemon = processes.start("run", args, env=env)
    wait_until_serving(daemon, sock, processes.scale)
    return daemon


def wait_until_serving(daemon: Process | ForkedProcess, sock: Path, scale: float) -> dict[str, Any]:
    def serving() -> dict[str, Any] | None:
        assert daemon.alive(), f"accelgw run exited with {daemon.returncode}"
        return status(sock) if sock.exists() else None

    return wait_for(serving, 90 * scale, "the daemon's control socket", interval=0.05)


def sensor(report: dict[str, Any], label: str) -> dict[str, Any]:
    return next(s for s in report["sensors"] if s["label"] == label)


def cli_json(processes: Processes, *args: str) -> dict[str, Any]:
    code, out, err = processes.cli(*args, "--json")
    assert code == 0, f"accelgw {' '.join(args)}: exit {code}: {err}"
    reply: dict[str, Any] = json.loads(out)
    return reply


class FrameMonitor(can.Listener):
    """The gateway's frames, as a bench tool would read them: decoded with the DBC, each
    frame checked for CRC and alive counter (`dbc.E2EChecker`).

    Attributes
    ----------
    health : list of (float, int, dict)
        Receive time (the kernel's, in `time.time` seconds), E2E counter and decoded signals of
        every usable Health frame.
    scale_events : list of dict
        Decoded ScaleFactorEvent frames.
    force_x : list of float
        ForceX (m/s^2) of every usable SpecificForceX frame that says Valid.
    checker : dbc.E2EChecker
    """

    def __init__(self, bus: BusAddress) -> None:
        self.codec = Codec()
        self.checker = E2EChecker(self.codec)
        self.health_id = self.codec.frame_id("Health")
        self.event_id = self.codec.frame_id("ScaleFactorEvent")
        self.force_x_id = self.codec.frame_id("SpecificForceX")
        self.force_x: list[float] = []
        self.health: list[tuple[float, int, dict[str, Any]]] = []
        self.scale_events: list[dict[str, Any]] = []
        self.bad: list[str] = []
        self._lock = threading.Lock()
        self._bus = bus.open()
        self._notifier = can.Notifier(self._bus, [self], timeout=0.1)

    def on_message_received(self, msg: can.Message) -> None:
        verdict = self.checker.check(msg.arbitration_id, msg.data)
        if verdict is None:
            return
        with self._lock:
            if verdict.status in (E2EStatus.CORRUPTED, E2EStatus.REPEATED):
                self.bad.append(f"{verdict.message}: {verdict.status.value}")
                return
            if msg.arbitration_id == self.health_id:
                signals = dict(self.codec.decode(msg.arbitration_id, msg.data))
                self.health.append((msg.timestamp, int(verdict.counter or 0), signals))
            elif msg.arbitration_id == self.event_id:
                self.scale_events.append(dict(self.codec.decode(msg.arbitration_id, msg.data)))
            elif msg.arbitration_id == self.force_x_id:
                force = self.codec.decode(msg.arbitration_id, msg.data)
                value = force["ForceX"]  # a named value (INVALID, ABOVE_MAX, ...) is no force
                if str(force["Valid"]) == "VALID" and isinstance(value, int | float):
                    self.force_x.append(float(value))

    def snapshot(self) -> list[tuple[float, int, dict[str, Any]]]:
        with self._lock:
            return list(self.health)

    def lost(self, message: str) -> int:
        with self._lock:
            return self.checker.lost_frames[message]

    def close(self) -> None:
        self._notifier.stop()
        self._bus.shutdown()


@pytest.fixture
def monitor(bus_address: BusAddress) -> Iterator[FrameMonitor]:
    frames = FrameMonitor(bus_address)
    try:
        yield frames
    finally:
        frames.close()
