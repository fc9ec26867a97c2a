"""The demo end to end on the virtual bus: rig -> CANopen source -> Pipeline -> SDO write."""

from __future__ import annotations

import io
import struct

import pytest

from dbc import FORCE_AXES
from gateway.cli import main
from gateway.demo import DemoConfig, run_demo

pytestmark = pytest.mark.integration


@pytest.mark.slow
def test_scale_fault_is_recalibrated_and_written_to_the_device() -> None:
    config = DemoConfig(duration_s=24.0, speed=2.0, stuck_at_s=18.0, channel="test-demo")
    out = io.StringIO()
    report = run_demo(config, out)
    text = out.getvalue()
    s1, z2 = 6, 5  # seed-9: x x' y y' z z' S1 S2 S3
    kinds = {(ev.kind, ev.sensor) for ev in report.events}
    assert ("confirmed", s1) in kinds and ("recalibrated", s1) in kinds
    assert ("confirmed", z2) in kinds
    # no other sensor was ever blamed
    blamed = {ev.sensor for ev in report.events if ev.kind in ("isolated", "confirmed")}
    assert blamed == {s1, z2}
    # the accepted scale factor went to the device, read back as the float32 sent
    assert len(report.device_writes) == 1
    sensor, new, stored = report.device_writes[0]
    assert sensor == s1
    assert stored == struct.unpack("<f", struct.pack("<f", new))[0]
    assert abs(new / (1.0 + config.scale_fault_size) - 1.0) < 5e-4  # true K ~ 1.005
    assert report.final_status[s1] == "OK" and report.final_status[z2] != "OK"
    assert report.samples >= 0.95 * 24.0 * 200.0
    assert report.force_rms < 5e-3
    assert "written, read back and stored" in text and "event recalibrated" in text
    # what the gateway published, as a third station decoded it with the DBC
    assert report.publish_errors == 0
    assert report.e2e_problems == {}
    for name in (*FORCE_AXES, "Health", "Diagnosis"):
        assert report.published[name] >= 0.99 * report.samples
    assert [f["Sensor"] for f in report.scale_frames] == [s1]
    assert report.scale_frames[0]["Reason"] == "RECALIBRATED"
    assert report.scale_frames[0]["ScaleFactor"] == stored


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--duration", "5"], "duration: 5.0 s outside [10, 3600]"),
        (["demo", "--speed", "50"], "speed: 50.0 outside [0.1, 10]"),
        (["demo", "--layout", "seed-99"], "preset 'seed-99'"),
    ],
)
def test_bad_arguments_are_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
