"""Replay: how many times real time ``accelgw replay`` reads a long capture.

``accelgw bench replay [--quick] [--minutes M] [--rate HZ] [--seed K] [--keep FILE]`` makes a
synthetic candump ``-L`` capture of a seeded standard flight (`fdir.scenario.Scenario`,
``seed-9``, nine nodes at ``--rate``: per cycle one SYNC with its counter and nine TPDO1
answers, plus every node's heartbeat every 100 ms and the start-up SDO reads of the scale
factors), then times `gateway.replay.replay_log` on it: reading the text, the cycle assembly,
the SDO scale factors and the pipeline in batch, all of it. Writing the capture is not timed.

Reported: frames and samples, wall clock and process CPU, frames per second, and the factor
over real time (flight seconds per wall-clock second). The target is at least 50 times real
time for 60 minutes at 200 Hz. A target that is not met is printed as "NOT met" with exit
code 0; only a wrong result exits 1 (a sample lost or incomplete, a scale factor not read).
"""

from __future__ import annotations

import argparse
import os
import platform
import struct
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers import device_profile as P
from fdir.geometry import SensorArray
from fdir.scenario import Scenario
from gateway.config import GatewayConfig
from gateway.replay import ReplaySetup, replay_log

#: The target: flight seconds replayed per wall-clock second.
TARGET_SPEED = 50.0
#: Cycles written per block of lines.
_BLOCK = 2000
#: Heartbeat period of the nodes, s (the daemon's default heartbeat_ms is 100).
_HEARTBEAT_S = 0.1
#: Epoch of the synthetic capture's time stamps (candump writes wall-clock seconds).
_T0 = 1_700_000_000.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``accelgw bench replay``."""
    parser.add_argument("--quick", action="store_true", help="a 2-minute capture")
    parser.add_argument(
        "--minutes", type=float, default=None, help="length of the capture (60; quick 2)"
    )
    parser.add_argument("--rate", type=float, default=200.0, help="SYNC rate, Hz (200)")
    parser.add_argument("--seed", type=int, default=9, help="flight seed (9)")
    parser.add_argument(
        "--keep", metavar="FILE", default=None, help="write the capture to FILE and keep it"
    )


def _check(args: argparse.Namespace) -> float:
    from gateway.cli import UsageError

    minutes = args.minutes if args.minutes is not None else (2.0 if args.quick else 60.0)
    if not 0.5 <= minutes <= 240.0:
        raise UsageError(f"--minutes: value {minutes} outside 0.5..240")
    if not 10.0 <= args.rate <= 1000.0:
        raise UsageError(f"--rate: value {args.rate} outside 10..1000 Hz")
    if args.seed < 0:
        raise UsageError(f"--seed: value {args.seed} must be >= 0")
    if args.keep is not None and not Path(args.keep).parent.is_dir():
        raise UsageError(f"--keep: {args.keep!r} is not in a directory")
    if args.keep is not None and not args.keep.endswith(".log"):
        raise UsageError(f"--keep: {args.keep!r} must end in .log (candump -L)")
    return minutes


def write_capture(path: Path, flight: Scenario, rate_hz: float) -> int:
    """Write ``flight`` as candump ``-L`` lines of nine nodes; returns the frames written."""
    n = flight.array.n
    raw32 = np.asarray(flight.raw, dtype="<f4")
    period = 1.0 / rate_hz
    gap = period / (2 * (n + 1))  # the answers come in within half a period
    node_ids = range(1, n + 1)
    tpdo_ids = [f"{P.TPDO1_BASE + node:03X}" for node in node_ids]
    heartbeat = [f"{P.HEARTBEAT_BASE + node:03X}#05" for node in node_ids]
    frames = 0
    with open(path, "w", encoding="ascii") as out:
        lines = []
        for j, node in enumerate(node_ids):  # the start-up reads of the scale factors
            k = float(flight.scale_factors[j])
            upload = bytes([0x43, 0x00, 0x21, 0x00]) + struct.pack("<f", k)
            sdo_id = P.SDO_TX_BASE + node
            lines.append(
                f"({_T0 - 1.0 + 0.001 * j:.6f}) can0 {sdo_id:03X}#{upload.hex().upper()}\n"
            )
        next_heartbeat = _T0
        count = raw32.shape[0]
        for start in range(0, count, _BLOCK):
            for k in range(start, min(start + _BLOCK, count)):
                t = _T0 + k * period
                counter = k % 240 + 1
                tail = f"00{counter:02X}"
                lines.append(f"({t:.6f}) can0 080#{counter:02X}\n")
                row = raw32[k].tobytes().hex().upper()
                for j in range(n):
                    value = row[8 * j : 8 * j + 8]
                    lines.append(f"({t + (j + 1) * gap:.6f}) can0 {tpdo_ids[j]}#{value}{tail}\n")
                if t >= next_heartbeat:
                    for j in range(n):
                        lines.append(f"({t + period / 2 + j * 1e-5:.6f}) can0 {heartbeat[j]}\n")
                    next_heartbeat += _HEARTBEAT_S
            frames += len(lines)
            out.writelines(lines)
            lines = []
    return frames


def run(args: argparse.Namespace) -> int:
    minutes = _check(args)
    array = SensorArray.preset("seed-9")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"replay benchmark: {minutes:g} min at {args.rate:g} Hz, {array.name} ({array.n} "
        f"nodes), seed {args.seed}; Python {platform.python_version()}, {os.cpu_count()} "
        f"cores, load average {load:.1f}"
    )
    flight = Scenario(array, seed=args.seed, duration=minutes * 60.0, rate_hz=args.rate)
    config = GatewayConfig().replace(source={"sync_rate_hz": args.rate}, fdir={"noise_sigma": 2e-3})
    setup = ReplaySetup.from_config(config, array, config_given=False)
    with tempfile.TemporaryDirectory(prefix="accelgw-bench-replay-") as workdir:
        path = Path(args.keep) if args.keep else Path(workdir) / "capture.log"
        w0 = time.perf_counter()
        frames = write_capture(path, flight, args.rate)
        size = path.stat().st_size
        print(
            f"capture: {frames} frames, {size / 1e6:.0f} MB, written in "
            f"{time.perf_counter() - w0:.1f} s (not timed)"
        )
        w0, c0 = time.perf_counter(), time.process_time()
        result = replay_log(path, setup)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    flight_s = len(flight) / args.rate
    speed = flight_s / wall
    print(
        f"replay: {result.samples} samples ({flight_s:.0f} s of flight) from "
        f"{result.log_counts.frames} frames in {wall:.1f} s wall, {cpu:.1f} s CPU: "
        f"{result.log_counts.frames / wall:,.0f} frames/s, {speed:.0f}x real time "
        f"({flight_s / cpu:.0f}x per core of CPU)"
    )
    print(f"target >= {TARGET_SPEED:g}x real time: {'met' if speed >= TARGET_SPEED else 'NOT met'}")
    wrong = []
    if result.samples != len(flight) or result.assembly.complete != len(flight):
        wrong.append(f"{result.assembly.complete} complete samples of {len(flight)}")
    if result.scale_sources != ["sdo"] * array.n:
        wrong.append(f"scale factors from {sorted(set(result.scale_sources))}, not the SDO reads")
    if wrong:
        print(f"result: WRONG: {'; '.join(wrong)}")
        return 1
    print(
        f"result: correct, every cycle complete; final mode {result.final_mode()}, "
        f"{len(result.run.events)} events"
    )
    return 0
