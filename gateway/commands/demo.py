"""``accelgw demo``: the main job on an embedded default.

A simulated rig of CANopen accelerometer nodes on a python-can virtual bus, read by the CANopen
source and diagnosed by the FDIR pipeline, in one process (see gateway.demo).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from gateway.cli import UsageError

DESCRIPTION = (
    "The main job on an embedded default: a simulated rig of CANopen accelerometer nodes on a "
    "python-can virtual bus, read by the CANopen source and diagnosed by the FDIR pipeline, in "
    "one process. Ctrl-C or SIGTERM stops it and releases the bus and its temporary files."
)


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "demo",
        help="simulated rig and the gateway service on a virtual bus (the main job)",
        # plain text: the module docstring's markup would show as it is
        description=DESCRIPTION,
    )
    parser.add_argument("--layout", default="seed-9", help="preset layout (default seed-9)")
    parser.add_argument("--duration", type=float, default=60.0, help="flight seconds (60)")
    parser.add_argument("--speed", type=float, default=2.0, help="bus speed in times real time (2)")
    parser.add_argument("--seed", type=int, default=2026, help="seed of the flight (2026)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gateway.demo import DemoConfig, run_demo

    try:
        config = DemoConfig(
            layout=args.layout, duration_s=args.duration, speed=args.speed, seed=args.seed
        )
    except ValueError as error:
        raise UsageError(str(error)) from None
    run_demo(config, sys.stdout)
    return 0
