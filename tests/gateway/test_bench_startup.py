"""The start-up comparison: its bad input, and one round with a cheap command."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.bench import startup


@pytest.mark.parametrize("runs", ["0", "101"])
def test_runs_outside_the_limit_is_one_line_exit_2(
    runs: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert startup.main(["--runs", runs]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"runs: {runs}" in err and "1..100" in err


def test_a_before_tree_without_the_cli_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert startup.main(["--before", str(tmp_path)]) == 2
    assert "holds no gateway/cli.py" in capsys.readouterr().err


def test_one_round_reports_each_command_beside_the_baseline(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(Path(__file__).resolve().parents[2])
    monkeypatch.setattr(startup, "COMMANDS", {"accelgw --version": ("--version",)})
    assert startup.main(["--runs", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("start-up: medians of 1 rounds")
    assert lines[1].startswith(startup.BASELINE) and "1.00x the baseline" in lines[1]
    assert lines[2].startswith("accelgw --version") and "x the baseline" in lines[2]
