"""accelgw monitor: the screen for given reports and sizes, the bus model, the plain lines, a
daemon that goes away, and q / Ctrl-C / a resize on a pseudo-terminal."""

from __future__ import annotations

import logging
import math
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import termios
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from dbc import Codec
from gateway import cli
from gateway.commands import monitor as command
from gateway.control import ControlServer
from gateway.monitor import BAR_FULL_SCALE, BusModel, evidence_bar, plain_line, render
from tests.helpers import WITH_CTRL_C, wait_until

DEADLINE_S = 30.0  # generous: the machine's cores may all be busy
ROOT = Path(__file__).resolve().parents[2]
LABELS = ("x", "x'", "y", "y'", "z", "z'", "S1", "S2", "S3")


def make_report(**changes: Any) -> dict[str, Any]:
    """A watch report of nine sensors as the service sends it: z' excluded, S1 recalibrated."""
    sensors = []
    for j, label in enumerate(LABELS):
        sensors.append(
            {
                "label": label,
                "index": j,
                "status": "EXCLUDED" if label == "z'" else "OK",
                "fault": "stuck" if label == "z'" else "",
                "scale_factor": 1.004946 if label == "S1" else 1.0,
                "device_scale_factor": 1.004946 if label == "S1" else 1.0,
                "evidence": [0.07, 0.05, 0.0, 0.0, 0.06, 0.0, 0.01, 0.01, 1.2][j],
                "used": label != "z'",
                "node": j + 1,
                "channel_state": "online",
            }
        )
    events = [
        {"t": 16.19, "kind": "recalibrated", "sensor": "S1", "fault": None, "old": 1.0,
         "new": 1.004946, "detail": "eq. 6: 2000 samples"},
        {"t": 16.195, "kind": "mode", "sensor": None, "fault": None, "old": None, "new": None,
         "detail": "NOMINAL"},
        {"t": 40.08, "kind": "isolated", "sensor": "z'", "fault": None, "old": None,
         "new": None, "detail": None},
        {"t": 40.08, "kind": "mode", "sensor": None, "fault": None, "old": None, "new": None,
         "detail": "DEGRADED"},
        {"t": 40.245, "kind": "confirmed", "sensor": "z'", "fault": "stuck", "old": None,
         "new": None, "detail": "50 identical outputs"},
        {"t": 40.245, "kind": "excluded", "sensor": "z'", "fault": "stuck", "old": None,
         "new": None, "detail": None},
    ]  # fmt: skip
    report: dict[str, Any] = {
        "t": 46.68,
        "mode": "DEGRADED",
        "valid": True,
        "specific_force": [19.6084, -0.061, -0.5817],
        "statistic": 6.64,
        "threshold": 45.09,
        "fault_tolerance": 1,
        "layout": "seed-9",
        "samples": 9337,
        "status_counts": {"OK": 8, "EXCLUDED": 1},
        "sensors": sensors,
        "policy": "auto",
        "proposals": {},
        "counters": {"cycles": 9337},
        "events": events,
    }
    report.update(changes)
    return report


def screen_lines(width: int, height: int, **changes: Any) -> list[str]:
    return render(make_report(**changes), width, height, title="daemon /run/accelgw/c.sock")


# -- the screen ----------------------------------------------------------------------------------


def test_80x24_shows_mode_force_every_sensor_and_the_newest_events() -> None:
    lines = screen_lines(80, 24)
    assert len(lines) == 24 and all(len(line) <= 80 for line in lines)
    assert lines[0].startswith("accelgw monitor  daemon /run/accelgw/c.sock")
    assert lines[0].endswith("t 46.68 s  samples 9337")
    assert lines[1].split()[:4] == ["mode", "DEGRADED", "valid", "yes"]
    assert lines[2].split() == ["force", "m/s^2", "x", "19.6084", "y", "-0.0610", "z", "-0.5817"]
    assert lines[4].split()[:3] == ["sensor", "status", "K"]
    rows = {line.split()[0]: line for line in lines[5:14]}
    assert set(rows) == set(LABELS)
    assert rows["z'"].split()[1:3] == ["EXCLUDED", "1.000000"] and rows["z'"].endswith("no")
    assert rows["S1"].split()[1:3] == ["OK", "1.004946"] and rows["S1"].endswith("yes")
    # the events, newest first, under their heading; the footer on the last line
    assert lines[14].startswith("events (newest first, 6 of 6)")
    assert lines[15].split()[:3] == ["40.245", "excluded", "z'"]
    assert lines[20].split()[:3] == ["16.190", "recalibrated", "S1"]
    assert "K 1.000000 -> 1.004946" in lines[20]
    assert lines[-1] == "q quit"


