"""Drivers: frames per second the CANopen source decodes, CPU per frame, and a real-time rig.

``accelgw bench drivers`` measures two things on python-can's virtual bus, in this process:

1. **Decode throughput.** N SYNC cycles (one SYNC and nine TPDO1 frames each) are queued on the
   source's bus before it starts; the clock runs from ``start()`` until the last cycle's
   sample is out. Every frame goes the whole receive path: ``bus.recv`` in the notifier thread,
   the dispatch table, ``struct.unpack``, the counter match, the cycle bookkeeping and the
   ``Sample``. Reported: frames per second (wall clock) and CPU microseconds per frame
   (process CPU time over the same span; only the notifier thread is busy). The issue's target
   is at least 20 000 frames/s on one core.
2. **Real-time rig.** Nine simulated nodes answer the source's SYNC at the given rate for a few
   seconds: samples, complete cycles, late and missing answers, scheduler overruns, and the
   process CPU load (the nine simulated nodes included, so an upper bound for the source).
"""

from __future__ import annotations

import argparse
import os
import platform
import struct
import threading
import time

import can

from drivers import device_profile as P
from drivers.canopen_source import CanopenSource, SourceConfig
from drivers.sample import Sample
from drivers.simulated_node import SimulatedRig
from gateway.errors import UsageError

#: The issue's target for the decode rate, frames per second on one core.
TARGET_FPS = 20_000.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``accelgw bench drivers``."""
    parser.add_argument("--quick", action="store_true", help="fewer frames, a shorter rig run")
    parser.add_argument(
        "--cycles", type=int, default=None, help="SYNC cycles decoded (10 frames each; 20000)"
    )
    parser.add_argument("--rate", type=float, default=200.0, help="rig SYNC rate, Hz (200)")
    parser.add_argument("--seconds", type=float, default=None, help="rig run, s (5; quick: 2)")


def _check(args: argparse.Namespace) -> tuple[int, float]:
    cycles = args.cycles if args.cycles is not None else (2000 if args.quick else 20000)
    seconds = args.seconds if args.seconds is not None else (2.0 if args.quick else 5.0)
    if not 10 <= cycles <= 1_000_000:
        raise UsageError(f"--cycles: value {cycles} outside 10..1000000")
    if not 0.5 <= seconds <= 600.0:
        raise UsageError(f"--seconds: value {seconds} outside 0.5..600")
    if not 1.0 <= args.rate <= 1000.0:
        raise UsageError(f"--rate: value {args.rate} outside 1..1000 Hz")
    return cycles, seconds


def decode_throughput(cycles: int) -> dict[str, float]:
    """Queue ``cycles`` SYNC cycles, then time the source draining them."""
    channel = f"bench-drivers-decode-{os.getpid()}"
    config = SourceConfig(
        sync_producer=False,
        sync_rate_hz=1.0,
        deadline_s=5.0,
        heartbeat_ms=None,
        read_calibration=False,
        check_mapping=False,
        start_nodes=False,
        offline_after_misses=1_000_000,
        sample_queue=16,
    )
    done = threading.Event()
    delivered = [0]

    def on_sample(sample: Sample) -> None:
        delivered[0] += 1
        if delivered[0] >= cycles - 1:
            done.set()

    source_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    sender = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    source = CanopenSource(source_bus, config, on_sample=on_sample, own_bus=True)
    try:
        sync = can.Message(arbitration_id=P.SYNC_COB_ID, is_extended_id=False, data=b"\x01")
        tpdos = [
            can.Message(arbitration_id=P.TPDO1_BASE + n, is_extended_id=False, data=b"")
            for n in P.DEFAULT_NODE_IDS
        ]
        for k in range(cycles):
            counter = k % 240 + 1
            sync.data = bytearray([counter])
            sender.send(sync)
            for i, msg in enumerate(tpdos):
                msg.data = bytearray(struct.pack("<fBB", k + i / 16.0, 0, counter))
                sender.send(msg)
        frames = cycles * (1 + len(tpdos))
        cpu0, wall0 = time.process_time(), time.perf_counter()
        source.start()
        if not done.wait(600.0):
            raise RuntimeError("decode benchmark: the source stopped before the last cycle")
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        counters = source.counters()
    finally:
        source.close()
        sender.shutdown()
    return {
        "frames": float(frames),
        "wall_s": wall,
        "fps": frames / wall,
        "cpu_us_per_frame": 1e6 * cpu / frames,
        "complete": float(counters.complete),
        "cycles": float(counters.cycles),
        "malformed": float(sum(counters.malformed)),
        "late": float(sum(counters.late)),
    }


def realtime_rig(rate: float, seconds: float) -> dict[str, float]:
    """Nine simulated nodes at ``rate`` Hz for ``seconds`` s."""
    channel = f"bench-drivers-rig-{os.getpid()}"

    def stream(c: int, k: int) -> float:
        return c + k * 1e-3

    rig = SimulatedRig.on_virtual_bus(channel, stream)
    bus = can.Bus(
        interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
    )
    source = CanopenSource(bus, SourceConfig(sync_rate_hz=rate), own_bus=True)
    samples = 0
    with rig, source:
        cpu0, wall0 = time.process_time(), time.perf_counter()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if source.read(0.1) is not None:
                samples += 1
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        counters = source.counters()
    return {
        "samples": float(samples),
        "cycles": float(counters.cycles),
        "complete": float(counters.complete),
        "late": float(sum(counters.late)),
        "missing": float(sum(counters.missing)),
        "overruns": float(counters.overruns),
        "cpu_percent": 100.0 * cpu / wall,
        "seconds": wall,
    }


def run(args: argparse.Namespace) -> int:
    """Run both measurements and print the figures."""
    cycles, seconds = _check(args)
    print(
        f"accelgw bench drivers: {time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, python-can {can.__version__}, virtual bus"
    )
    d = decode_throughput(cycles)
    per_core = 1e6 / d["cpu_us_per_frame"]
    verdict = "met" if min(d["fps"], per_core) >= TARGET_FPS else "NOT met"
    print(
        f"decode: {d['frames']:.0f} frames ({cycles} cycles of SYNC + 9 TPDO1) in "
        f"{d['wall_s']:.2f} s: {d['fps']:,.0f} frames/s wall clock; "
        f"{d['cpu_us_per_frame']:.1f} us CPU per frame = {per_core:,.0f} frames/s per core; "
        f"complete cycles {d['complete']:.0f}/{d['cycles']:.0f}"
    )
    print(f"target >= {TARGET_FPS:,.0f} frames/s on one core: {verdict}")
    r = realtime_rig(args.rate, seconds)
    print(
        f"rig: 9 simulated nodes, SYNC {args.rate:g} Hz, {r['seconds']:.1f} s: {r['samples']:.0f} "
        f"samples, complete {r['complete']:.0f}/{r['cycles']:.0f}, late {r['late']:.0f}, "
        f"missing {r['missing']:.0f}, overruns {r['overruns']:.0f}; process CPU "
        f"{r['cpu_percent']:.1f} % of one core (source and simulators together)"
    )
    return 0
