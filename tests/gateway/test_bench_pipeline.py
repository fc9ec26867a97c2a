"""``accelgw bench pipeline``: a target not met is reported, only a wrong result exits 1.

``make bench`` failed on a busy machine because a throughput goal was "NOT met". No timing is
checked here: the targets are moved out of reach (or the result is made wrong) on purpose.
"""

from __future__ import annotations

import math

import pytest

from gateway import cli
from gateway.bench import pipeline

SMALL = ["bench", "pipeline", "--steps", "200", "--seconds", "10"]


def test_targets_not_met_exit_zero(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(pipeline, "TARGET_STEP_US", 0.0)
    monkeypatch.setattr(pipeline, "TARGET_RUN_SPS", math.inf)
    assert cli.main(SMALL) == 0
    out = capsys.readouterr().out
    assert out.count("NOT met") == 3
    assert "result: correct, no fault declared" in out
    assert "result: correct, no healthy sensor blamed" in out


def test_a_healthy_sensor_blamed_exits_one(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(pipeline, "blamed_sensors", lambda _result: {0, 4})
    assert cli.main(SMALL) == 1
    out = capsys.readouterr().out
    # seed-9: x x' y y' z ...; sensor 4 is z, healthy in both flights, sensor 0 only in the first
    assert "result: WRONG, healthy sensor(s) blamed: x, z" in out
    assert "result: WRONG, healthy sensor(s) blamed: z" in out
