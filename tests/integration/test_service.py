"""The gateway service end to end on a virtual bus, in one process.

A seed-9 rig of simulated CANopen nodes serves a scripted flight with a scale-factor step on
S1, a stuck z' and a node (y) that stops answering for a while; the service reads it, publishes
its frames, writes the new K of S1 into the node, journals it; a third station decodes the
frames with the DBC. A restarted service reads the K back from the node and keeps an operator
exclusion made over the control socket.
"""

from __future__ import annotations

import contextlib
import json
import math
import struct
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from dbc import FORCE_AXES, HEALTH, Codec
from drivers.sample import Sample
from fdir import SensorArray
from fdir.estimate import Estimate
from gateway.client import ControlClient
from gateway.service import GatewayService
from gateway.simulate import RigSimulation, SimulationConfig
from tests.integration.helpers import RATE_HZ, service_config

pytestmark = [pytest.mark.integration, pytest.mark.slow]

S1, Z2, Y = 6, 5, 2  # seed-9: x x' y y' z z' S1 S2 S3
SILENT_FROM_S, SILENT_UNTIL_S = 26.0, 29.0


class _Monitor(can.Listener):
    """A third station: the gateway's Health statuses and force frames, decoded with the DBC."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.health_id = codec.frame_id(HEALTH)
        self.axis_ids = {codec.frame_id(name): name[-1] for name in FORCE_AXES}
        self.statuses: list[list[str]] = [[] for _ in range(9)]
        self.forces: dict[str, list[float | None]] = {a: [] for a in "XYZ"}
        self.lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.health_id:
            values = self.codec.decode(msg.arbitration_id, msg.data)
            with self.lock:
                for j in range(9):
                    s = str(values[f"Status{j}"])
                    if not self.statuses[j] or self.statuses[j][-1] != s:
                        self.statuses[j].append(s)
        elif msg.arbitration_id in self.axis_ids:
            axis = self.axis_ids[msg.arbitration_id]
            values = self.codec.decode(msg.arbitration_id, msg.data)
            force = values[f"Force{axis}"]
            usable = isinstance(force, int | float) and str(values["Valid"]) == "VALID"
            with self.lock:
                self.forces[axis].append(float(force) if usable else None)

    def force_vectors(self) -> list[tuple[float, float, float] | None]:
        with self.lock:
            axes = [list(self.forces[a]) for a in "XYZ"]
        out: list[tuple[float, float, float] | None] = []
        for x, y, z in zip(*axes, strict=False):
            out.append(None if x is None or y is None or z is None else (x, y, z))
        return out


def _wait(condition: Callable[[], bool], service: GatewayService, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        service.cycle(timeout=0.05)
    return condition()


@contextlib.contextmanager
def _rig(tmp_path: Path) -> Iterator[RigSimulation]:
    """The seed-9 rig: S1 +0.5 % at 4 s, node y silent from 26 s to 29 s (after S1's eq. 6 window,
    which a silence would restart), z' stuck at 32 s."""
    (tmp_path / "nvm").mkdir()
    config = SimulationConfig(
        interface="virtual",
        channel="test-service",
        duration_s=40.0,
        faults=(
            "scale:S1:4:0.005",
            "stuck:z':32",
            f"silent:y:{SILENT_FROM_S:g}:{SILENT_UNTIL_S:g}",
        ),
        nvm_dir=str(tmp_path / "nvm"),
    )
    with RigSimulation(config) as simulation:
        yield simulation


