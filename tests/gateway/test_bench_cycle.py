"""The cycle's parts benchmark: its bad input, and one short run that reports every part."""

from __future__ import annotations

import pytest

from gateway.bench import cycle


@pytest.mark.parametrize(
    ("option", "value", "limit"),
    [("--cycles", "99", "100..100000"), ("--peers", "9", "0..8"), ("--peers", "-1", "0..8")],
)
def test_an_option_outside_its_limit_is_one_line_exit_2(
    option: str, value: str, limit: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cycle.main([option, value]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{option}: value {value} outside {limit}" in err


def test_a_short_run_reports_each_part_beside_its_baseline(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cycle.main(["--cycles", "100", "--peers", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("gateway cycle, its parts alone: 100 cycles each")
    parts = [line for line in lines if line.endswith(" us/cycle")]
    assert [line.split(":")[0].strip() for line in parts if not line.startswith("    ")] == [
        "receive",
        "step",
        "publish",
    ]
    assert len(parts) == 7  # and the send to peers woken by each burst
    assert lines[-3].startswith("decode + step + publish ") and "ratio" in lines[-3]
    assert lines[-2].startswith("goal (issue 16): at most 2.5x")
    assert lines[-1] == "result: correct, every cycle closed with its nine answers"


def test_the_sums_and_the_ratio_of_the_parts() -> None:
    parts = cycle.Parts(30.0, 50.0, 100.0, 60.0, 20.0, 10.0)
    assert parts.ours_us == 180.0 and parts.baselines_us == 90.0 and parts.ratio == 2.0
    goal = cycle.describe(parts, 100, 2)[-1]
    assert "baselines: met (2.00x)" in goal
    assert goal.endswith("100 us per cycle: NOT met (180.0 us)")
    fast = cycle.describe(cycle.Parts(30.0, 20.0, 40.0, 20.0, 10.0, 5.0), 100, 2)[-1]
    assert "baselines: NOT met (2.57x)" in fast and fast.endswith(": met (90.0 us)")