def test_evidence_bars_put_the_threshold_at_the_same_place_in_every_row() -> None:
    lines = screen_lines(80, 24)
    rows = lines[5:14]
    bars = [re.search(r"\[[^\]]*\]", row) for row in rows]
    assert all(bar is not None for bar in bars)
    starts = {bar.start() for bar in bars if bar is not None}
    marks = {bar.group().index("|") for bar in bars if bar is not None}
    assert len(starts) == 1 and len(marks) == 1
    # S3 is beyond its threshold: the bar is filled past the mark
    s3 = next(row for row in rows if row.startswith("S3"))
    bar = re.search(r"\[([^\]]*)\]", s3)
    assert bar is not None and bar.group(1).rstrip(".").endswith("#")
    assert len(bar.group(1).rstrip(".")) > bar.group(1).index("|")


@pytest.mark.parametrize(("width", "height"), [(100, 30), (60, 20), (80, 24), (132, 50)])
def test_every_size_gives_exactly_its_lines_and_columns(width: int, height: int) -> None:
    lines = screen_lines(width, height)
    assert len(lines) == height and all(len(line) <= width for line in lines)
    assert lines[-1] == "q quit"
    # the time stays on the title line even when the source has to be cut for it
    assert lines[0].endswith("t 46.68 s  samples 9337")
    labels = [line.split()[0] for line in lines[5:14]]
    assert labels == list(LABELS)


def test_a_resize_to_a_taller_screen_shows_more_events_and_a_wider_one_longer_bars() -> None:
    many = [{"t": float(i), "kind": "mode", "sensor": None, "detail": f"N{i}"} for i in range(10)]
    small, large = screen_lines(60, 20, events=many), screen_lines(100, 30, events=many)
    assert small[14] == "events (newest first, 4 of 10)"
    assert large[14] == "events (newest first, 10 of 10)"
    assert [line.split()[-1] for line in small[15:19]] == ["N9", "N8", "N7", "N6"]

    def bar_width(lines: list[str]) -> int:
        found = re.search(r"\[[^\]]*\]", lines[5])
        assert found is not None
        return len(found.group())

    assert bar_width(large) > bar_width(small)
    assert small[0].endswith("t 46.68 s  samples 9337") and "~" in small[0]


def test_a_screen_too_short_for_the_sensors_says_how_many_it_leaves_out() -> None:
    lines = screen_lines(80, 10)
    assert len(lines) == 10
    assert lines[-2] == "... 6 more sensors (a taller terminal shows them)"
    assert lines[-1] == "q quit"


def test_before_the_first_report_the_screen_waits() -> None:
    lines = render(None, 80, 24, title="bus virtual x", footer="q quit")
    assert lines[0] == "accelgw monitor  bus virtual x"
    assert lines[1] == "waiting for the first report ..."
    assert len(lines) == 24 and lines[-1] == "q quit"


def test_unknown_and_hostile_values_are_drawn_safely() -> None:
    report = make_report(mode="\x1b[2JEVIL", statistic=None, specific_force=None, valid=None)
    report["sensors"][0].update(label="a\x1b]0;x\x07b", evidence=None, scale_factor=None)
    report["sensors"][1].update(evidence=math.nan, used=None)
    lines = render(report, 80, 24, title="t\nx")
    text = "\n".join(lines)
    assert "\x1b" not in text and "\x07" not in text and lines[0].startswith("accelgw monitor  tx")
    assert lines[1].startswith("mode [2JEVIL  valid -")
    assert lines[2].split()[2:] == ["x", "-", "y", "-", "z", "-"]
    first = lines[5]
    assert first.split()[0] == "a]0;xb" and first.split()[2] == "-"