def _mission(tmp_path: Path, rig: RigSimulation) -> None:
    truth = rig.scenario.specific_force
    n = len(rig.scenario)
    codec = Codec()
    monitor = _Monitor(codec)
    estimates: list[tuple[int, Estimate]] = []

    def on_estimate(sample: Sample, est: Estimate) -> None:
        estimates.append((sample.seq, est))

    config = service_config(tmp_path, "test-service")
    with can.Bus(interface="virtual", channel="test-service", ignore_config=True) as bus:
        notifier = can.Notifier(bus, [monitor], timeout=0.05)
        try:
            service = GatewayService(config, on_estimate=on_estimate, sample_rate_hz=RATE_HZ)
            with service:
                # the rig numbers its samples from the first SYNC its nodes see as operational,
                # which is some cycles after the source's first: wait for the flight's end
                assert _wait(rig.finished.is_set, service, 240.0)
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
                assert service.source is not None
                service_counters = service.source.counters()
        finally:
            notifier.stop()

    with monitor.lock:
        s1, z2, y = monitor.statuses[S1], monitor.statuses[Z2], monitor.statuses[Y]
    # what the service saw, for the message of a failure: S1's events and the source's counters
    seen = (
        f"S1 events {[(round(e.t, 2), e.kind, e.detail) for e in service.events if e.sensor == S1]}"
        f"; source {service_counters}"
    )
    # S1: SUSPECT -> FAILED -> CALIBRATING -> OK, in that order
    order = [s1.index(name) for name in ("SUSPECT", "FAILED", "CALIBRATING")]
    assert order == sorted(order) and "OK" in s1[order[-1] :], (s1, seen)
    assert z2[-1] == "EXCLUDED"
    assert "OFFLINE" in y and y[-1] == "OK" and y.index("OFFLINE") < len(y) - 1
    # the new K: in the node (read back), stored, journalled
    node = rig.rig[S1]
    k_device = float(node.value(0x2100))
    assert k_device == pytest.approx(k_believed, rel=1e-7)
    assert abs(k_device / 1.005 - 1.0) < 5e-4
    stored = struct.unpack("<f", bytes.fromhex(node.stored_values()["2100:00"]))[0]
    assert stored == pytest.approx(k_device, rel=1e-7)
    records = [json.loads(line) for line in Path(config.state.journal).read_text().splitlines()]
    kinds = [r["kind"] for r in records]
    assert "intent" in kinds and "result" in kinds and "exclude" in kinds
    # force frames, as decoded: within 3 sigma of the truth while valid (per axis, the
    # estimate's sigma from the layout: noise * sqrt(trace((H^T H)^-1) / 3))
    h = SensorArray.preset("seed-9").H
    sigma = 2e-3 * math.sqrt(np.trace(np.linalg.inv(h.T @ h)) / 3.0)
    forces = monitor.force_vectors()
    assert len(forces) >= 0.8 * len(estimates)
    seqs = np.array([seq for seq, _ in estimates][: len(forces)])
    decoded = np.array([f if f is not None else (np.nan,) * 3 for f in forces[: len(seqs)]])

    def axis_errors(lag: int) -> np.ndarray:
        index = seqs - lag  # the rig's sample number of each cycle
        ok = (index >= 0) & (index < n) & np.isfinite(decoded[:, 0])
        errors: np.ndarray = np.abs(decoded[ok] - truth[index[ok]])
        return errors

    # the rig's offset (a few hundred cycles at most) is where the errors are smallest
    lag = min(range(0, 2000, 5), key=lambda k: float(np.median(axis_errors(k)[::20])))
    lag = min(range(max(0, lag - 5), lag + 6), key=lambda k: float(np.median(axis_errors(k))))
    errors = axis_errors(lag)
    # at least half the flight's samples were published valid and line up with the truth
    # (cycles before the rig's first sample and after its last are not valid estimates)
    assert len(errors) > 0.5 * n, (lag, len(errors), n)
    beyond = float(np.mean(errors > 3.0 * sigma))
    assert beyond < 0.01, f"{100 * beyond:.2f} % of axis values beyond 3 sigma ({sigma:.2e})"

    # a restart reads K back from the node and keeps the operator's exclusion
    with can.Bus(interface="virtual", channel="test-service", ignore_config=True):
        again = GatewayService(config, sample_rate_hz=RATE_HZ)
        with again:
            assert again.pipeline is not None
            assert float(again.pipeline.scale_factors[S1]) == pytest.approx(k_device, rel=1e-7)
            assert again.pipeline.status[0] == "EXCLUDED"


def test_the_whole_mission_through_the_service(tmp_path: Path) -> None:
    with _rig(tmp_path) as rig:
        _mission(tmp_path, rig)
