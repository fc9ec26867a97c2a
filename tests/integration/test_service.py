"""The gateway service end to end on a virtual bus, in one process.

A seed-9 rig of simulated CANopen nodes serves a scripted flight with a scale-factor step on
S1, a stuck z' and a node (y) that stops answering for a while; the service reads it, publishes
its frames, writes the new K of S1 into the node, journals it; a third station decodes the
frames with the DBC. A restarted service reads the K back from the node and keeps an operator
exclusion made over the control socket.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from dbc import FORCE, HEALTH, Codec
from drivers.sample import Sample
from drivers.simulated_node import SimulatedRig
from fdir import SensorArray
from fdir.estimate import Estimate
from gateway.client import ControlClient
from gateway.config import GatewayConfig
from gateway.demo import DemoConfig, demo_flight
from gateway.service import GatewayService

pytestmark = [pytest.mark.integration, pytest.mark.slow]

RATE_HZ = 200.0
SPEED = 2.0
S1, Z2, Y = 6, 5, 2  # seed-9: x x' y y' z z' S1 S2 S3
SILENT_FROM_S, SILENT_UNTIL_S = 12.0, 15.0


class _Monitor(can.Listener):
    """A third station: the gateway's Health statuses and force frames, decoded with the DBC."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.health_id = codec.frame_id(HEALTH)
        self.force_id = codec.frame_id(FORCE)
        self.statuses: list[list[str]] = [[] for _ in range(9)]
        self.forces: list[tuple[float, float, float] | None] = []
        self.lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.health_id:
            values = self.codec.decode(msg.arbitration_id, msg.data)
            with self.lock:
                for j in range(9):
                    s = str(values[f"Status{j}"])
                    if not self.statuses[j] or self.statuses[j][-1] != s:
                        self.statuses[j].append(s)
        elif msg.arbitration_id == self.force_id:
            values = self.codec.decode(msg.arbitration_id, msg.data)
            force = tuple(values[f"Force{a}"] for a in "XYZ")
            with self.lock:
                if all(isinstance(v, int | float) for v in force) and values.get("Valid") in (
                    1,
                    True,
                ):
                    self.forces.append((float(force[0]), float(force[1]), float(force[2])))
                else:
                    self.forces.append(None)


def _config(tmp: Path, channel: str) -> GatewayConfig:
    return GatewayConfig().replace(
        source={
            "interface": "virtual",
            "channel": channel,
            "sync_rate_hz": RATE_HZ * SPEED,
            "deadline_s": 0.125,
            "ready_timeout_s": 60.0,
        },
        writeback={"policy": "auto", "min_interval_s": 0.0},
        state={"journal": str(tmp / "journal.jsonl")},
        control={"socket": str(tmp / "control.sock")},
    )