def test_a_report_of_another_shape_is_drawn_without_failing() -> None:
    # what answers on the socket may not be the daemon: lists that are not lists draw nothing
    odd = {"mode": 3, "sensors": 5, "events": "abc", "specific_force": "xyz", "t": "soon"}
    lines = render(odd, 80, 24, title="daemon s")
    assert len(lines) == 24 and lines[1].startswith("mode 3  valid -")
    assert lines[5] == "events (newest first, 0 of 0)"
    assert plain_line(odd).startswith("t=- mode=3 valid=- samples=- f=-,-,-")


def test_evidence_bar_scale() -> None:
    width = 32
    inner = width - 2
    mark = round(inner / BAR_FULL_SCALE)
    assert evidence_bar(0.0, width) == "[" + "." * mark + "|" + "." * (inner - mark - 1) + "]"
    at_threshold = evidence_bar(1.0, width)
    assert at_threshold[1 : mark + 1] == "#" * mark and at_threshold[mark + 1] == "|"
    assert evidence_bar(7.5, width).endswith(">]")
    assert evidence_bar(None, width).strip("[] |") == ""
    assert len(evidence_bar(0.3, 12)) == 12


def test_plain_line_of_a_report() -> None:
    line = plain_line(make_report())
    assert line == (
        "t=46.680 mode=DEGRADED valid=yes samples=9337 f=19.6084,-0.0610,-0.5817 "
        "statistic=6.64/45.09 x=OK x'=OK y=OK y'=OK z=OK z'=EXCLUDED S1=OK S2=OK S3=OK"
    )


# -- the bus model -------------------------------------------------------------------------------


class Gateway:
    """The gateway's frames for the model, encoded with the DBC (counters advanced per frame)."""

    def __init__(self) -> None:
        self.codec = Codec()
        self.counters: dict[str, int] = {}

    def frame(self, name: str, **values: Any) -> tuple[int, bytes]:
        counter = self.counters.get(name, -1) + 1
        self.counters[name] = counter
        data = self.codec.encode(name, {"Counter": counter % 16, **values})
        return self.codec.frame_id(name), data

    def sample(
        self,
        statuses: list[str],
        mode: str,
        *,
        force: float = 9.81,
        suspect: int | str = "NONE",
        unmonitored: int = 0,
    ) -> list[tuple[int, bytes]]:
        frames = [
            self.frame(
                f"SpecificForce{axis}",
                Valid="VALID",
                **{f"Force{axis}": force if axis == "X" else 0.5, f"DeltaVelocity{axis}": 0.0},
            )
            for axis in "XYZ"
        ]
        health = {f"Status{j}": (statuses + ["NOT_FITTED"] * 9)[j] for j in range(9)}
        used = sum(1 << j for j, s in enumerate(statuses) if s == "OK")
        frames.append(
            self.frame(
                "Health",
                **health,
                Mode=mode,
                FaultTolerance=1,
                Detectable=2,
                InEstimate=used,
                FlagTimeOrder=0,
                FlagTimeNotFinite=0,
                FlagBadValue=0,
                FlagAbsent=0,
                FlagCommonMode=0,
                FlagUnmonitored=unmonitored,
            )
        )
        frames.append(
            self.frame(
                "Diagnosis", Suspect=suspect, Statistic=3.5, Threshold=7.0, SuspectEvidence=0.5
            )
        )
        return frames


def test_an_unmonitored_estimate_is_said_on_the_screen_from_the_bus() -> None:
    gateway, model = Gateway(), BusModel()
    for frame_id, data in gateway.sample(["OK"] * 9, "NOMINAL"):
        model.feed(frame_id, data, 1.0)
    report = model.report()
    assert report is not None and report["monitored"] is True
    assert "UNMONITORED" not in render(report, 80, 24, title="bus")[1]
    for frame_id, data in gateway.sample(["OK"] * 9, "DEGRADED", unmonitored=1):
        model.feed(frame_id, data, 1.005)
    report = model.report()
    assert report is not None and report["monitored"] is False
    assert "UNMONITORED" in render(report, 80, 24, title="bus")[1]


