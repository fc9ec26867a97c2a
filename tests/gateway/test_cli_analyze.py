"""``accelgw analyze``: in-process through gateway.cli.main, plus one run of the console script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fdir.errors import UnknownPresetError
from fdir.geometry import SensorArray
from fdir.presets import PRESET_NAMES
from gateway.cli import main
from gateway.commands.analyze import JSON_KEYS


def available_presets() -> list[str]:
    out = []
    for name in PRESET_NAMES:
        try:
            SensorArray.preset(name)
        except UnknownPresetError:
            continue
        out.append(name)
    return out


def one_error_line(err: str, *needles: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("accelgw analyze: error: ")
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def write(tmp_path: Path, name: str, content: object) -> str:
    path = tmp_path / name
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return str(path)


def test_readable_table_for_one_preset(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "seed-9"]) == 0
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if line.startswith("layout"))
    # the document's Table 3 columns come first, then ours
    assert header.index("redundancy") < header.index("spare") < header.index("dirs")
    assert header.index("dirs") < header.index("|") < header.index("bases")
    row = next(line for line in out.splitlines() if line.startswith("seed-9 "))
    assert row.split()[:5] == ["seed-9", "9", "mixed", "6", "6"]
    assert "The document's claims" in out
    assert "drift common to all 9 sensors" in out


def test_json_values(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--json", "seed-4", "structural-9", "seed-9"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [d["name"] for d in data] == ["seed-4", "structural-9", "seed-9"]
    for d in data:
        assert tuple(d) == JSON_KEYS
    s4, st9, s9 = data
    assert (s4["detectable_faults"], s4["isolable_faults"], s4["scale_factor_isolable_faults"]) == (
        1,
        0,
        1,
    )
    assert (st9["detectable_faults"], st9["isolable_faults"]) == (2, 1)
    assert st9["fault_tolerance"]["additive"] == pytest.approx(1 / 9)
    assert st9["scale_factor_isolable_faults"] == 1
    assert (s9["isolable_faults"], s9["scale_factor_isolable_faults"]) == (1, 4)


def test_default_is_every_available_preset(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--json"]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert [d["name"] for d in data] == available_presets()
    missing = [n for n in PRESET_NAMES if n not in available_presets()]
    for name in missing:  # skipped with a note, never a crash
        assert f"note: skipping {name}" in captured.err


def test_relations_listing(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--relations", "seed-4"]) == 0
    assert "S = 0.5774 x + 0.5774 y + 0.5774 z" in capsys.readouterr().out


def test_custom_layout_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    vec = write(
        tmp_path,
        "tetra.json",
        {
            "labels": ["a", "b", "c", "d"],
            "vectors": [[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]],
        },
    )
    ang = write(
        tmp_path,
        "triad.json",
        {
            "name": "triad+S1",
            "labels": ["x", "y", "z", "s"],
            "angles": [[0, 0], [90, 0], [0, 90], [45, 0]],
        },
    )
    assert main(["analyze", "--json", vec, ang]) == 0
    tetra, triad = json.loads(capsys.readouterr().out)
    assert tetra["name"] == "tetra"
    assert tetra["n"] == 4 and tetra["redundancy"] == "functional"
    assert triad["name"] == "triad+S1"
    # z alone is out of the XY plane: its scale factor is unobservable
    assert triad["scale_factor_ambiguity"]["smallest_set"] == ["z"]
    assert triad["claims"]  # the document's claims for a 4-sensor module


@pytest.mark.parametrize(
    ("content", "needles"),
    [
        ("{not json", ["not valid JSON", "line 1"]),
        ([1, 2], ["expected a JSON object"]),
        (
            {"labels": ["a", "b", "c"], "vectors": [[1, 0, 0], [0, 0, 0], [0, 0, 1]]},
            ["'b'", "zero"],
        ),
        (
            {"labels": ["a", "b", "c"], "vectors": [[1, 0, 0], [0, 1, 0], [1, 1, 0]]},
            ["span only 2"],
        ),
        (
            {"labels": ["a", "a", "c"], "vectors": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
            ["duplicate label"],
        ),
        (
            {"labels": ["a", "b", "c"], "vectors": [[1, 0, 0], [0, 1], [0, 0, 1]]},
            ["'b'", "3 numbers"],
        ),
        ({"labels": ["a", "b", "c"], "angles": [[0, 0], [0, 120], [90, 0]]}, ["'b'", "elevation"]),
        ({"labels": ["a", "b", "c"]}, ["exactly one of 'vectors' or 'angles'"]),
        ({"labels": ["a", "b", "c"], "vectors": [[1, 0, 0]]}, ["3 rows"]),
        ({"labels": "abc", "vectors": []}, ["'labels'"]),
        ({"labels": ["a"], "vectors": [[1, 0, 0]], "colour": 1}, ["unknown key 'colour'"]),
    ],
)
def test_bad_layout_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: object, needles: list[str]
) -> None:
    path = write(tmp_path, "bad.json", content)
    assert main(["analyze", path]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    one_error_line(captured.err, "bad.json", *needles)


def test_too_many_sensors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = [[1.0, 0.1 * i, 0.01 * i * i] for i in range(21)]
    path = write(tmp_path, "big.json", {"labels": [f"s{i}" for i in range(21)], "vectors": rows})
    assert main(["analyze", path]) == 2
    one_error_line(capsys.readouterr().err, "21 sensors", "at most 20")


def test_unknown_preset_and_missing_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["analyze", "seed-10"]) == 2
    one_error_line(capsys.readouterr().err, "'seed-10'", "neither a preset")
    missing = str(tmp_path / "absent.json")
    assert main(["analyze", missing]) == 2
    one_error_line(capsys.readouterr().err, "absent.json", "cannot read")
    assert main(["analyze", str(tmp_path)]) == 2  # a directory
    one_error_line(capsys.readouterr().err, "cannot read")


@pytest.mark.slow
def test_console_script_json(tmp_path: Path) -> None:
    script = Path(sys.executable).with_name("accelgw")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "gateway.cli"]
    proc = subprocess.run(
        [*cmd, "analyze", "--json", "seed-9", "structural-9"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert [d["name"] for d in data] == ["seed-9", "structural-9"]
    bad = subprocess.run(
        [*cmd, "analyze", "nope"], capture_output=True, text=True, timeout=120, check=False
    )
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr
