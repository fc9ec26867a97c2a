"""Gateway: the service's cycle against a simulated rig, SYNC rate by SYNC rate.

``accelgw bench gateway [--quick] [--rates 200,400,...] [--seconds S] [--port P]
[--interface udp_multicast|virtual] [--json FILE]`` runs, by default, three processes on
python-can's ``udp_multicast`` interface (hop limit 0: the frames never leave the host), on a
UDP port of their own:

1. **the rig**: ``accelgw simulate --loop``, nine simulated CANopen nodes in a process of
   their own, so that their cost is not in the figures of the service;
2. **the service**: `gateway.service.GatewayService` in this process, as ``accelgw run``
   composes it (SYNC producer, CANopen source, ``Pipeline.step``, publisher, write-back,
   journal and control socket, in a temporary directory), its cycle driven by this process's
   main thread;
3. **python-can's own cost**: a ``can.Notifier`` with a listener that only counts, in a third
   process, on the same traffic at the same time (the baseline).

With ``--interface virtual`` the rig and the baseline are threads of this process on one
virtual channel instead (no msgpack, no datagrams, and a bus does not receive its own frames):
the service's CPU is then the sum of its own threads' CPU clocks, the rig's and the
baseline's threads are counted apart (`thread_roles`), but they share the interpreter lock
with the service and lengthen its latency.

For each SYNC rate of the ladder (200 to 1000 Hz and the two bus limits computed from the DBC,
see `bus_limit`), a new service runs for a warm-up and then for the measured window. Reported
per rate: SYNC cycles closed, complete ones, the missed ones (SYNC slots the scheduler skipped,
incomplete cycles, samples dropped from the queue), the service process's CPU per cycle and its
share of one core (``time.process_time`` deltas; the split between the cycle thread, the
receive thread and the SYNC thread from each thread's CPU clock), the latency from the moment
the source hands a sample over (in the receive thread, on the cycle's last TPDO) to the moment
its SpecificForce frames are sent (p50/p99), the baseline's CPU per frame, and the rig's CPU.

The latency is measured by wrapping, the product's code is unchanged: the source's delivery
method is wrapped on the instance to stamp the hand-over, the publisher's bus is replaced by a
proxy that stamps the send of the last SpecificForce frame, and the service's ``on_estimate``
hook pairs the two by the sample's cycle number. The stamps add a few clock reads, dict
operations and one comparison per frame sent to each cycle, inside the measured CPU. The
probe is attached once the service has started (its source exists only then): samples handed
over before, a backlog that a service slower than the SYNC may still be working through in the
window, are counted apart and have no hand-over latency.

A benchmark reports: a goal that is not met is printed as "NOT met" and the exit code stays 0.
It exits 1 only on a wrong result: a rate at which no cycle was closed or processed, or at
which no sample's SpecificForce frames were seen sent, or the baseline saw no frame (the
traffic did not reach it).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any, cast

from gateway.errors import UsageError

#: Bit rate of the bus whose limit is computed.
BITRATE = 1_000_000
#: The SYNC rates measured besides the bus limits.
DEFAULT_RATES: tuple[float, ...] = (200.0, 400.0, 600.0, 800.0, 1000.0)
#: Measured window per rate, s.
FULL_SECONDS = 60.0
QUICK_SECONDS = 3.0
#: Goals of issue 11: the bus limit sustained with at most this share of one core ...
TARGET_CPU_SHARE = 1.0 / 3.0
#: ... and a latency p99 of at most this, ms.
TARGET_P99_MS = 2.0
#: Multicast group of the three processes (python-can's IPv4 default); the port sets them apart.
GROUP = "239.74.163.2"
#: Where the rig and the baseline run: other processes (udp_multicast) or this one (virtual).
INTERFACES = ("udp_multicast", "virtual")
#: Limits of the options.
_SECONDS_LIMITS = (0.5, 3600.0)
_RATE_LIMITS = (10.0, 1000.0)  # the rig's and the configuration's SYNC limits
_MAX_RATES = 20
#: How long the rig and the baseline may take to say they are ready, s.
_READY_TIMEOUT_S = 120.0
#: The entry point as the installed script runs it (``-m gateway.cli`` loads the CLI twice).
_ACCELGW = "import sys; from gateway.cli import main; sys.exit(main())"
_BASELINE = "from gateway.bench.gateway import baseline_main; baseline_main()"


# ------------------------------------------------------------------------------ bus limit
def frame_bits(data_bytes: int, *, stuffing: bool) -> int:
    """Bits one classic CAN data frame with an 11-bit ID occupies on the bus.

    44 bits of frame (SOF, ID, RTR, IDE, r0, DLC, CRC and its delimiter, ACK, EOF) plus the
    data, plus 3 bits of interframe space; with ``stuffing``, the worst case of stuff bits:
    one per 4 bits after the first of the 34 + 8 n bits from SOF to the end of the CRC.

    Parameters
    ----------
    data_bytes : int
        The frame's DLC, 0..8.
    stuffing : bool
        Count the worst-case stuff bits (True) or none (False).
    """
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"data_bytes: value {data_bytes} outside 0..8")
    stuffed_span = 34 + 8 * data_bytes
    stuff = (stuffed_span - 1) // 4 if stuffing else 0
    return 44 + 8 * data_bytes + stuff + 3


@dataclass(frozen=True)
class BusLimit:
    """SYNC cycles per second a bus carries for one cycle's frames.

    Attributes
    ----------
    bitrate : int
        Bit/s.
    frames : tuple of (str, int, int)
        Each frame of a cycle: name, DLC, how many per cycle.
    bits_worst, bits_unstuffed : int
        Bits of one cycle with worst-case stuffing and without stuff bits.
    cycles_worst, cycles_unstuffed : float
        ``bitrate / bits``: the rate the bus carries in the worst case of stuffing, and the
        most it can ever carry.
    """

    bitrate: int
    frames: tuple[tuple[str, int, int], ...]
    bits_worst: int
    bits_unstuffed: int
    cycles_worst: float
    cycles_unstuffed: float


def cycle_frames() -> tuple[tuple[str, int, int], ...]:
    """The frames of one SYNC cycle, from the profile and the DBC: name, DLC, count."""
    from dbc import Codec
    from drivers import device_profile as P
    from gateway.publisher import PERIODIC

    codec = Codec()
    frames = [("SYNC", 1, 1), ("TPDO1", P.TPDO1.size, len(P.DEFAULT_NODE_IDS))]
    frames += [(name, int(codec.message(name).length), 1) for name in PERIODIC]
    for name in PERIODIC:
        if codec.is_extended(name):  # the 11-bit frame formula would not hold
            raise ValueError(f"DBC message {name}: extended ID; frame_bits counts 11-bit IDs")
    return tuple(frames)


def bus_limit(bitrate: int = BITRATE) -> BusLimit:
    """The limit of this traffic: SYNC (counter byte), nine TPDO1, the DBC's periodic frames.

    Heartbeats (nine 1-byte frames per heartbeat period) do not grow with the SYNC rate and
    are left out, as in docs/messages.md.
    """
    frames = cycle_frames()
    worst = sum(count * frame_bits(dlc, stuffing=True) for _, dlc, count in frames)
    plain = sum(count * frame_bits(dlc, stuffing=False) for _, dlc, count in frames)
    return BusLimit(bitrate, frames, worst, plain, bitrate / worst, bitrate / plain)


# ------------------------------------------------------------------------------ options
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``accelgw bench gateway``."""
    parser.add_argument(
        "--quick", action="store_true", help=f"{QUICK_SECONDS:g} s per rate instead of 60"
    )
    parser.add_argument(
        "--rates",
        default=None,
        metavar="HZ,...",
        help="SYNC rates, comma-separated (200,400,600,800,1000 and the two bus limits)",
    )
    parser.add_argument(
        "--seconds",
        type=float,
        default=None,
        help=f"measured window per rate, s (60; quick {QUICK_SECONDS:g})",
    )
    parser.add_argument(
        "--port", type=int, default=0, help="udp_multicast UDP port (0: a free one)"
    )
    parser.add_argument(
        "--interface",
        choices=INTERFACES,
        default=INTERFACES[0],
        help="udp_multicast: rig and baseline in processes of their own (default); virtual: "
        "as threads of this process, their CPU told apart by thread clocks",
    )
    parser.add_argument("--json", metavar="FILE", help="write the figures to FILE")


