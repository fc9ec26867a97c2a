"""Bad input to ``accelgw analyze`` and ``accelgw bench``: one line on stderr, exit code 2.

Each case here gave a traceback (or ran away) before: huge integers, deep nesting and device
files in layout files; ``bench selfcal --steps 0``; ``bench fdir --json`` paths that fail only
after the whole campaign ran, or that made directories silently.
"""

from __future__ import annotations

import argparse
import io
import json
import os
from pathlib import Path

import pytest

from gateway import cli
from gateway.bench import campaign

SQUARE = (
    '{"labels": ["a", "b", "c", "d"], "vectors": [[%s, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]]}'
)


def one_error_line(err: str, command: str, *needles: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"accelgw {command}: error: "), lines[0]
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def analyze_file(tmp_path: Path, text: str | bytes) -> str:
    path = tmp_path / "layout.json"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return str(path)


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        (SQUARE % ("1" * 401), ["integer of 401 digits", "at most 18 digits"]),
        (SQUARE % ("1" * 5001), ["integer of 5001 digits"]),
        (SQUARE % ("-" + "9" * 40), ["integer of 40 digits"]),
        (SQUARE % "1e400", ["'a'", "3 numbers, each finite"]),
        (SQUARE % "NaN", ["NaN is not a JSON number"]),
        (SQUARE % "-Infinity", ["-Infinity is not a JSON number"]),
        ("[" * 200_000, ["nested too deeply"]),
        ('{"labels": ' * 50_000, ["nested too deeply"]),
        (b"\xff\xfe{}", ["not UTF-8"]),
        (
            '{"labels": ["a", "b", "c"], "vectors": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], '
            '"scale_factors": [1, 1e999, 1]}',
            ["'scale_factors'", "each finite"],
        ),
    ],
)
def test_layout_files_that_gave_tracebacks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str | bytes, needles: list[str]
) -> None:
    assert cli.main(["analyze", analyze_file(tmp_path, text)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    one_error_line(captured.err, "analyze", "layout.json", *needles)


def test_layout_file_size_is_capped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gateway.layout_file import MAX_LAYOUT_FILE_BYTES

    # valid JSON, but no layout is that big: refused without parsing it
    padding = " " * MAX_LAYOUT_FILE_BYTES
    assert cli.main(["analyze", analyze_file(tmp_path, padding + SQUARE % "1")]) == 2
    one_error_line(capsys.readouterr().err, "analyze", f"larger than {MAX_LAYOUT_FILE_BYTES}")


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero here")
def test_endless_device_file_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["analyze", "/dev/zero"]) == 2
    one_error_line(capsys.readouterr().err, "analyze", "/dev/zero", "larger than")


def test_control_characters_of_names_are_not_printed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    layout = {
        "name": "\x1b[31mred\x07\u202e",
        "labels": ["a\x1b[2J", "b", "c", "d\n"],
        "vectors": [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]],
    }
    path = analyze_file(tmp_path, json.dumps(layout))
    assert cli.main(["analyze", "--relations", path]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\x07" not in out and "\u202e" not in out
    row = next(line for line in out.splitlines() if line.startswith("[31mred "))
    assert row.split()[1] == "4"  # the columns stay aligned
    assert "a[2J" in out
    # the JSON output keeps the name as it is (escaped by JSON)
    assert cli.main(["analyze", "--json", path]) == 0
    assert json.loads(capsys.readouterr().out)[0]["name"] == layout["name"]


def test_error_lines_are_one_line_without_control_characters(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    name = "x\x1b[2J\ny.json"
    assert cli.main(["analyze", str(tmp_path / name)]) == 2
    line = one_error_line(capsys.readouterr().err, "analyze", "cannot read")
    assert "\x1b" not in line


def test_printable() -> None:
    from gateway.terminal import printable

    assert printable("seed-9") == "seed-9"
    assert printable("é ü \u00a0 ok") == "é ü \u00a0 ok"  # letters and spaces stay
    assert printable("a\tb\r\nc\x7f\x9b\u2028\u200b\ud800d") == "abcd"


@pytest.mark.parametrize("steps", ["0", "-1"])
def test_selfcal_steps_outside_their_range(steps: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "selfcal", "--steps", steps]) == 2
    one_error_line(capsys.readouterr().err, "bench", "--steps", steps, "1..1000000")


@pytest.mark.parametrize("duration", ["0.001", "nan", "-5"])
def test_selfcal_duration_outside_its_range(
    duration: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["bench", "selfcal", "--steps", "10", "--duration", duration]) == 2
    one_error_line(capsys.readouterr().err, "bench", "--duration", "1..86400 s")


@pytest.fixture
def no_campaign(monkeypatch: pytest.MonkeyPatch) -> None:
    """A campaign that must not start: the output paths are checked first."""

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("the campaign ran before its output path was checked")

    monkeypatch.setattr(campaign, "execute", refuse)


def fdir_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="accelgw bench fdir")
    campaign.add_arguments(parser)
    return parser.parse_args(["--quick", "--no-progress", *argv])


@pytest.mark.usefixtures("no_campaign")
def test_json_path_is_a_directory(tmp_path: Path) -> None:
    with pytest.raises(cli.UsageError, match=r"--json: .* is a directory"):
        campaign.run(fdir_args("--json", str(tmp_path)), stdout=io.StringIO())


@pytest.mark.usefixtures("no_campaign")
def test_json_directory_is_not_created(tmp_path: Path) -> None:
    target = tmp_path / "absent" / "dir" / "x.json"
    with pytest.raises(cli.UsageError, match=r"--json: directory .*absent.* does not exist"):
        campaign.run(fdir_args("--json", str(target)), stdout=io.StringIO())
    assert not (tmp_path / "absent").exists()


@pytest.mark.usefixtures("no_campaign")
@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="no procfs here")
def test_json_in_an_unwritable_directory() -> None:
    with pytest.raises(cli.UsageError, match=r"--json: cannot write '/proc/x.json'"):
        campaign.run(fdir_args("--json", "/proc/x.json"), stdout=io.StringIO())
    assert not os.path.exists("/proc/x.json")


@pytest.mark.usefixtures("no_campaign")
def test_report_parent_is_not_created(tmp_path: Path) -> None:
    target = tmp_path / "absent" / "report"
    with pytest.raises(cli.UsageError, match=r"--report: directory .*absent.* does not exist"):
        campaign.run(fdir_args("--report", str(target)), stdout=io.StringIO())
    assert not (tmp_path / "absent").exists()


@pytest.mark.usefixtures("no_campaign")
def test_report_is_a_file(tmp_path: Path) -> None:
    target = tmp_path / "report"
    target.write_text("")
    with pytest.raises(cli.UsageError, match=r"--report: .* exists and is not a directory"):
        campaign.run(fdir_args("--report", str(target)), stdout=io.StringIO())


def test_bad_json_path_through_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_campaign: None
) -> None:
    assert cli.main(["bench", "fdir", "--quick", "--json", str(tmp_path)]) == 2
    one_error_line(capsys.readouterr().err, "bench", "--json", "is a directory")


def test_probing_leaves_no_file_behind(tmp_path: Path) -> None:
    from gateway.bench.output import check_output_directory, check_output_file

    assert check_output_file("--json", str(tmp_path / "x.json")) == tmp_path / "x.json"
    existing = tmp_path / "old.json"
    existing.write_text("kept")
    check_output_file("--json", str(existing))
    check_output_directory("--report", str(tmp_path / "new"))
    check_output_directory("--report", str(tmp_path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.json"]
    assert existing.read_text() == "kept"
