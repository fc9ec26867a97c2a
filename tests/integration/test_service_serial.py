"""The daemon on the serial acquisition board: its estimates published on a CAN bus of their own.

A serial source has no CAN bus, so ``[publish] interface/channel`` name one; without them the
service says once that nothing is published.
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import closing
from pathlib import Path

import can
import pytest

from dbc import HEALTH, Codec
from drivers.simulated_board import SimulatedBoard
from fdir import Scenario, SensorArray
from gateway.config import ConfigError, GatewayConfig, parse_config
from gateway.service import GatewayService

pytestmark = pytest.mark.integration

RATE_HZ = 200.0


def _config(tmp: Path, port: str, **publish: object) -> GatewayConfig:
    return GatewayConfig().replace(
        source={"kind": "serial", "serial_url": port, "sync_rate_hz": RATE_HZ},
        publish=publish,
        state={
            "journal": str(tmp / "journal.jsonl"),
            "calibration_file": str(tmp / "calibration.json"),
        },
        control={"socket": ""},
    )


class _Healths(can.Listener):
    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.health_id = codec.frame_id(HEALTH)
        self.modes: list[str] = []
        self.lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.health_id:
            mode = str(self.codec.decode(msg.arbitration_id, msg.data)["Mode"])
            with self.lock:
                self.modes.append(mode)


def _serve(service: GatewayService, cycles: int) -> int:
    """Cycle until ``cycles`` estimates were made, with a generous deadline."""
    made = 0
    deadline = time.monotonic() + 60.0
    while made < cycles and time.monotonic() < deadline:
        if service.cycle(timeout=0.1) is not None:
            made += 1
    return made


def test_a_serial_source_publishes_on_the_configured_bus(tmp_path: Path) -> None:
    array = SensorArray.preset("seed-9")
    rows = [tuple(map(float, row)) for row in Scenario(array, seed=3).raw[:2000]]
    board = SimulatedBoard(iter(rows), rate_hz=RATE_HZ)
    codec = Codec()
    healths = _Healths(codec)
    config = _config(tmp_path, board.port_name, interface="virtual", channel="test-serial-pub")
    with (
        closing(board),
        can.Bus(interface="virtual", channel="test-serial-pub", ignore_config=True) as bus,
    ):
        notifier = can.Notifier(bus, [healths], timeout=0.05)
        try:
            with GatewayService(config, sample_rate_hz=RATE_HZ) as service:
                board.start()
                assert _serve(service, 200) == 200
                deadline = time.monotonic() + 30.0
                while time.monotonic() < deadline:
                    with healths.lock:
                        if len(healths.modes) >= 100:
                            break
                    service.cycle(timeout=0.05)
                assert service.counters.published_frames > 0
        finally:
            notifier.stop()
    with healths.lock:
        assert len(healths.modes) >= 100
        assert set(healths.modes) == {"NOMINAL"}


def test_a_serial_source_without_a_publish_bus_says_so(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    board = SimulatedBoard(iter([(0.0,) * 9] * 10), rate_hz=RATE_HZ)
    config = _config(tmp_path, board.port_name)
    with (
        closing(board),
        caplog.at_level(logging.WARNING, logger="gateway.service"),
        GatewayService(config, sample_rate_hz=RATE_HZ) as service,
    ):
        assert service.publisher is None
    assert any("publish.interface" in r.getMessage() for r in caplog.records)


def test_publish_interface_without_a_channel_is_refused() -> None:
    with pytest.raises(ConfigError) as caught:
        parse_config({"publish": {"interface": "socketcan"}}, "gw.toml")
    assert caught.value.problems == [
        "gw.toml: publish.channel: empty; needed with publish.interface 'socketcan'"
    ]
