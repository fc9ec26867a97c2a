"""A bench engineer's check of a node's scale factor: python canopen's RemoteNode, by SDO.

Usage: ``python tests/vcan/read_scale.py INTERFACE CHANNEL NODE_ID TIMEOUT_S``. Prints the
value of object 0x2100:00 (float32, the scale factor) as ``repr(float)``; exit 1 with one
line on stderr when the node does not answer. It uses the device's EDS and the canopen
library only, none of the project's code, so it reads what the node holds, not what the
gateway believes.
"""

from __future__ import annotations

import sys
from pathlib import Path

import canopen

EDS = Path(__file__).resolve().parents[2] / "drivers" / "accelerometer.eds"
SCALE_FACTOR = 0x2100


def main(argv: list[str]) -> int:
    if len(argv) != 5:
        print(f"usage: {argv[0]} INTERFACE CHANNEL NODE_ID TIMEOUT_S", file=sys.stderr)
        return 2
    interface, channel, node_id, timeout = argv[1], argv[2], int(argv[3]), float(argv[4])
    network = canopen.Network()
    network.connect(interface=interface, channel=channel)
    try:
        node = canopen.RemoteNode(node_id, str(EDS))
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = timeout
        node.sdo.MAX_RETRIES = 3
        try:
            value = node.sdo[SCALE_FACTOR].raw
        except canopen.SdoCommunicationError as error:
            print(f"node {node_id}: 0x{SCALE_FACTOR:04X}:00 not read: {error}", file=sys.stderr)
            return 1
        print(repr(float(value)))
    finally:
        network.disconnect()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