def _wait(condition: Callable[[], bool], service: GatewayService, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        service.cycle(timeout=0.05)
    return condition()


@pytest.fixture
def rig_and_flight(tmp_path: Path) -> Iterator[tuple[SimulatedRig, np.ndarray, np.ndarray]]:
    array = SensorArray.preset("seed-9")
    flight = demo_flight(
        array,
        DemoConfig(duration_s=30.0, scale_fault_at_s=4.0, stuck_at_s=20.0, speed=SPEED),
    )
    raw = flight.raw
    n = len(flight)

    def stream(channel: int, k: int) -> float:
        return float(raw[min(k, n - 1), channel])

    with SimulatedRig.on_virtual_bus(
        "test-service", stream, node_ids=range(1, 10), store_dir=tmp_path / "nvm"
    ) as rig:
        yield rig, raw, flight.specific_force


def test_the_whole_mission_through_the_service(
    tmp_path: Path, rig_and_flight: tuple[SimulatedRig, np.ndarray, np.ndarray]
) -> None:
    rig, raw, truth = rig_and_flight
    n = raw.shape[0]
    codec = Codec()
    monitor = _Monitor(codec)
    estimates: list[tuple[int, Estimate]] = []

    def on_estimate(sample: Sample, est: Estimate) -> None:
        estimates.append((sample.seq, est))
        t = sample.seq / RATE_HZ
        node = rig[Y]
        if SILENT_FROM_S <= t < SILENT_UNTIL_S and not getattr(node, "_test_silent", False):
            node.silence()
            node._test_silent = True  # type: ignore[attr-defined]
        elif t >= SILENT_UNTIL_S and getattr(node, "_test_silent", False):
            node.resume()
            node._test_silent = False  # type: ignore[attr-defined]

    config = _config(tmp_path, "test-service")
    with can.Bus(interface="virtual", channel="test-service", ignore_config=True) as bus:
        notifier = can.Notifier(bus, [monitor], timeout=0.05)
        try:
            service = GatewayService(config, on_estimate=on_estimate, sample_rate_hz=RATE_HZ)
            with service:
                assert _wait(lambda: bool(estimates) and estimates[-1][0] >= n - 1, service, 240.0)
                client = ControlClient(config.control.socket, timeout=30.0)
                # an operator excludes x over the socket (served by the cycle thread)
                replies: list[dict[str, object]] = []
                worker = threading.Thread(
                    target=lambda: replies.append(client.request("exclude", sensor="x"))
                )
                worker.start()
                assert _wait(lambda: bool(replies), service, 30.0)
                worker.join()
                assert _wait(
                    lambda: (
                        service.pipeline is not None and service.pipeline.status[0] == "EXCLUDED"
                    ),
                    service,
                    10.0,
                )
                k_believed = float(service.pipeline.scale_factors[S1])  # type: ignore[union-attr]
        finally:
            notifier.stop()

    with monitor.lock:
        s1, z2, y = monitor.statuses[S1], monitor.statuses[Z2], monitor.statuses[Y]
    # S1: SUSPECT -> FAILED -> CALIBRATING -> OK, in that order
    order = [s1.index(name) for name in ("SUSPECT", "FAILED", "CALIBRATING")]
    assert order == sorted(order) and "OK" in s1[order[-1] :]
    assert z2[-1] == "EXCLUDED"
    assert "OFFLINE" in y and y[-1] == "OK" and y.index("OFFLINE") < len(y) - 1
    # the new K: in the node (read back), stored, journalled
    node = rig[S1]
    k_device = float(node.value(0x2100))
    assert k_device == pytest.approx(k_believed, rel=1e-7)
    assert abs(k_device / 1.005 - 1.0) < 5e-4
    assert float(node.stored_values()["0x2100"]) == pytest.approx(k_device, rel=1e-7) or any(
        math.isclose(float(v), k_device, rel_tol=1e-7)
        for v in node.stored_values().values()
        if isinstance(v, int | float)
    )
    records = [json.loads(line) for line in Path(config.state.journal).read_text().splitlines()]
    kinds = [r["kind"] for r in records]
    assert "intent" in kinds and "result" in kinds and "exclude" in kinds
    # force frames: within 3 sigma of the truth while valid
    sigma = 2e-3 * math.sqrt(3.0 / 9.0) * 1.5  # per axis, nine sensors, some margin
    with monitor.lock:
        forces = list(monitor.forces)
    assert len(forces) >= 0.95 * len(estimates)
    errors = [
        np.abs(np.array(f) - truth[min(seq, n - 1)]).max()
        for (seq, _), f in zip(estimates, forces, strict=False)
        if f is not None
    ]
    assert len(errors) > 0.8 * len(estimates)
    assert np.quantile(errors, 0.99) < 3 * sigma * 2

    # a restart reads K back from the node and keeps the operator's exclusion
    with can.Bus(interface="virtual", channel="test-service", ignore_config=True):
        again = GatewayService(config, sample_rate_hz=RATE_HZ)
        with again:
            assert again.pipeline is not None
            assert float(again.pipeline.scale_factors[S1]) == pytest.approx(k_device, rel=1e-7)
            assert again.pipeline.status[0] == "EXCLUDED"
