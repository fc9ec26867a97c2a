"""Frames the service sets aside: counted in its status reply, logged, and survived.

A third station on the virtual bus sends what a bench engineer's ``cansend`` would: a TPDO of
the wrong length for node 1 and a SYNC while the service is the SYNC producer. The SocketCAN
tier does the same with can-utils across processes (tests/vcan/test_vcan_product.py).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from gateway.service import GatewayService
from gateway.simulate import RigSimulation, SimulationConfig
from tests.integration.helpers import RATE_HZ, service_config

pytestmark = [pytest.mark.integration]

TPDO_NODE_1 = 0x181
SYNC = 0x080


def _cycle_until(service: GatewayService, done: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        service.cycle(timeout=0.05)
    return True


def test_a_short_tpdo_and_a_foreign_sync_are_counted_logged_and_survived(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    channel = "test-bus-anomalies"
    (tmp_path / "nvm").mkdir()
    rig_config = SimulationConfig(
        interface="virtual", channel=channel, nvm_dir=str(tmp_path / "nvm"), loop=True
    )
    config = service_config(tmp_path, channel).replace(service={"status_interval_s": 0.5})
    caplog.set_level(logging.WARNING, logger="gateway.service")
    with (
        RigSimulation(rig_config),
        can.Bus(interface="virtual", channel=channel, ignore_config=True) as station,
        GatewayService(config, sample_rate_hz=RATE_HZ) as service,
    ):
        assert _cycle_until(service, lambda: service.counters.cycles > 20, 60.0)
        before = service.report()["bus"]
        assert before["foreign_sync"] == 0 and before["malformed"][0] == 0
        station.send(
            can.Message(arbitration_id=TPDO_NODE_1, data=b"\x01\x02", is_extended_id=False)
        )
        station.send(can.Message(arbitration_id=SYNC, data=b"\x05", is_extended_id=False))

        def counted() -> bool:
            bus = service.report()["bus"]
            return bool(bus["foreign_sync"] == 1 and bus["malformed"][0] >= 1)

        assert _cycle_until(service, counted, 30.0), service.report()["bus"]
        assert _cycle_until(service, lambda: "SYNC of another producer 1" in caplog.text, 30.0)
        assert "malformed frames x=" in caplog.text
        cycles = service.counters.cycles
        assert _cycle_until(service, lambda: service.counters.cycles > cycles + 20, 30.0)
        assert service.report()["bus"]["foreign_sync"] == 1