@dataclass(frozen=True)
class _Plan:
    rates: tuple[float, ...]
    seconds: float
    warmup_s: float
    port: int
    json_path: Path | None
    interface: str = "udp_multicast"


def _parse_rates(text: str) -> tuple[float, ...]:
    rates = []
    for part in text.split(","):
        try:
            rate = float(part)
        except ValueError:
            raise UsageError(f"--rates: value {part.strip()!r} is not a number") from None
        low, high = _RATE_LIMITS
        if not low <= rate <= high:
            raise UsageError(f"--rates: value {rate:g} outside {low:g}..{high:g} Hz")
        rates.append(rate)
    if len(rates) > _MAX_RATES:
        raise UsageError(f"--rates: {len(rates)} rates, at most {_MAX_RATES}")
    return tuple(sorted(set(rates)))


def default_rates(limit: BusLimit) -> tuple[float, ...]:
    """The ladder: 200..1000 Hz and both bus limits (whole cycles per second)."""
    limits = (math.floor(limit.cycles_worst), math.floor(limit.cycles_unstuffed))
    return tuple(sorted({*DEFAULT_RATES, *(float(r) for r in limits)}))


def _plan(args: argparse.Namespace, limit: BusLimit) -> _Plan:
    from gateway.bench.output import check_output_file

    seconds = args.seconds
    if seconds is None:
        seconds = QUICK_SECONDS if args.quick else FULL_SECONDS
    low, high = _SECONDS_LIMITS
    if not low <= seconds <= high:
        raise UsageError(f"--seconds: value {seconds:g} outside {low:g}..{high:g}")
    if not (args.port == 0 or 1024 <= args.port <= 65535):
        raise UsageError(f"--port: value {args.port} outside 1024..65535 (0: a free one)")
    rates = _parse_rates(args.rates) if args.rates is not None else default_rates(limit)
    json_path = check_output_file("--json", args.json) if args.json else None
    warmup = min(1.0, max(0.5, 0.1 * seconds))
    port = args.port or _free_udp_port()
    return _Plan(rates, float(seconds), warmup, port, json_path, args.interface)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("", 0))
        port: int = probe.getsockname()[1]
        return port


