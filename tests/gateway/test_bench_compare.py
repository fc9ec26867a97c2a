"""The comparison of two campaign JSON files ignores timing and names each difference."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from gateway.bench import compare


def _write(path: Path, document: object) -> str:
    path.write_text(json.dumps(document), encoding="utf-8")
    return str(path)


def test_timing_alone_differs_gives_same_outcomes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = _write(tmp_path / "a.json", {"cells": [{"p": 0.5, "x": math.nan}], "timing": {"s": 1.0}})
    b = _write(tmp_path / "b.json", {"cells": [{"p": 0.5, "x": math.nan}], "timing": {"s": 9.0}})
    assert compare.main([a, b]) == 0
    assert "same outcomes" in capsys.readouterr().out


def test_each_difference_is_named_with_its_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = _write(tmp_path / "a.json", {"cells": [{"p": 0.5}, {"p": 1}], "only_a": 1})
    b = _write(tmp_path / "b.json", {"cells": [{"p": 0.25}, {"p": 1.0}]})
    assert compare.main([a, b]) == 1
    out = capsys.readouterr().out
    assert ".cells[0].p: 0.5 against 0.25" in out
    assert ".cells[1].p: 1 against 1.0" in out  # an int turned float is a change of output
    assert ".only_a: only in the first file" in out


def test_an_unreadable_file_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = _write(tmp_path / "a.json", [1, 2])
    assert compare.main([a, str(tmp_path / "missing.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("compare: error:")
