"""The CANopen source and the SDO store against nine nodes in another process, on vcan0.

The in-process virtual bus cannot show that frames survive the kernel's CAN stack (DLC, CAN
ids, ordering between processes); these tests can. Rates are lower than on the bench: the VM
that provides vcan0 here runs under software emulation.
"""

from __future__ import annotations

import struct
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from drivers.canopen_source import CanopenSource, SourceConfig
from drivers.device_profile import float32
from drivers.sample import Sample

Stream = Callable[[int, int], float]
StartRig = Callable[[], object]

RATE_HZ = 10.0
CONFIG = SourceConfig(sync_rate_hz=RATE_HZ, deadline_s=0.5, sdo_timeout_s=1.0)


def open_source(channel: str) -> CanopenSource:
    bus = can.Bus(interface="socketcan", channel=channel, ignore_config=True)
    return CanopenSource(bus, CONFIG, own_bus=True)


def collect(source: CanopenSource, seconds: float) -> list[Sample]:
    samples: list[Sample] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        sample = source.read(0.1)
        if sample is not None:
            samples.append(sample)
    return samples


def test_samples_cross_the_kernel_bit_exact(
    start_rig: StartRig, stream: Stream, vcan_channel: str
) -> None:
    start_rig()
    with open_source(vcan_channel) as source:
        samples = collect(source, 6.0)
        counters = source.counters()
    assert len(samples) >= 0.8 * 6.0 * RATE_HZ
    complete = [s for s in samples if s.complete]
    assert len(complete) >= 0.95 * len(samples), counters
    for sample in complete:
        for channel in range(9):
            expected = float32(stream(channel, sample.seq))
            assert sample.raw[channel] == expected, (sample.seq, channel)
    assert counters.malformed == (0,) * 9


def test_scale_factor_write_is_stored_across_a_restart(
    start_rig: StartRig, vcan_channel: str
) -> None:
    rig = start_rig()
    with open_source(vcan_channel) as source:
        collect(source, 0.5)
        before = source.store.read(4)
        written = source.store.write(4, scale=before.scale * 1.0025)
        assert written.scale == float32(before.scale * 1.0025)
    rig.stop()  # type: ignore[attr-defined]
    start_rig()  # same store directory: the restarted node reloads what was stored
    with open_source(vcan_channel) as source:
        collect(source, 0.5)
        assert source.store.read(4).scale == written.scale
        assert source.store.read(3).scale == before.scale  # its neighbour untouched


def test_python_can_logger_records_readable_traffic(
    start_rig: StartRig, stream: Stream, vcan_channel: str, tmp_path: Path
) -> None:
    log = tmp_path / "traffic.asc"
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "socketcan", "-c", vcan_channel, "-f", str(log)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        start_rig()
        time.sleep(1.0)  # the logger is up before the first SYNC
        with open_source(vcan_channel) as source:
            samples = collect(source, 3.0)
    finally:
        logger.send_signal(2)  # SIGINT: the logger flushes and closes its file
        logger.wait(timeout=20)
    assert samples
    frames = list(can.LogReader(str(log)))
    syncs = [f for f in frames if f.arbitration_id == 0x80]
    tpdo = [f for f in frames if 0x181 <= f.arbitration_id <= 0x189]
    assert len(syncs) >= len(samples) > 0
    assert len(tpdo) >= 9 * len(samples) * 0.95
    # the first answers of node 1 decode to the stream, read from the log file alone
    node1 = [f for f in tpdo if f.arbitration_id == 0x181][:5]
    for k, frame in enumerate(node1):
        (value,) = struct.unpack_from("<f", bytes(frame.data))
        assert value == pytest.approx(float32(stream(0, k)), abs=0)
