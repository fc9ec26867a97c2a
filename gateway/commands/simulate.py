"""``accelgw simulate``: the simulated rig as a process of its own (see gateway.simulate).

Nine simulated CANopen accelerometer nodes on a python-can bus, following the SYNC of the
gateway in another process; the flight, its faults and the nodes' memory from the options.
SIGINT and SIGTERM stop it cleanly (exit 0).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from types import FrameType
from typing import Any

from gateway.cli import UsageError


def register(sub: Any) -> None:
    from gateway.simulate import FAULT_SYNTAX, UDP_DEFAULT_PORT

    parser: argparse.ArgumentParser = sub.add_parser(
        "simulate",
        help="simulated rig of CANopen nodes on a bus, for a gateway in another process",
        description=__doc__,
    )
    parser.add_argument(
        "--interface",
        default="udp_multicast",
        help="python-can interface: udp_multicast (default; processes on one host), "
        "socketcan, virtual (one process only)",
    )
    parser.add_argument(
        "--channel",
        default="",
        help="channel (udp_multicast: a multicast group, python-can's default "
        "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173; socketcan: vcan0)",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=UDP_DEFAULT_PORT,
        help=f"udp_multicast UDP port ({UDP_DEFAULT_PORT}); a distinct one keeps rigs apart",
    )
    parser.add_argument(
        "--hop-limit",
        type=int,
        default=0,
        help="udp_multicast IP hop limit (0: the frames never leave this host)",
    )
    parser.add_argument("--layout", default="seed-9", help="preset layout (seed-9)")
    parser.add_argument("--duration", type=float, default=60.0, help="flight seconds (60)")
    parser.add_argument(
        "--rate", type=float, default=200.0, help="flight sample rate, one sample per SYNC (200)"
    )
    parser.add_argument("--seed", type=int, default=2026, help="seed of the flight (2026)")
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help=f"inject a fault (repeatable): {FAULT_SYNTAX}",
    )
    parser.add_argument(
        "--nvm",
        default=None,
        metavar="DIR",
        help="directory of the nodes' non-volatile memory (default: a temporary one)",
    )
    parser.add_argument(
        "--node-ids",
        default="",
        metavar="IDS",
        help="comma-separated node IDs in layout order (default 1..n)",
    )
    parser.add_argument("--loop", action="store_true", help="repeat the flight until stopped")
    parser.set_defaults(func=run)


def _node_ids(text: str) -> tuple[int, ...]:
    if not text:
        return ()
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise UsageError(f"node-ids: {text!r} is not a comma-separated list of integers") from None


def run(args: argparse.Namespace) -> int:
    from drivers.errors import DriverError
    from gateway.simulate import SimulationConfig, run_simulation

    try:
        config = SimulationConfig(
            interface=args.interface,
            channel=args.channel,
            port=args.port,
            hop_limit=args.hop_limit,
            layout=args.layout,
            duration_s=args.duration,
            rate_hz=args.rate,
            seed=args.seed,
            faults=tuple(args.fault),
            nvm_dir=args.nvm,
            loop=args.loop,
            node_ids=_node_ids(args.node_ids),
        )
    except ValueError as error:
        raise UsageError(str(error)) from None
    stop = threading.Event()

    def request_stop(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        run_simulation(config, sys.stdout, stop)
    except (ValueError, DriverError) as error:  # rig set-up: a fault naming no node, no bus
        raise UsageError(str(error)) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
