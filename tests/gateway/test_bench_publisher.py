"""``accelgw bench publisher``: frames equal to the hand-packed ones; a target not met exits 0."""

from __future__ import annotations

import pytest

from gateway import cli
from gateway.bench import publisher

SMALL = ["bench", "publisher", "--samples", "200"]


def test_frames_equal_the_hand_packed_ones_and_a_missed_target_exits_zero(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(publisher, "TARGET_RATIO", 0.0)
    assert cli.main(SMALL) == 0
    out = capsys.readouterr().out
    assert "NOT met" in out
    assert "result: correct, every frame equal to the hand-packed one" in out


def test_frames_that_differ_exit_one(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    real = publisher.baseline

    def off_by_one_bit(packed: list[list[publisher._Frame]]) -> list[list[object]]:
        frames = real(packed)
        frames[0][0].data[2] ^= 1
        return frames  # type: ignore[return-value]

    monkeypatch.setattr(publisher, "baseline", off_by_one_bit)
    assert cli.main(SMALL) == 1
    assert "result: WRONG, 1 samples whose frames differ" in capsys.readouterr().out


def test_a_sample_count_outside_the_limits_is_a_usage_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cli.main(["bench", "publisher", "--samples", "5"]) == 2
    assert "--samples: value 5 outside [100, 100000]" in capsys.readouterr().err


def test_the_two_runs_alternate_round_by_round() -> None:
    calls: list[str] = []
    ours, theirs = publisher.side_by_side(
        lambda: calls.append("publisher"), lambda: calls.append("baseline"), 10, rounds=3
    )
    assert calls == ["publisher", "baseline"] * 3
    assert len(ours) == len(theirs) == 3 and min(ours + theirs) >= 0.0
