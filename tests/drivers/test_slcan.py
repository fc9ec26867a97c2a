"""The CANopen source over python-can's slcan interface, against a simulated adapter on a pty."""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable, Iterator

import can
import pytest

from drivers import device_profile as P
from drivers.can_bus import recover_interface
from drivers.canopen_source import CanopenSource, SourceConfig
from drivers.errors import DriverConfigError
from drivers.sample import Sample
from drivers.simulated_node import SimulatedRig
from drivers.slcan import RecoveringSlcanBus, SimulatedSlcanAdapter, open_slcan_bus
from tests.helpers import wait_until


def value(channel: int, k: int) -> float:
    return P.float32(100.0 * channel - k / 3.0)


def test_source_over_slcan(channel: str, until: Callable[..., bool]) -> None:
    with (
        SimulatedRig.on_virtual_bus(channel, value) as rig,
        SimulatedSlcanAdapter.on_virtual_bus(channel) as adapter,
    ):
        bus = open_slcan_bus(adapter.port_name, 500_000, sleep_after_open=0.0)
        # generous deadline and SDO timeout: the pty and a busy machine add their own delays
        config = SourceConfig(sync_rate_hz=50.0, deadline_s=0.5, sdo_timeout_s=0.5)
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
            replies = bytearray()

            def five_replies() -> bool:
                with contextlib.suppress(BlockingIOError):
                    replies.extend(os.read(fd, 100))
                return replies.count(b"\r") + replies.count(b"\a") >= 5

            wait_until(five_replies, what="the adapter's five replies")
        finally:
            os.close(fd)
    # version; a frame before "open" refused; open; frame sent; unknown command refused
    assert bytes(replies) == b"V1013\r\a\rz\r\a"


def test_bitrate_checked() -> None:
    with pytest.raises(DriverConfigError, match="bitrate: value 400000 not an slcan bit rate"):
        open_slcan_bus("/dev/null", 400_000)


# ------------------------------------------------------------------ line noise (issue 12.1)
@contextlib.contextmanager
def _source_over_slcan(
    channel: str, *, plain_python_can: bool = False
) -> Iterator[tuple[SimulatedSlcanAdapter, CanopenSource]]:
    with (
        SimulatedRig.on_virtual_bus(channel, value),
        SimulatedSlcanAdapter.on_virtual_bus(channel) as adapter,
    ):
        if plain_python_can:  # python-can's own slcan bus, without RecoveringSlcanBus's fixes
            bus = can.Bus(
                interface="slcan",
                channel=adapter.port_name,
                bitrate=500_000,
                sleep_after_open=0.0,
                ignore_config=True,
            )
        else:
            bus = open_slcan_bus(adapter.port_name, 500_000, sleep_after_open=0.0)
        config = SourceConfig(sync_rate_hz=50.0, deadline_s=0.1, sdo_timeout_s=0.5)
        with CanopenSource(bus, config, own_bus=True) as source:
            yield adapter, source


def _samples_with_all_channels(source: CanopenSource, count: int, timeout: float) -> int:
    """Read until ``count`` complete samples arrived (or ``timeout``); return how many did."""
    got = 0
    deadline = time.monotonic() + timeout
    while got < count and time.monotonic() < deadline:
        sample = source.read(0.1)
        if sample is not None and sample.complete:
            got += 1
    return got


NOISE = [b"\xff", b"t18\xfe\xff\r", b"\x80\x81"]  # a lone byte, noise in a line, two bytes


def test_noise_bytes_cost_one_error_each(channel: str) -> None:
    with _source_over_slcan(channel) as (adapter, source):
        assert _samples_with_all_channels(source, 10, 30.0) == 10
        for count, noise in enumerate(NOISE, start=1):
            adapter.inject(noise)
            wait_until(
                lambda n=count: source.counters().bus_errors >= n,
                what=f"{count} bus errors counted",
            )
            assert _samples_with_all_channels(source, 10, 30.0) == 10  # receiving again
        counters = source.counters()
    assert counters.bus_errors == counters.bus_error_episodes == len(NOISE)
    assert counters.bus_recoveries == 0  # the bad line was dropped where it was read


def test_plain_python_can_slcan_is_recovered_by_the_source(
    channel: str, caplog: pytest.LogCaptureFixture
) -> None:
    """python-can's own slcan bus never reads again after a noise byte, unless flushed."""
    caplog.set_level(logging.INFO, logger="drivers.canopen_source")
    with _source_over_slcan(channel, plain_python_can=True) as (adapter, source):
        assert _samples_with_all_channels(source, 10, 30.0) == 10
        for count, noise in enumerate(NOISE, start=1):
            adapter.inject(noise)
            wait_until(
                lambda n=count: source.counters().bus_error_episodes >= n,
                what=f"{count} bus error episodes counted",
            )
            assert _samples_with_all_channels(source, 10, 30.0) == 10  # receiving again
        counters = source.counters()
    assert counters.bus_error_episodes == len(NOISE)
    assert counters.bus_recoveries >= len(NOISE)  # each noise needed a flush
    assert counters.bus_errors >= counters.bus_recoveries * SourceConfig().bus_recover_after
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == len(NOISE)  # one per episode, not one per error
    assert all("recovering" in r.getMessage() for r in warnings)
    ends = [r for r in caplog.records if "receiving again" in r.getMessage()]
    assert len(ends) == len(NOISE) and all(r.levelno == logging.INFO for r in ends)


def test_truncated_line_costs_one_error_and_no_recovery(channel: str) -> None:
    with _source_over_slcan(channel) as (adapter, source):
        assert _samples_with_all_channels(source, 10, 30.0) == 10
        adapter.inject(b"t18\r")  # a frame line cut after its identifier
        wait_until(lambda: source.counters().bus_errors > 0, what="a bus error counted")
        assert _samples_with_all_channels(source, 20, 30.0) == 20
        counters = source.counters()
    assert counters.bus_errors == counters.bus_error_episodes == 1
    assert counters.bus_recoveries == 0


def test_port_failing_under_the_source_is_reopened(channel: str) -> None:
    with _source_over_slcan(channel) as (_adapter, source):
        assert _samples_with_all_channels(source, 10, 30.0) == 10
        bus = source._bus
        assert isinstance(bus, RecoveringSlcanBus)
        bus.serialPortOrig.close()  # as if the USB adapter had gone away and come back
        wait_until(lambda: bus.reopens >= 1, what="the bus reopened")
        assert _samples_with_all_channels(source, 20, 30.0) == 20
        counters = source.counters()
    assert counters.bus_recoveries >= 1 and counters.bus_errors >= 3


def test_recover_interface_falls_back_to_flush_or_nothing() -> None:
    calls: list[str] = []

    class Flushing:
        def flush(self) -> None:
            calls.append("flush")

    class Recovering(Flushing):
        def recover(self) -> None:
            calls.append("recover")

    recover_interface(Recovering())  # type: ignore[arg-type]
    recover_interface(Flushing())  # type: ignore[arg-type]
    recover_interface(object())  # type: ignore[arg-type]
    assert calls == ["recover", "flush"]
