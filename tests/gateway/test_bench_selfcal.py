"""``accelgw bench selfcal``: a smoke test in small form (no timing is checked: benchmarks are
commands, never timed tests)."""

from __future__ import annotations

import pytest

from gateway import cli
from gateway.bench import TARGETS


def test_selfcal_target_is_registered() -> None:
    assert TARGETS["selfcal"] == "gateway.bench.selfcal"


def test_selfcal_bench_runs_and_reports_every_sensor(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["bench", "selfcal", "--duration", "60", "--steps", "300"])
    out = capsys.readouterr().out
    assert code == 0
    assert "step, calibration off: median" in out and "step, calibration on:" in out
    assert "extra median cost of the calibration" in out
    assert "run, calibration on:" in out and "faults declared: 0" in out
    for label in ("x", "x'", "y", "y'", "z", "z'", "S1", "S2", "S3"):
        assert any(line.split()[:1] == [label] for line in out.splitlines()), label
