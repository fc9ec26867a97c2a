"""``accelgw bench drivers`` runs end to end (a smoke test of the command, not a timing)."""

from __future__ import annotations

import pytest

from gateway.bench import TARGETS
from gateway.bench import drivers as bench

pytestmark = pytest.mark.integration


def test_registered() -> None:
    assert TARGETS["drivers"] == "gateway.bench.drivers"


def test_decode_measurement_sees_every_cycle() -> None:
    figures = bench.decode_throughput(50)
    assert figures["frames"] == 500
    assert figures["complete"] == figures["cycles"] == 50  # each closes on its ninth answer
    assert figures["malformed"] == 0 and figures["late"] == 0
    assert figures["fps"] > 0 and figures["cpu_us_per_frame"] > 0


def test_rig_measurement_runs() -> None:
    figures = bench.realtime_rig(100.0, 0.5)
    assert figures["samples"] > 0 and figures["cycles"] >= figures["samples"]