def test_bus_model_folds_the_gateways_frames_into_a_report() -> None:
    gateway, model = Gateway(), BusModel()
    assert model.report() is None
    t = 100.0
    for frame_id, data in gateway.sample(["OK"] * 4, "NOMINAL"):
        model.feed(frame_id, data, t)
    model.feed(0x185, b"\x00" * 8, t)  # a node's TPDO: not the gateway's
    for frame_id, data in gateway.sample(["OK", "OK", "FAILED", "OK"], "DEGRADED", suspect=2):
        model.feed(frame_id, data, t + 0.5)
    event_id, event = gateway.frame(
        "ScaleFactorEvent", Sensor=2, Reason="RECALIBRATED", ScaleFactor=1.25, Uncertainty=14.5
    )
    old_id, old = gateway.frame(
        "ScaleFactorOld", Sensor=2, Reason="RECALIBRATED", OldScaleFactor=1.0
    )
    model.feed(event_id, event, t + 0.75)
    model.feed(old_id, old, t + 0.75)
    report = model.report()
    assert report is not None
    assert report["mode"] == "DEGRADED" and report["valid"] is True and report["samples"] == 2
    assert report["specific_force"] == pytest.approx([9.81, 0.5, 0.5], abs=1e-4)
    assert report["statistic"] == pytest.approx(3.5) and report["threshold"] == pytest.approx(7.0)
    sensors = report["sensors"]
    assert [s["label"] for s in sensors] == ["0", "1", "2", "3"]  # NOT_FITTED left out
    assert [s["status"] for s in sensors] == ["OK", "OK", "FAILED", "OK"]
    assert [s["used"] for s in sensors] == [True, True, False, True]
    assert sensors[2]["evidence"] == pytest.approx(0.5) and sensors[0]["evidence"] is None
    assert sensors[2]["scale_factor"] == pytest.approx(1.25) and sensors[0]["scale_factor"] is None
    kinds = [(e["kind"], e["sensor"], e["detail"]) for e in report["events"]]
    assert kinds == [
        ("status", "2", "OK -> FAILED"),
        ("mode", None, "DEGRADED"),
        ("recalibrated", "2", "+-14.5 ppm"),
    ]
    assert report["events"][-1]["old"] == pytest.approx(1.0)
    assert report["events"][-1]["t"] == pytest.approx(0.75)
    assert report["e2e"] == {
        "ok": 12, "corrupted": 0, "repeated": 0, "lost": 0, "lost_frames": 0, "undecodable": 0
    }  # fmt: skip
    assert model.foreign_frames == 1
    lines = render(report, 80, 24, title="bus virtual t")
    assert lines[-2].startswith("E2E ok 12  corrupted 0")


def test_bus_model_counts_corrupted_repeated_and_lost_frames_and_ignores_them() -> None:
    gateway, model = Gateway(), BusModel()
    first = gateway.sample(["OK"] * 3, "NOMINAL")
    for frame_id, data in first:
        model.feed(frame_id, data, 1.0)
    health_id, health = first[3]
    model.feed(health_id, health, 1.1)  # the same frame again: REPEATED, not a new sample
    bad = bytearray(gateway.sample(["FAILED"] * 3, "LOST")[3][1])
    bad[0] ^= 0xFF
    model.feed(health_id, bytes(bad), 1.2)  # CRC wrong: not used
    gateway.sample(["OK"] * 3, "NOMINAL")  # a sample the bus lost
    for frame_id, data in gateway.sample(["OK"] * 3, "NOMINAL"):
        model.feed(frame_id, data, 1.3)
    report = model.report()
    assert report is not None and report["mode"] == "NOMINAL" and report["samples"] == 2
    e2e = report["e2e"]
    assert e2e["corrupted"] == 1 and e2e["repeated"] == 1
    # two samples never arrived whole (the one whose Health was corrupted, and the lost one):
    # each of the five messages jumped its counter by 3, two frames lost each
    assert e2e["lost"] == 5 and e2e["lost_frames"] == 10
    assert report["events"] == []  # a corrupted frame does not change the statuses
    assert plain_line(report).endswith("e2e_bad=7")


def test_bus_model_takes_an_extended_frame_of_the_same_number_for_foreign() -> None:
    gateway, model = Gateway(), BusModel()
    health_id, health = gateway.sample(["OK"], "NOMINAL")[3]
    assert model.feed(health_id, health, 1.0, is_extended=True) is False
    assert model.foreign_frames == 1 and model.samples == 0
    assert model.feed(health_id, health, 1.0) is True


# -- the terminal, rendered through a virtual console ---------------------------------------------


