"""The daemon's cycle takes any `drivers.source.SampleSource`, neither CANopen nor serial."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.calibration import Calibration
from drivers.file_store import FileScaleStore
from drivers.sample import Sample
from drivers.source import SampleSource, SourceCounters
from gateway.config import GatewayConfig
from gateway.service import GatewayService

RATE_HZ = 200.0
GRAVITY = np.array([0.0, 0.0, -9.80665])


class _ListSource(SampleSource):
    """Samples of a still, level array, queued up front."""

    def __init__(self, raw: tuple[float, ...], count: int) -> None:
        super().__init__(queue_bound=count)
        for seq in range(count):
            self._queue_sample(
                Sample(t=seq / RATE_HZ, raw=raw, present=(True,) * len(raw), seq=seq)
            )
        self.closed = False

    def counters(self) -> SourceCounters:
        return self._queue_counters()

    def close(self) -> None:
        self.closed = True
        self._close_queue()


class _ServiceOn(GatewayService):
    """The daemon with its source given instead of opened from the configuration."""

    def __init__(self, config: GatewayConfig, source: SampleSource, store: FileScaleStore) -> None:
        super().__init__(config, sample_rate_hz=RATE_HZ)
        self._given = source, store

    def _open_source(self) -> None:
        self.source, self.store = self._given


def test_the_cycle_reads_and_counts_any_sample_source(tmp_path: Path) -> None:
    config = GatewayConfig().replace(
        source={"kind": "serial", "sync_rate_hz": RATE_HZ},
        publish={"enabled": False},
        state={
            "journal": str(tmp_path / "journal.jsonl"),
            "calibration_file": str(tmp_path / "calibration.json"),
        },
        control={"socket": ""},
    )
    array = GatewayService(config).array
    store = FileScaleStore(config.state.calibration_file, array.n)
    store.create([Calibration(float(k), 0.0) for k in array.scale_factors])
    raw = tuple(float(v) for v in np.asarray(array.scale_factors) * (array.H @ GRAVITY))
    source = _ListSource(raw, count=5)
    with _ServiceOn(config, source, store) as service:
        estimates = [service.cycle(timeout=0.0) for _ in range(5)]
        assert all(est is not None for est in estimates)
        assert service.cycle(timeout=0.0) is None  # drained, and no wait
        report = service.report()
    assert report["samples"] == 5
    assert report["source"] == {"samples": 5, "samples_dropped": 0}
    assert report["bus"] is None  # no CAN counters: this source is not CANopen
    assert all(sensor["channel_state"] is None for sensor in report["sensors"])
    assert source.closed
