"""The CANopen source over python-can's slcan interface, against a simulated adapter on a pty."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable

import pytest

from drivers import profile as P
from drivers.canopen_source import CanopenSource, SourceConfig
from drivers.errors import DriverConfigError
from drivers.sample import Sample
from drivers.simulated_node import SimulatedRig
from drivers.slcan import SimulatedSlcanAdapter, open_slcan_bus


def value(channel: int, k: int) -> float:
    return P.float32(100.0 * channel - k / 3.0)


def test_source_over_slcan(channel: str, until: Callable[..., bool]) -> None:
    with (
        SimulatedRig.on_virtual_bus(channel, value) as rig,
        SimulatedSlcanAdapter.on_virtual_bus(channel) as adapter,
    ):
        bus = open_slcan_bus(adapter.port_name, 500_000, sleep_after_open=0.0)
        config = SourceConfig(sync_rate_hz=50.0, deadline_s=0.1, sdo_timeout_s=0.2)
        samples: list[Sample] = []
        with CanopenSource(bus, config, own_bus=True) as source:
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                sample = source.read(0.1)
                if sample is not None:
                    samples.append(sample)
            calibrations = list(source.calibrations)
        assert "S6" in adapter.commands and "O" in adapter.commands
    assert len(samples) >= 30
    assert all(s.complete for s in samples)
    for s in samples:
        assert s.raw == tuple(value(c, s.seq) for c in range(9))
        assert [rig[c].sent[s.seq].data[:4] for c in range(9)] == [
            P.TPDO1.pack(v, 0, 0)[:4] for v in s.raw
        ]
    assert all(c is not None and c.scale == 1.0 for c in calibrations)


def test_adapter_answers_and_rejects(channel: str, until: Callable[..., bool]) -> None:
    with SimulatedSlcanAdapter.on_virtual_bus(channel) as adapter:
        fd = os.open(adapter.port_name, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            os.write(fd, b"V\rt12\rO\rt1232AABB\rX\r")
            replies = b""
            deadline = time.monotonic() + 2.0
            while replies.count(b"\r") + replies.count(b"\a") < 5 and time.monotonic() < deadline:
                time.sleep(0.01)
                with contextlib.suppress(BlockingIOError):
                    replies += os.read(fd, 100)
        finally:
            os.close(fd)
    # version; a frame before "open" refused; open; frame sent; unknown command refused
    assert replies == b"V1013\r\a\rz\r\a"


def test_bitrate_checked() -> None:
    with pytest.raises(DriverConfigError, match="bitrate: value 400000 not an slcan bit rate"):
        open_slcan_bus("/dev/null", 400_000)
