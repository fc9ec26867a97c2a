"""Bad logs for ``accelgw replay``: one line naming the position and exit code 2, or, with
``--skip-bad``, skipped and counted; never a traceback."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import can
import pytest

from drivers import device_profile as P
from gateway import cli

NODES = P.DEFAULT_NODE_IDS


def good_lines(cycles: int = 10) -> list[str]:
    """candump -L lines of ``cycles`` SYNC cycles with nine answers each."""
    lines = []
    for k in range(cycles):
        t = 100.0 + 0.005 * k
        lines.append(f"({t:.6f}) can0 080#{k + 1:02X}")
        for j, node in enumerate(NODES):
            data = struct.pack("<fBB", 1.0, 0, k + 1).hex().upper()
            lines.append(f"({t + 0.0001 * (j + 1):.6f}) can0 {P.TPDO1_BASE + node:03X}#{data}")
    return lines


def write(tmp_path: Path, lines: list[str], name: str = "run.log") -> str:
    path = tmp_path / name
    path.write_bytes(("\n".join(lines) + "\n").encode("latin-1"))
    return str(path)


def refused(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> str:
    code = cli.main(["replay", *argv])
    captured = capsys.readouterr()
    assert code == 2, captured
    assert "Traceback" not in captured.err
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("accelgw replay: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


@pytest.mark.parametrize(
    ("bad", "needles"),
    [
        ("this is not a frame", ["line 7:", "5 fields"]),
        ("(100.1) can0 080#0", ["line 7:", "non-hexadecimal"]),
        ("(100.1) can0 18#00", ["line 7:", "CAN ID '18' has 2 digits"]),
        ("100.1 can0 080#01", ["line 7:", "not in parentheses"]),
        ("(abc) can0 080#01", ["line 7:", "could not convert"]),
        ("(100.1) can0 080#000102030405060708", ["line 7:", "9 data bytes"]),
        ("(100.1) can0 08001", ["line 7:", "has no '#'"]),
    ],
)
def test_a_corrupt_line_is_named_by_its_number(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], bad: str, needles: list[str]
) -> None:
    lines = good_lines()
    lines.insert(6, bad)
    refused(capsys, [write(tmp_path, lines)], "run.log", *needles)


def test_skip_bad_skips_and_counts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = good_lines()
    lines.insert(6, "this is not a frame")
    lines.insert(30, "\x00\xff garbage")
    out = tmp_path / "summary.json"
    code = cli.main(["replay", write(tmp_path, lines), "--skip-bad", "--json", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "skipped 2 bad lines or records (line 7: 5 fields" in captured.out
    counters = json.loads(out.read_text(encoding="utf-8"))["counters"]
    assert counters["bad_frames"] == 2 and counters["frames"] == 100
    assert [p.split(":")[0] for p in counters["bad_positions"]] == ["line 7", "line 31"]


def test_a_truncated_log_names_its_last_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = Path(write(tmp_path, good_lines()))
    path.write_bytes(path.read_bytes()[:-8])  # the last line cut in its payload (odd digits)
    refused(capsys, [str(path)], "line 100:", "non-hexadecimal")
    path.write_bytes(path.read_bytes()[:-25])  # cut in its time stamp
    refused(capsys, [str(path)], "line 100:", "1 fields")


def test_an_empty_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    refused(capsys, [write(tmp_path, [])], "no CAN data frames in it (0 read)")
    refused(capsys, [write(tmp_path, ["", "   "])], "no CAN data frames in it (0 read)")


def test_a_log_of_another_bus(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = [f"({100 + k / 100:.6f}) can0 123#0102030405060708" for k in range(50)]
    lines += [f"({101 + k / 100:.6f}) can0 080#{k + 1:02X}" for k in range(5)]  # SYNC alone
    refused(
        capsys,
        [write(tmp_path, lines)],
        "none of its 55 frames is a TPDO1 of nodes 1..9",
        "a log of another bus?",
    )


def test_a_log_without_sync(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = [line for line in good_lines() if " 080#" not in line]
    refused(capsys, [write(tmp_path, lines)], "no SYNC (0x080) in its 90 frames", "90 TPDO1")


def test_a_file_that_is_not_there_or_not_a_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    refused(capsys, [str(tmp_path / "missing.log")], "missing.log", "is not a file")
    refused(capsys, [write(tmp_path, good_lines(), "run.txt")], "suffix '.txt', not one of")
    (tmp_path / "dir.log").mkdir()
    refused(capsys, [str(tmp_path / "dir.log")], "is not a file")


def blf_log(tmp_path: Path, cycles: int = 50) -> Path:
    path = tmp_path / "run.blf"
    with can.Logger(str(path)) as writer:
        for line in good_lines(cycles):
            stamp, _, frame = line.split()
            ident, _, data = frame.partition("#")
            writer.on_message_received(
                can.Message(
                    timestamp=float(stamp[1:-1]),
                    arbitration_id=int(ident, 16),
                    data=bytes.fromhex(data),
                    is_extended_id=False,
                )
            )
    return path


def test_a_binary_log_that_is_garbage(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.blf"
    path.write_bytes(b"\x00\x01garbage" * 100)
    refused(capsys, [str(path)], "run.blf")


def test_a_truncated_binary_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = blf_log(tmp_path)
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) // 2])
    refused(capsys, [str(path)], "run.blf: frame ", f"{len(whole)} its header declares (truncated)")
    out = tmp_path / "summary.json"
    assert cli.main(["replay", str(path), "--skip-bad", "--json", str(out)]) == 0
    counters = json.loads(out.read_text(encoding="utf-8"))["counters"]
    assert counters["truncated"] is True and counters["bad_frames"] == 1
    assert 0 < counters["frames"] < 500  # what came before the cut is replayed