# ------------------------------------------------------------------------------ child processes
class _Child:
    """A child process of this benchmark that says one line when it is ready."""

    def __init__(self, argv: list[str], name: str, stderr: IO[str]) -> None:
        self.name = name
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("NOTIFY_SOCKET", None)  # a child must never speak for this process to systemd
        self.process = subprocess.Popen(
            argv,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
        )

    def line(self, timeout_s: float) -> str:
        """The child's next line of output; RuntimeError when it ends or stays silent."""
        stdout = self.process.stdout
        assert stdout is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([stdout], [], [], 0.5)
            if ready:
                text = stdout.readline()
                if not text:
                    break
                return text.rstrip("\n")
        code = self.process.poll()
        state = f"ended with status {code}" if code is not None else f"silent for {timeout_s:g} s"
        raise RuntimeError(f"{self.name}: {state}")

    def cpu_s(self) -> float:
        """The child's CPU time so far (user + system, from /proc); NaN where unreadable."""
        try:
            fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            return math.nan
        # after the command name: state is field 3, utime and stime fields 14 and 15
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def close(self) -> None:
        """Close its input (the baseline's signal to end), then stop it; kill it if stuck."""
        with contextlib.suppress(OSError):
            if self.process.stdin is not None:
                self.process.stdin.close()
        if self.process.poll() is None:
            self.process.terminate()
        try:
            self.process.wait(30.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(30.0)
        if self.process.stdout is not None:
            self.process.stdout.close()


def _start_rig(port: int, stderr: IO[str]) -> _Child:
    argv = [sys.executable, "-c", _ACCELGW, "simulate", "--interface", "udp_multicast"]
    argv += ["--channel", GROUP, "--port", str(port), "--hop-limit", "0", "--loop"]
    # the flight only gives the nodes their values: one at 1 kHz, looped, suits every rate
    argv += ["--rate", "1000", "--duration", "60"]
    rig = _Child(argv, "accelgw simulate", stderr)
    try:
        while not rig.line(_READY_TIMEOUT_S).startswith("accelgw simulate: ready:"):
            pass
    except BaseException:
        rig.close()
        raise
    return rig


class _Baseline:
    """python-can's own receive cost: a counting listener in a process of its own."""

    def __init__(self, port: int, stderr: IO[str]) -> None:
        argv = [sys.executable, "-c", _BASELINE, GROUP, str(port)]
        self.child = _Child(argv, "baseline listener", stderr)
        try:
            if self.child.line(_READY_TIMEOUT_S) != "ready":
                raise RuntimeError("baseline listener: unexpected first line")
        except BaseException:
            self.child.close()
            raise

    def mark(self) -> tuple[int, float]:
        """Frames counted and the listener process's CPU seconds, now."""
        stdin = self.child.process.stdin
        assert stdin is not None
        stdin.write("mark\n")
        stdin.flush()
        frames, cpu = self.child.line(30.0).split()
        return int(frames), float(cpu)

    def close(self) -> None:
        self.child.close()


def _counting_notifier(bus: Any) -> tuple[Any, Callable[[], int]]:
    """A ``can.Notifier`` on ``bus`` whose listener only counts; the notifier and the count."""
    import can

    class Counting(can.Listener):
        def __init__(self) -> None:
            self.frames = 0

        def on_message_received(self, msg: can.Message) -> None:
            self.frames += 1

    counting = Counting()
    return can.Notifier(bus, [counting]), lambda: counting.frames


def baseline_main(argv: Sequence[str] | None = None) -> None:
    """The baseline process: count every frame of the group and port, answer ``mark`` lines.

    It prints ``ready`` once its notifier runs, then for every ``mark`` line on its input one
    line ``FRAMES CPU_SECONDS``; it ends when its input closes.
    """
    import can

    group, port = list(sys.argv[1:] if argv is None else argv)
    bus = can.Bus(
        interface="udp_multicast", channel=group, port=int(port), hop_limit=0, ignore_config=True
    )
    notifier, frames = _counting_notifier(bus)
    try:
        sys.stdout.write("ready\n")
        sys.stdout.flush()
        for line in sys.stdin:
            if line.strip() == "mark":
                sys.stdout.write(f"{frames()} {time.process_time():.6f}\n")
                sys.stdout.flush()
    finally:
        notifier.stop()
        bus.shutdown()


class _Separate:
    """udp_multicast: the rig and the baseline in processes of their own."""

    interface = "udp_multicast"
    channel = GROUP
    in_process = False

    def __init__(self, port: int, stderr: IO[str]) -> None:
        self.baseline_threads: set[int] = set()
        self.rig = _start_rig(port, stderr)
        try:
            self.baseline = _Baseline(port, stderr)
        except BaseException:
            self.rig.close()
            raise

    def mark(self) -> tuple[int, float, float]:
        """Baseline frames, baseline CPU s and rig CPU s so far."""
        frames, cpu = self.baseline.mark()
        return frames, cpu, self.rig.cpu_s()

    def close(self) -> None:
        self.baseline.close()
        self.rig.close()


class _InProcess:
    """virtual: the rig and the baseline as threads of this process, told apart by thread."""

    interface = "virtual"
    in_process = True

    def __init__(self) -> None:
        import can

        from gateway.simulate import RigSimulation, SimulationConfig

        self.channel = f"accelgw-bench-gateway-{os.getpid()}"
        config = SimulationConfig(
            interface="virtual", channel=self.channel, rate_hz=1000.0, duration_s=60.0, loop=True
        )
        self.simulation = RigSimulation(config).start()
        try:
            before = set(_thread_clocks())
            self.bus = can.Bus(
                interface="virtual",
                channel=self.channel,
                receive_own_messages=False,
                ignore_config=True,
            )
            self.notifier, self._frames = _counting_notifier(self.bus)
            self.baseline_threads = set(_thread_clocks()) - before
        except BaseException:
            self.simulation.close()
            raise

    def mark(self) -> tuple[int, float, float]:
        """Baseline frames so far; the CPU comes from the thread clocks (NaN here)."""
        return self._frames(), math.nan, math.nan

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()
        self.simulation.close()


# ------------------------------------------------------------------------------ the service
class _SendStamp:
    """The publisher's bus, seen through: stamps the send of one frame ID (monotonic clock)."""

    def __init__(self, bus: Any, frame_id: int) -> None:
        self._bus = bus
        self._frame_id = frame_id
        self.sent_at = math.nan

    def send(self, msg: Any, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)
        if msg.arbitration_id == self._frame_id:
            self.sent_at = time.monotonic()


class _LatencyProbe:
    """Hand-over and send stamps of each sample, paired by its cycle number."""

    def __init__(self) -> None:
        self.handed: dict[int, float] = {}
        self.recording = False
        self.handover_ms: list[float] = []
        self.sync_ms: list[float] = []
        #: samples of the window handed over before the probe was attached (a backlog from
        #: the service's start that the cycle has not caught up with)
        self.unstamped = 0
        self.stamp: _SendStamp | None = None

    def attach(self, service: Any) -> None:
        """Wrap the source's delivery and the publisher's bus of a started service."""
        from dbc import FORCE_AXES

        source = cast(Any, service.source)
        deliver: Callable[[Any], None] = source._deliver
        handed = self.handed
        clock = time.monotonic

        def stamped_deliver(sample: Any) -> None:
            handed[sample.seq] = clock()
            deliver(sample)

        source._deliver = stamped_deliver
        publisher = cast(Any, service.publisher)
        last_force_id = publisher.codec.frame_id(FORCE_AXES[-1])
        self.stamp = _SendStamp(publisher.bus, last_force_id)
        publisher.bus = self.stamp

    def on_estimate(self, sample: Any, estimate: Any) -> None:
        """The service's hook, called after the sample's frames went out."""
        handed = self.handed.pop(sample.seq, None)
        if self.stamp is None:
            return
        if not self.recording or handed is None:
            self.unstamped += int(self.recording)
            self.stamp.sent_at = math.nan
            return
        sent, self.stamp.sent_at = self.stamp.sent_at, math.nan  # a sample sent nothing: no pair
        if math.isfinite(sent):
            self.handover_ms.append(1e3 * (sent - handed))
            self.sync_ms.append(1e3 * (sent - sample.t))


#: Names of the service's own threads besides the cycle thread and its notifier thread.
_SERVICE_THREADS = (
    "canopen-source-sync",
    "canopen-source-sdo",
    "accelgw-writeback",
    "control-accept",
    "control-client",
)
#: Roles a thread's CPU is counted under.
ROLES = ("cycle", "receive", "sync", "service_other", "rig", "baseline")


def _thread_clocks() -> dict[int, tuple[str, float]]:
    """CPU seconds of every thread of this process so far: ident -> (name, seconds)."""
    out: dict[int, tuple[str, float]] = {}
    if not hasattr(time, "pthread_getcpuclockid"):
        return out
    for thread in threading.enumerate():
        if thread.ident is None:
            continue
        try:
            out[thread.ident] = (
                thread.name,
                time.clock_gettime(time.pthread_getcpuclockid(thread.ident)),
            )
        except OSError:  # the thread ended meanwhile
            continue
    return out


def thread_roles(
    before: dict[int, tuple[str, float]],
    after: dict[int, tuple[str, float]],
    preexisting: set[int],
    baseline: set[int],
) -> dict[str, float]:
    """CPU seconds spent between two `_thread_clocks` snapshots, by role.

    The service's threads are known by name (the SYNC thread, the SDO worker, write-back,
    control) and its receive thread is the python-can notifier thread that did not exist
    before the service (``preexisting``); the main thread is the cycle thread. ``baseline``
    holds the counting notifier's thread; every other thread is the in-process rig's (its
    notifier, the nodes' heartbeat tasks) and counted under "rig".
    """
    roles = dict.fromkeys(ROLES, 0.0)
    main = threading.main_thread().ident
    for ident, (name, cpu) in after.items():
        spent = cpu - before[ident][1] if ident in before else cpu
        if ident == main:
            role = "cycle"
        elif ident in baseline:
            role = "baseline"
        elif name == "canopen-source-sync":
            role = "sync"
        elif name.startswith("Notifier for bus") and ident not in preexisting:
            role = "receive"
        elif name in _SERVICE_THREADS:
            role = "service_other"
        else:
            role = "rig"
        roles[role] += spent
    return roles


def _service_config(interface: str, channel: str, rate: float, port: int, workdir: Path) -> Any:
    from gateway.config import GatewayConfig

    return GatewayConfig().replace(
        source={
            "interface": interface,
            "channel": channel,
            "multicast_port": port,
            "multicast_hop_limit": 0,
            "sync_rate_hz": rate,
        },
        state={
            "journal": str(workdir / "journal.jsonl"),
            "calibration_file": str(workdir / "calibration.json"),
        },
        control={"socket": str(workdir / "control.sock")},
        service={"log_level": "warning"},
    )


@dataclass
class RateResult:
    """The figures of one SYNC rate (window after the warm-up)."""

    rate_hz: float
    seconds: float
    expected_cycles: int
    cycles: int
    complete: int
    incomplete: int
    overruns: int
    dropped: int
    missed: int
    late: int
    processed: int
    published_frames: int
    cpu_us_per_cycle: float
    cpu_share: float
    process_cpu_share: float
    cpu_us_cycle_thread: float
    cpu_us_receive_thread: float
    cpu_us_sync_thread: float
    latency_samples: int
    latency_unstamped: int
    latency_p50_ms: float
    latency_p99_ms: float
    sync_to_frames_p50_ms: float
    sync_to_frames_p99_ms: float
    baseline_frames: int
    baseline_cpu_us_per_frame: float
    rig_cpu_share: float


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    import numpy as np

    return float(np.percentile(np.asarray(values), q))


def measure_rate(
    rate: float, plan: _Plan, env: _Separate | _InProcess, workdir: Path
) -> RateResult:
    """A fresh service at ``rate`` Hz: warm-up, then the measured window.

    Its CPU is the process's with the rig and the baseline in processes of their own, and the
    sum of its own threads' clocks when they are threads of this process (`thread_roles`).
    """
    from gateway.service import GatewayService
    from gateway.systemd import SystemdNotifier

    probe = _LatencyProbe()
    workdir.mkdir()
    preexisting = set(_thread_clocks())
    service = GatewayService(
        _service_config(env.interface, env.channel, rate, plan.port, workdir),
        notifier=SystemdNotifier(""),
        on_estimate=probe.on_estimate,
    )
    with service:
        probe.attach(service)
        source = cast(Any, service.source)
        end = time.monotonic() + plan.warmup_s
        while time.monotonic() < end:
            service.cycle(0.1)
        s0, n0 = source.counters(), service.counters.cycles
        f0 = service.counters.published_frames
        b0, clocks0 = env.mark(), _thread_clocks()
        probe.recording = True
        cpu0, wall0 = time.process_time(), time.monotonic()
        end = wall0 + plan.seconds
        while time.monotonic() < end:
            service.cycle(0.1)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        probe.recording = False
        s1, n1 = source.counters(), service.counters.cycles
        f1 = service.counters.published_frames
        b1, clocks1 = env.mark(), _thread_clocks()
    cycles = s1.cycles - s0.cycles
    complete = s1.complete - s0.complete
    overruns = s1.overruns - s0.overruns
    dropped = s1.samples_dropped - s0.samples_dropped
    per_cycle = 1e6 / cycles if cycles else math.nan
    frames = b1[0] - b0[0]
    roles = thread_roles(clocks0, clocks1, preexisting, env.baseline_threads)
    process_cpu = cpu
    if env.in_process:
        cpu = roles["cycle"] + roles["receive"] + roles["sync"] + roles["service_other"]
        baseline_cpu, rig_cpu = roles["baseline"], roles["rig"]
    else:
        baseline_cpu, rig_cpu = b1[1] - b0[1], b1[2] - b0[2]
    return RateResult(
        rate_hz=rate,
        seconds=wall,
        expected_cycles=round(rate * wall),
        cycles=cycles,
        complete=complete,
        incomplete=cycles - complete,
        overruns=overruns,
        dropped=dropped,
        missed=overruns + (cycles - complete) + dropped,
        late=sum(s1.late) - sum(s0.late),
        processed=n1 - n0,
        published_frames=f1 - f0,
        cpu_us_per_cycle=cpu * per_cycle,
        cpu_share=cpu / wall,
        process_cpu_share=process_cpu / wall,
        cpu_us_cycle_thread=roles["cycle"] * per_cycle,
        cpu_us_receive_thread=roles["receive"] * per_cycle,
        cpu_us_sync_thread=roles["sync"] * per_cycle,
        latency_samples=len(probe.handover_ms),
        latency_unstamped=probe.unstamped,
        latency_p50_ms=_percentile(probe.handover_ms, 50),
        latency_p99_ms=_percentile(probe.handover_ms, 99),
        sync_to_frames_p50_ms=_percentile(probe.sync_ms, 50),
        sync_to_frames_p99_ms=_percentile(probe.sync_ms, 99),
        baseline_frames=frames,
        baseline_cpu_us_per_frame=1e6 * baseline_cpu / frames if frames else math.nan,
        rig_cpu_share=rig_cpu / wall,
    )


# ------------------------------------------------------------------------------ report
@dataclass(frozen=True)
class Verdict:
    """The highest rate sustained with no missed cycle, and the goals at the bus limit."""

    highest_sustained_hz: float | None
    goal_rate_hz: float
    measured_at_goal_rate: bool
    sustained: bool
    cpu_share: float
    p99_ms: float
    cpu_goal_met: bool
    latency_goal_met: bool


def verdict(results: Sequence[RateResult], limit: BusLimit) -> Verdict:
    """Goals evaluated at the most cycles the bus can carry (no stuff bits), rounded down."""
    sustained = [r.rate_hz for r in results if r.missed == 0 and r.cycles > 0]
    goal_rate = float(math.floor(limit.cycles_unstuffed))
    at_goal = [r for r in results if r.rate_hz == goal_rate]
    if not at_goal:
        return Verdict(
            max(sustained) if sustained else None,
            goal_rate,
            False,
            False,
            math.nan,
            math.nan,
            False,
            False,
        )
    r = at_goal[0]
    return Verdict(
        highest_sustained_hz=max(sustained) if sustained else None,
        goal_rate_hz=goal_rate,
        measured_at_goal_rate=True,
        sustained=r.missed == 0,
        cpu_share=r.cpu_share,
        p99_ms=r.latency_p99_ms,
        cpu_goal_met=r.missed == 0 and r.cpu_share <= TARGET_CPU_SHARE,
        latency_goal_met=r.latency_p99_ms <= TARGET_P99_MS,
    )


def wrong_results(results: Sequence[RateResult]) -> list[str]:
    """What makes the run wrong rather than slow (exit 1), one line each."""
    out = []
    for r in results:
        if r.cycles == 0 or r.processed == 0:
            out.append(f"{r.rate_hz:g} Hz: no cycle closed or processed in {r.seconds:.1f} s")
        elif r.latency_samples == 0 and r.latency_unstamped == 0:
            out.append(f"{r.rate_hz:g} Hz: no sample's SpecificForce frames were seen sent")
        if r.baseline_frames == 0:
            out.append(f"{r.rate_hz:g} Hz: the baseline listener received no frame")
    return out


def _describe_limit(limit: BusLimit) -> list[str]:
    parts = " + ".join(
        f"{count} x {name} ({dlc} B)" if count > 1 else f"{name} ({dlc} B)"
        for name, dlc, count in limit.frames
    )
    return [
        f"bus limit at {limit.bitrate / 1e6:g} Mbit/s, 11-bit IDs, one cycle = {parts}:",
        f"  worst-case bit stuffing {limit.bits_worst} bits/cycle -> "
        f"{limit.cycles_worst:.1f} cycles/s; without stuff bits {limit.bits_unstuffed} "
        f"bits/cycle -> {limit.cycles_unstuffed:.1f} cycles/s",
    ]


def _describe_rate(r: RateResult, in_process: bool) -> list[str]:
    ratio = r.cpu_us_per_cycle / (10 * r.baseline_cpu_us_per_frame)
    backlog = (
        f"; {r.latency_unstamped} more handed over before the probe was attached"
        if r.latency_unstamped
        else ""
    )
    return [
        f"SYNC {r.rate_hz:g} Hz, {r.seconds:.1f} s: cycles {r.cycles} (expected "
        f"{r.expected_cycles}), complete {r.complete}, missed {r.missed} (overruns "
        f"{r.overruns}, incomplete {r.incomplete}, dropped {r.dropped}; late answers {r.late}); "
        f"processed {r.processed}, frames published {r.published_frames}",
        f"  service CPU {r.cpu_us_per_cycle:.0f} us/cycle = {100 * r.cpu_share:.1f} % of one "
        f"core (cycle thread {r.cpu_us_cycle_thread:.0f}, receive {r.cpu_us_receive_thread:.0f}, "
        f"SYNC {r.cpu_us_sync_thread:.0f} us/cycle); latency hand-over -> SpecificForce sent "
        f"p50 {r.latency_p50_ms:.3f} ms, p99 {r.latency_p99_ms:.3f} ms ({r.latency_samples} "
        f"samples{backlog}); SYNC -> sent p50 {r.sync_to_frames_p50_ms:.3f} ms, p99 "
        f"{r.sync_to_frames_p99_ms:.3f} ms",
        f"  python-can Notifier + counting listener: {r.baseline_cpu_us_per_frame:.1f} us CPU "
        f"per frame ({r.baseline_frames} frames, {r.baseline_frames / max(r.cycles, 1):.1f} per "
        f"cycle); service per cycle = {ratio:.1f} x its receive of 10 frames; "
        f"{'rig threads' if in_process else 'rig process'} {100 * r.rig_cpu_share:.1f} % of one "
        f"core{f', whole process {100 * r.process_cpu_share:.1f} %' if in_process else ''}",
    ]


def _describe_verdict(v: Verdict) -> list[str]:
    best = f"{v.highest_sustained_hz:g} Hz" if v.highest_sustained_hz is not None else "none"
    lines = [f"highest SYNC rate with no missed cycle: {best}"]
    if not v.measured_at_goal_rate:
        lines.append(
            f"goals at the bus limit ({v.goal_rate_hz:g} Hz): not measured (not in --rates)"
        )
        return lines
    lines.append(
        f"goal: bus limit {v.goal_rate_hz:g} Hz sustained at <= {100 * TARGET_CPU_SHARE:.1f} % "
        f"of one core: {'met' if v.cpu_goal_met else 'NOT met'} ("
        f"{'no missed cycle' if v.sustained else 'cycles missed'}, "
        f"{100 * v.cpu_share:.1f} %)"
    )
    lines.append(
        f"goal: latency p99 <= {TARGET_P99_MS:g} ms at {v.goal_rate_hz:g} Hz: "
        f"{'met' if v.latency_goal_met else 'NOT met'} ({v.p99_ms:.3f} ms)"
    )
    return lines


def _load() -> list[float]:
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else [math.nan] * 3


def _finite(value: Any) -> Any:
    """JSON has no NaN: None in its place, recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


@contextlib.contextmanager
def _environment(plan: _Plan, stderr: IO[str]) -> Iterator[_Separate | _InProcess]:
    env: _Separate | _InProcess = (
        _InProcess() if plan.interface == "virtual" else _Separate(plan.port, stderr)
    )
    try:
        yield env
    finally:
        env.close()


def run(args: argparse.Namespace) -> int:
    """Measure every rate of the ladder and print the figures; exit 1 only on a wrong result."""
    import can

    limit = bus_limit()
    plan = _plan(args, limit)
    load_before = _load()
    where = (
        "virtual bus; rig and baseline listener as threads of this process (their CPU told "
        "apart by thread clocks)"
        if plan.interface == "virtual"
        else f"udp_multicast port {plan.port} hop limit 0; rig and baseline listener in "
        "processes of their own"
    )
    print(
        f"accelgw bench gateway: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{os.cpu_count()} cores, load average {load_before[0]:.2f} at the start; Python "
        f"{platform.python_version()}, python-can {can.__version__}; {where}; "
        f"{plan.seconds:g} s per rate after {plan.warmup_s:g} s of warm-up",
        flush=True,
    )
    for line in _describe_limit(limit):
        print(line)
    results: list[RateResult] = []
    with tempfile.TemporaryDirectory(prefix="accelgw-bench-gateway-") as tmp:
        work = Path(tmp)
        with (work / "children.stderr").open("w") as stderr:
            try:
                with _environment(plan, stderr) as env:
                    for k, rate in enumerate(plan.rates):
                        result = measure_rate(rate, plan, env, work / f"rate-{k}")
                        results.append(result)
                        for line in _describe_rate(result, env.in_process):
                            print(line, flush=True)
            except RuntimeError as error:
                stderr.flush()
                tail = (work / "children.stderr").read_text()[-2000:]
                print(f"result: WRONG, {error}; its error output: {tail.strip() or 'none'}")
                return 1
    load_after = _load()
    v = verdict(results, limit)
    for line in _describe_verdict(v):
        print(line)
    print(f"load average {load_after[0]:.2f} at the end")
    wrong = wrong_results(results)
    for line in wrong:
        print(f"result: WRONG, {line}")
    if not wrong:
        print("result: correct, every rate closed, processed and published cycles")
    if plan.json_path is not None:
        doc = {
            "command": "accelgw bench gateway",
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": {
                "cores": os.cpu_count(),
                "python": platform.python_version(),
                "python_can": can.__version__,
                "load_average_before": load_before,
                "load_average_after": load_after,
            },
            "interface": plan.interface,
            "seconds_per_rate": plan.seconds,
            "warmup_s": plan.warmup_s,
            "bus_limit": asdict(limit),
            "rates": [asdict(r) for r in results],
            "verdict": asdict(v),
            "goals": {"cpu_share": TARGET_CPU_SHARE, "p99_ms": TARGET_P99_MS},
            "wrong": wrong,
        }
        plan.json_path.write_text(
            json.dumps(_finite(doc), indent=1, sort_keys=True) + "\n", encoding="utf-8"
        )
    return 1 if wrong else 0
