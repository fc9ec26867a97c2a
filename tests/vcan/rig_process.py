"""A simulated rig of nine accelerometer nodes on a SocketCAN interface, as its own process.

Run by the vcan tier: ``python tests/vcan/rig_process.py CHANNEL STORE_DIR``. Prints ``READY``
once every node has booted, then serves until its standard input closes or SIGTERM comes.
The raw value of channel c at its k-th answered SYNC is :func:`stream`, which the test
process computes independently to check the values bit for bit.
"""

from __future__ import annotations

import signal
import sys
import threading

import can

from drivers.simulated_node import SimulatedRig


def stream(channel: int, k: int) -> float:
    """Distinct values per channel and SYNC (the tests import this function)."""
    return ((k * 7919 + channel * 104729) % 200_003) / 1024.0 - 97.0 + channel * 1e-3


def main(argv: list[str]) -> int:
    channel, store_dir = argv[1], argv[2]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    bus = can.Bus(interface="socketcan", channel=channel, ignore_config=True)
    with SimulatedRig(bus, stream, store_dir=store_dir, own_bus=True):
        print("READY", flush=True)
        # stdin closing (the test process ended or closed the pipe) also stops the rig
        threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
        stop.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