class VirtualConsole:
    """Just enough of a terminal to show what the monitor's output leaves on the screen."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = width, height
        self.rows = [[" "] * width for _ in range(height)]
        self.row = self.col = 0

    def feed(self, text: str) -> None:
        pattern = re.compile(r"\x1b\[(\??[0-9;]*)([A-Za-z])|\r|\n|[^\x1b\r\n]")
        for match in pattern.finditer(text):
            token = match.group()
            if match.group(2):
                self._control(match.group(1), match.group(2))
            elif token == "\r":
                self.col = 0
            elif token == "\n":
                self.row = min(self.row + 1, self.height - 1)
            elif self.col < self.width:
                self.rows[self.row][self.col] = token
                self.col += 1

    def _control(self, argument: str, final: str) -> None:
        if final == "H":
            self.row = self.col = 0
        elif final == "K":
            self.rows[self.row][self.col :] = [" "] * (self.width - self.col)
        elif final == "J":
            start = 0 if argument == "2" else self.row + 1
            if argument != "2":
                self.rows[self.row][self.col :] = [" "] * (self.width - self.col)
            for r in range(start, self.height):
                self.rows[r] = [" "] * self.width
        # h / l: modes (alternate screen, cursor) that change nothing drawn

    def lines(self) -> list[str]:
        return ["".join(row).rstrip() for row in self.rows]


class FakeTerminal:
    """A stdout that says it is a terminal of a size the test sets."""

    def __init__(self, width: int, height: int) -> None:
        self.size = (width, height)
        self.written: list[str] = []

    def write(self, text: str) -> int:
        self.written.append(text)
        return len(text)

    def flush(self) -> None:
        pass

    def fileno(self) -> int:
        raise OSError("not a real terminal")

    def isatty(self) -> bool:
        return True


def test_screen_redraws_in_place_and_clears_all_after_a_resize(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = FakeTerminal(80, 24)
    monkeypatch.setattr(shutil, "get_terminal_size", lambda fallback=(80, 24): out.size)
    report = make_report()
    with command.Screen(out, None) as screen:  # type: ignore[arg-type]
        screen.draw(report, "daemon s", "q quit")
        screen.draw(report, "daemon s", "q quit")
        first, second = out.written[1], out.written[2]
        console = VirtualConsole(80, 24)
        console.feed("".join(out.written))
        # the last column stays free: some terminals wrap when it is written
        assert console.lines() == render(report, 79, 24, title="daemon s")
        assert first.startswith("\x1b[2J\x1b[H")  # the first draw clears
        assert second.startswith("\x1b[H") and "\x1b[2J" not in second  # then in place
        out.size = (100, 30)
        screen.draw(report, "daemon s", "q quit")
        assert out.written[-1].startswith("\x1b[2J\x1b[H")
        large = VirtualConsole(100, 30)
        large.feed(out.written[-1])
        assert large.lines() == render(report, 99, 30, title="daemon s")
        out.size = (60, 20)
        screen.draw(report, "daemon s", "q quit")
        small = VirtualConsole(60, 20)
        small.feed(out.written[-1])
        assert small.lines() == render(report, 59, 20, title="daemon s")
    assert out.written[0].startswith("\x1b[?1049h")  # the alternate screen, given back after
    assert out.written[-1] == "\x1b[?25h\x1b[?1049l"


# -- against a fake daemon -----------------------------------------------------------------------


@pytest.fixture
def short_dir() -> Iterator[Path]:
    path = Path(tempfile.mkdtemp(prefix="accelgw-mon-"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def server(short_dir: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[ControlServer]:
    monkeypatch.setattr(logging.getLogger("gateway.control"), "disabled", True)

    def handle(command_name: str, request: Any, caller: Any) -> dict[str, Any]:
        return make_report()

    served = ControlServer(short_dir / "c.sock", handle, commands={"status": False}).start()
    yield served
    served.close()


def test_plain_lines_every_nth_report_then_exit_3_when_the_daemon_goes_away(
    server: ControlServer, capsys: pytest.CaptureFixture[str]
) -> None:
    result: list[int] = []
    argv = ["monitor", "--socket", os.fspath(server.path), "--every", "2"]
    watcher = threading.Thread(target=lambda: result.append(cli.main(argv)))
    watcher.start()
    wait_until(lambda: server.counters()["watchers"] == 1, DEADLINE_S, what="the monitor's watch")
    for index in range(6):
        server.broadcast(make_report(t=float(index), samples=index))
    server.close()  # the daemon goes away: the client's stream is cut
    watcher.join(DEADLINE_S)
    assert not watcher.is_alive() and result == [3]
    out, err = capsys.readouterr()
    assert out.splitlines() == [
        plain_line(make_report(t=float(index), samples=index)) for index in (1, 3, 5)
    ]
    assert err.count("\n") == 1 and "the daemon closed the stream" in err


def test_by_default_every_20th_report_is_asked_for(
    server: ControlServer, capsys: pytest.CaptureFixture[str]
) -> None:
    # ten a second at 200 Hz: every report would be 200 a second, more than a busy machine
    # reads before the daemon's queue of 64 fills and the watch is dropped
    result: list[int] = []
    watcher = threading.Thread(
        target=lambda: result.append(cli.main(["monitor", "--socket", os.fspath(server.path)]))
    )
    watcher.start()
    wait_until(lambda: server.counters()["watchers"] == 1, DEADLINE_S, what="the monitor's watch")
    for index in range(1, 41):
        server.broadcast(make_report(samples=index))
    server.close()
    watcher.join(DEADLINE_S)
    assert result == [3]
    out, _ = capsys.readouterr()
    assert [line.split()[3] for line in out.splitlines()] == ["samples=20", "samples=40"]


def test_no_daemon_is_one_line_and_exit_3(
    short_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["monitor", "--socket", os.fspath(short_dir / "none.sock")])
    _, err = capsys.readouterr()
    assert code == 3 and err.count("\n") == 1
    assert err.startswith("accelgw monitor: daemon unreachable: no control socket at")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--every", "0"], "--every: 0 is outside [1, 1000000]"),
        (["--socket", "s", "--interface", "virtual"], "--socket: 's' and --interface 'virtual'"),
        (["--channel", "vcan0"], "--channel: 'vcan0' needs --interface"),
        (["--interface", "virtual", "--port", "5"], "--port: 5 is for --interface udp_multicast"),
        (["--interface", "udp_multicast", "--port", "0"], "--port: 0 is outside [1, 65535]"),
        (["--interface", "nosuch"], "--interface: 'nosuch' is not a python-can interface"),
    ],
)
def test_bad_options_are_one_line_and_exit_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["monitor", *argv])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and message in err, err


def test_bus_view_in_plain_lines(capsys: pytest.CaptureFixture[str]) -> None:
    import can

    channel = f"monitor-{os.getpid()}-{time.monotonic_ns()}"
    gateway = Gateway()
    sender = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    receiver = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        source = command.BusSource(receiver, f"virtual {channel}", every=2)
        for _ in range(4):
            for frame_id, data in gateway.sample(["OK", "SUSPECT"], "NOMINAL"):
                sender.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        reports: list[dict[str, Any]] = []
        deadline = time.monotonic() + DEADLINE_S
        while len(reports) < 2 and time.monotonic() < deadline:
            reports += source.reports(0.05)
    finally:
        sender.shutdown()
        receiver.shutdown()
    assert [r["samples"] for r in reports] == [2, 4]
    assert plain_line(reports[-1]).endswith("0=OK 1=SUSPECT e2e_bad=0")


# -- a real pseudo-terminal: q, Ctrl-C, a resize -------------------------------------------------


class Pty:
    """``accelgw monitor`` in a child process whose terminal is a pseudo-terminal of ours."""

    def __init__(self, argv: list[str], size: tuple[int, int]) -> None:
        self.master, slave = os.openpty()
        termios.tcsetwinsize(self.master, (size[1], size[0]))
        # the child makes the pty its controlling terminal (Ctrl-C, SIGWINCH) and runs the CLI
        code = (
            f"{WITH_CTRL_C}; import fcntl, sys, termios; fcntl.ioctl(0, termios.TIOCSCTTY, 0); "
            "from gateway.cli import main; sys.exit(main(sys.argv[1:]))"
        )
        self.process = subprocess.Popen(
            [sys.executable, "-c", code, *argv],
            stdin=slave,
            stdout=slave,
            stderr=slave,
            cwd=ROOT,
            start_new_session=True,
        )
        os.close(slave)
        self.output = ""

    def read_until(self, condition: Callable[[str], bool], what: str) -> None:
        deadline = time.monotonic() + DEADLINE_S
        while not condition(self.output):
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"timed out waiting for {what}; got {self.output[-500:]!r}"
            ready, _, _ = select.select([self.master], [], [], min(remaining, 0.5))
            if ready:
                try:
                    chunk = os.read(self.master, 65536)
                except OSError:  # EIO: the child closed its side
                    chunk = b""
                if not chunk:
                    assert condition(self.output), f"child ended before {what}"
                    return
                self.output += chunk.decode("utf-8", "replace")

    def finish(self) -> int:
        self.read_until(lambda text: text.endswith("\x1b[?1049l"), "the terminal given back")
        code = self.process.wait(DEADLINE_S)
        return code

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(DEADLINE_S)
        os.close(self.master)


@pytest.fixture
def pty_monitor(server: ControlServer) -> Iterator[Callable[[], Pty]]:
    started: list[Pty] = []

    def start() -> Pty:
        argv = ["monitor", "--socket", os.fspath(server.path), "--every", "1"]
        terminal = Pty(argv, (80, 24))
        started.append(terminal)
        wait_until(
            lambda: server.counters()["watchers"] == 1, DEADLINE_S, what="the monitor's watch"
        )
        server.broadcast(make_report())
        terminal.read_until(lambda text: "DEGRADED" in text, "the first screen")
        return terminal

    yield start
    for terminal in started:
        terminal.close()


def _local_flags(fd: int) -> int:
    return int(termios.tcgetattr(fd)[3])


@pytest.mark.parametrize("key", [b"q", b"\x03"], ids=["q", "ctrl-c"])
def test_q_and_ctrl_c_quit_with_the_terminal_restored(
    pty_monitor: Callable[[], Pty], key: bytes
) -> None:
    terminal = pty_monitor()
    before = _local_flags(terminal.master)
    assert not before & termios.ICANON  # the view reads keys one by one meanwhile
    os.write(terminal.master, key)
    assert terminal.finish() == 0
    after = _local_flags(terminal.master)
    assert after & termios.ICANON and after & termios.ECHO  # the line discipline as it was
    assert terminal.output.startswith("\x1b[?1049h")
    assert "Traceback" not in terminal.output


def test_a_resize_redraws_at_the_new_size(pty_monitor: Callable[[], Pty]) -> None:
    terminal = pty_monitor()
    mark = len(terminal.output)
    termios.tcsetwinsize(terminal.master, (30, 100))  # rows, columns: SIGWINCH to the child

    def redrawn_at_100x30(text: str) -> bool:
        frame = text[mark:]
        start = frame.rfind("\x1b[2J\x1b[H")
        if start < 0 or not frame.endswith("\x1b[J"):
            return False
        console = VirtualConsole(100, 30)
        console.feed(frame[start:])
        return console.lines()[29].startswith("q quit") and "samples 9337" in console.lines()[0]

    terminal.read_until(redrawn_at_100x30, "a redraw at 100x30")
    frame = terminal.output[mark:]
    console = VirtualConsole(100, 30)
    console.feed(frame[frame.rfind("\x1b[2J\x1b[H") :])
    expected = render(make_report(), 99, 30, title="x")
    assert console.lines()[1:29] == expected[1:29]
    os.write(terminal.master, b"q")
    assert terminal.finish() == 0


def test_the_daemon_going_away_ends_the_screen_with_exit_3(
    pty_monitor: Callable[[], Pty], server: ControlServer
) -> None:
    terminal = pty_monitor()
    server.close()
    code = terminal.process.wait(DEADLINE_S)
    terminal.read_until(lambda text: "the daemon closed the stream" in text, "the message")
    assert code == 3
    tail = terminal.output[terminal.output.rfind("\x1b[?1049l") :]
    assert tail.count("\n") == 1 and "accelgw monitor: the daemon closed the stream" in tail


def test_sigterm_restores_the_terminal_and_exits_143(pty_monitor: Callable[[], Pty]) -> None:
    terminal = pty_monitor()
    terminal.process.send_signal(signal.SIGTERM)
    assert terminal.finish() == 128 + signal.SIGTERM
    after = _local_flags(terminal.master)
    assert after & termios.ICANON and after & termios.ECHO
    assert "Traceback" not in terminal.output


def test_help_has_no_markup(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["monitor", "--help"])
    out = capsys.readouterr().out
    assert exit_info.value.code == 0 and "`" not in out and "monitor" in out
