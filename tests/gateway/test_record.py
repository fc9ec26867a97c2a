"""accelgw record: frames of a virtual bus written in each format and read back with
python-can's readers; the end by duration, Ctrl-C and SIGTERM; bad input in one line."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from gateway import cli
from gateway.commands.record import RECORD_SUFFIXES, Recording
from tests.helpers import ACCELGW, wait_until

DEADLINE_S = 30.0  # generous: the machine's cores may all be busy
ROOT = Path(__file__).resolve().parents[2]

FRAMES = [
    can.Message(arbitration_id=0x080, data=b"\x05", is_extended_id=False),  # SYNC with counter
    can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x693, data=b"\xaa\x01\x00\x00\x00\x00\x80", is_extended_id=False),
    can.Message(arbitration_id=0x18FF0001, data=b"\x01\x02\x03", is_extended_id=True),
    can.Message(arbitration_id=0x701, data=b"", is_extended_id=False),
]  # fmt: skip


@pytest.fixture
def channel() -> str:
    # a name ending in digits would be taken for a channel number by the BLF and ASC writers
    return f"record-{os.getpid()}-{time.monotonic_ns()}-x"


@pytest.fixture
def buses(channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    recorder = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    sender = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    yield recorder, sender
    sender.shutdown()
    recorder.shutdown()


def read_back(path: Path) -> list[can.Message]:
    with can.LogReader(path) as reader:
        return list(reader)


@pytest.mark.parametrize("suffix", RECORD_SUFFIXES)
def test_frames_on_the_bus_are_read_back_from_the_file(
    suffix: str, buses: tuple[can.BusABC, can.BusABC], tmp_path: Path
) -> None:
    recorder, sender = buses
    path = tmp_path / f"flight{suffix}"
    recording = Recording(recorder, path)
    stop = threading.Event()
    thread = threading.Thread(target=recording.run, args=(stop,))
    thread.start()
    try:
        for message in FRAMES:
            sender.send(message)
        wait_until(
            lambda: recording.frames >= len(FRAMES) or not thread.is_alive(),
            DEADLINE_S,
            what=f"{len(FRAMES)} frames recorded",
        )
        assert thread.is_alive()
    finally:
        stop.set()
        thread.join(DEADLINE_S)
    assert not thread.is_alive()
    got = read_back(path)
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in FRAMES
    ]
    times = [m.timestamp for m in got]
    assert times == sorted(times) and times[-1] - times[0] < DEADLINE_S


def test_the_candump_log_is_candump_l_lines(
    buses: tuple[can.BusABC, can.BusABC], tmp_path: Path
) -> None:
    recorder, sender = buses
    path = tmp_path / "flight.log"
    sender.send(FRAMES[1])
    Recording(recorder, path).run(threading.Event(), duration_s=0.5)
    [line] = path.read_text().splitlines()
    stamp, _channel, frame, *_direction = line.split()
    assert stamp.startswith("(") and stamp.endswith(")") and frame == "181#0001020304050607"


def test_a_duration_ends_the_recording_with_exit_0(
    channel: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "quiet.blf"
    argv = ["record", "--interface", "virtual", "--channel", channel, str(path)]
    code = cli.main([*argv, "--duration", "0.3"])
    out, err = capsys.readouterr()
    assert code == 0 and err == ""
    words = out.splitlines()[-1].split()
    assert words[:5] == ["accelgw", "record:", "0", "frames", "in"]
    assert 0.3 <= float(words[5]) < DEADLINE_S and words[6:] == ["s", "to", str(path)]
    assert read_back(path) == []  # a complete, empty BLF file


@pytest.mark.slow
@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT], ids=["term", "int"])
def test_a_stop_signal_ends_the_recording_with_a_complete_file(
    stop_signal: signal.Signals, tmp_path: Path
) -> None:
    path = tmp_path / "stopped.blf"
    process = subprocess.Popen(
        [*ACCELGW, "record", "--interface", "virtual", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert process.stdout is not None
        first = process.stdout.readline()  # said once the bus is open and the file created
        assert first.startswith("accelgw record: virtual"), first
        process.send_signal(stop_signal)
        out, err = process.communicate(timeout=DEADLINE_S)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate(timeout=DEADLINE_S)
    assert process.returncode == 0, err
    assert "Traceback" not in err and out.startswith("accelgw record: 0 frames in")
    assert read_back(path) == []


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["flight.txt"], "FILE: 'flight.txt' has suffix '.txt', not one of .log, .asc, .blf, .csv"),
        (["flight"], "FILE: 'flight' has suffix 'none'"),
        (["nodir/flight.log"], "FILE: 'nodir/flight.log' is in 'nodir', not a directory"),
        (["exists.log"], "FILE: 'exists.log' exists (another name, or --overwrite)"),
        (["f.log", "--duration", "0"], "--duration: 0.0 is outside (0, 604800] seconds"),
        (["f.log", "--duration", "nan"], "--duration: nan is outside (0, 604800] seconds"),
        (["f.log", "--port", "70000"], "--port: 70000 is outside [1, 65535]"),
        (["f.log", "--interface", "virtual", "--port", "5"], "--port: 5 is for --interface"),
        (["f.log", "--interface", "nosuch"], "--interface: 'nosuch' is not a python-can"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    argv: list[str],
    message: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "exists.log").write_text("")
    code = cli.main(["record", *argv])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "f.log").exists()


def test_overwrite_replaces_an_existing_file(
    channel: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "again.log"
    path.write_text("old\n")
    argv = ["record", "--interface", "virtual", "--channel", channel, str(path), "--overwrite"]
    assert cli.main([*argv, "--duration", "0.1"]) == 0
    assert path.read_text() == ""


def test_help_has_no_markup(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["record", "--help"])
    out = capsys.readouterr().out
    assert exit_info.value.code == 0 and "`" not in out and "record" in out
