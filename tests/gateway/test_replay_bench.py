"""``accelgw bench replay`` works (its speed is reported, never asserted here)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway import cli
from gateway.bench import TARGETS


@pytest.mark.slow
def test_the_benchmark_replays_its_capture_completely(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert TARGETS["replay"] == "gateway.bench.replay"
    kept = tmp_path / "capture.log"
    code = cli.main(["bench", "replay", "--minutes", "0.5", "--keep", str(kept)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "replay: 6000 samples (30 s of flight)" in out
    assert "result: correct, every cycle complete" in out
    assert kept.stat().st_size > 0  # kept for a try of accelgw replay
    assert cli.main(["replay", str(kept)]) == 0
    assert "6000 samples (30.0 s, 6000 complete" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--minutes", "0"], "--minutes: value 0.0 outside 0.5..240"),
        (["--rate", "5"], "--rate: value 5.0 outside 10..1000 Hz"),
        (["--keep", "capture.blf"], "--keep: 'capture.blf' must end in .log (candump -L)"),
    ],
)
def test_bad_options_are_one_line(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["bench", "replay", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"accelgw bench: error: {needle}"
