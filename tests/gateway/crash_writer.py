"""Helper process of the crash-safety test: scale-factor writes until it is killed.

Usage::

    python crash_writer.py file JOURNAL CALIBRATION_FILE SEED
    python crash_writer.py sdo JOURNAL NVM_DIRECTORY SEED

It opens the journal and the store (the serial board's calibration file, or a simulated SDO
rig whose nodes keep their non-volatile memory in NVM_DIRECTORY), reconciles trusting the
device, then writes random plausible scale factors to random sensors through
:meth:`WriteBack.write_now` for ever. The test kills it with SIGKILL at random moments, so
nothing here cleans up on purpose.
"""

from __future__ import annotations

import random
import sys
from pathlib import Path
from typing import Any

from drivers.file_store import FileScaleStore
from gateway.journal import Journal
from gateway.writeback import WriteBack, WritePolicy, WriteRequest

N_SENSORS = 9
LABELS = tuple(f"S{i + 1}" for i in range(N_SENSORS))
FACTORY = (1.0,) * N_SENSORS
#: No rate limit and no pause between retries: as many writes per second as the store allows.
POLICY = WritePolicy(min_interval_s=0.0, retry_backoff_s=0.0)
#: Scale factors written stay well inside the plausibility limit (2 % by default).
SPREAD = 0.015


def open_sdo_store(nvm: Path, channel: str) -> Any:
    """A simulated rig of nine nodes and an SDO store talking to it, on one virtual channel."""
    import can
    import canopen

    from drivers.sdo_store import SdoScaleStore
    from drivers.simulated_node import SimulatedRig

    rig = SimulatedRig.on_virtual_bus(
        channel, lambda c, k: 0.0, node_ids=range(1, N_SENSORS + 1), store_dir=nvm
    ).start()
    bus = can.Bus(
        interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
    )
    network: Any = canopen.Network(bus)
    network.connect()
    store = SdoScaleStore(network, range(1, N_SENSORS + 1), timeout_s=0.5, attempts=3)
    return rig, store


def main(argv: list[str]) -> int:
    kind, journal_path, store_path, seed_text = argv
    rng = random.Random(int(seed_text))
    store: Any
    if kind == "file":
        store = FileScaleStore(store_path, N_SENSORS)
    else:
        _rig, store = open_sdo_store(Path(store_path), f"crash-{seed_text}")
    journal = Journal(journal_path)
    writeback = WriteBack(store, journal, POLICY, LABELS, FACTORY)
    writeback.reconcile(trust="device")
    while True:
        sensor = rng.randrange(N_SENSORS)
        value = 1.0 + rng.uniform(-SPREAD, SPREAD)
        writeback.write_now(WriteRequest(sensor, value, "recalibrated"))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
