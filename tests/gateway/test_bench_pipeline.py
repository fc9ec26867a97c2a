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


PER_LAYOUT = ["bench", "pipeline", "--presets", "opt-4,seed-5", "--seconds", "10"]


def test_per_layout_rows_with_the_goals_out_of_reach(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(pipeline, "GOAL_FREE_SPS", math.inf)
    monkeypatch.setattr(pipeline, "GOAL_FAULTY_SPS", 0.0)
    assert cli.main(PER_LAYOUT) == 0
    out = capsys.readouterr().out
    rows = [line.split()[0] for line in out.splitlines() if line.startswith(("opt-", "seed-"))]
    assert rows == ["opt-4", "seed-5"]
    assert "NOT met: opt-4 fault free; seed-5 fault free" in out
    assert "result: correct, no healthy sensor blamed" in out


def test_per_layout_a_healthy_sensor_blamed_exits_one(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(pipeline, "blamed_sensors", lambda _result: {1})
    assert cli.main(PER_LAYOUT) == 1
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith(("opt-", "seed-"))]
    assert [row.count("WRONG") for row in rows] == [2, 2]  # sensor 1 is healthy in every flight
    assert "result: WRONG, a healthy sensor blamed" in out


def test_per_layout_needs_a_layout(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "pipeline", "--presets", ","]) == 2
    assert "--presets: no layout given" in capsys.readouterr().err
