"""``accelgw replay``: the capture of a simulated flight, the formats, SDO scale factors, JSON.

The acceptance test replays ``tests/data/capture.log`` (made by ``tests/data/make_capture.py``:
the simulated rig and the gateway service on a virtual bus, recorded in candump ``-L`` form)
and requires the live run's status changes, read from the gateway's own Health frames in the
log, in the same cycles as the replay's.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import can
import numpy as np
import pytest

from drivers import device_profile as P
from fdir import SensorArray
from gateway import cli
from gateway.config import GatewayConfig, load_config
from gateway.replay import ReplaySetup, replay_log
from gateway.replay_report import residuals
from gateway.service import load_layout
from tests.helpers import Terminal

DATA = Path(__file__).resolve().parents[1] / "data"
CAPTURE = DATA / "capture.log"
CAPTURE_CONFIG = DATA / "capture.toml"
NODES = P.DEFAULT_NODE_IDS
SEED9 = SensorArray.preset("seed-9")


def capture_setup(**fdir: object) -> ReplaySetup:
    config = load_config(CAPTURE_CONFIG)
    if fdir:
        config = config.replace(fdir=fdir)
    return ReplaySetup.from_config(config, load_layout(config), config_given=True)


# -- the acceptance test ----------------------------------------------------------------------


@pytest.mark.slow
def test_replaying_the_capture_gives_the_live_runs_status_changes_in_the_same_cycles() -> None:
    result = replay_log(CAPTURE, capture_setup())
    live = result.live
    assert live is not None, "the capture holds the gateway's Health frames"
    assert live.lost == 0 and live.unusable == 0
    assert live.compared_samples == result.samples > 1900
    assert live.live, "the flight's fault changed some status"
    assert live.replay == live.live
    assert live.equal and live.first_difference() is None
    # the stuck sensor is isolated, then excluded, in the same cycles in both runs
    changes = [(c["sensor"], c["from"], c["to"]) for c in live.live]
    assert ("z'", "OK", "SUSPECT") in changes and ("z'", "SUSPECT", "EXCLUDED") in changes
    kinds = {(e["sensor"], e["kind"]) for e in result.events()}
    assert {("z'", "isolated"), ("z'", "confirmed"), ("z'", "excluded")} <= kinds
    assert result.scale_sources == ["sdo"] * 9
    assert result.assembly.cycles == result.samples


def test_a_different_pipeline_is_seen_to_differ_from_the_live_run() -> None:
    # a pipeline that believes the sensors twice as noisy isolates the stuck sensor later
    result = replay_log(CAPTURE, capture_setup(noise_sigma=4e-3))
    assert result.live is not None and not result.live.equal
    difference = result.live.first_difference()
    assert difference is not None
    assert difference["live"]["to"] == difference["replay"]["to"] == "DEGRADED"
    assert difference["replay"]["cycle"] > difference["live"]["cycle"]


def test_the_command_writes_the_json_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "summary.json"
    code = cli.main(["replay", str(CAPTURE), "--config", str(CAPTURE_CONFIG), "--json", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "\r" not in captured.err  # no progress when stderr is not a terminal
    assert "the same 4 status changes in the same cycles" in captured.out
    summary = json.loads(out.read_text(encoding="utf-8"))
    assert summary["layout"] == "seed-9"
    assert summary["samples"] == summary["counters"]["cycles"] > 1900
    assert set(summary["counters"]["missing"]) == set(summary["labels"])
    assert summary["events"] and all(
        set(e) == {"t", "cycle", "sensor", "kind", "fault"} for e in summary["events"]
    )
    first = summary["events"][0]
    assert first["sensor"] == "z'" and first["kind"] == "isolated" and first["fault"] is None
    # the fault is at 3 s of flight, SYNC 600 at 200 Hz; t counts seconds from the first SYNC
    assert 600 < first["cycle"] < 700 and first["t"] >= 3.0
    assert summary["final_status"]["z'"] == "EXCLUDED"
    assert summary["live"]["equal"] is True


@pytest.mark.slow
def test_the_report_has_its_page_and_plots(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("matplotlib")
    report = tmp_path / "report"
    code = cli.main(
        ["replay", str(CAPTURE), "--config", str(CAPTURE_CONFIG), "--report", str(report)]
    )
    assert code == 0, capsys.readouterr().err
    page = (report / "index.html").read_text(encoding="utf-8")
    for name in ("statistic.png", "health.png", "force.png", "scale.png", "residuals.png"):
        assert (report / name).stat().st_size > 1000
        assert f"src='{name}'" in page
    assert "Live run against the replay" in page and "isolated" in page


@pytest.mark.slow
def test_the_residuals_show_the_stuck_sensor_and_leave_the_healthy_in_the_noise() -> None:
    result = replay_log(CAPTURE, capture_setup())
    r = residuals(result)
    assert r.shape == (result.samples, len(result.labels))
    stuck = result.labels.index("z'")
    after = (result.t > 5.0) & (result.t < 10.0)  # z' stuck from 3 s, the flight ends at 10 s
    typical = np.nanmedian(np.abs(r[after]), axis=0)
    sigma = 2e-3
    assert typical[stuck] > 20 * sigma
    healthy = [j for j in range(len(result.labels)) if j != stuck]
    assert (typical[healthy] < sigma).all()


def test_without_matplotlib_the_report_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "matplotlib" else real(name)
    )
    code = cli.main(["replay", str(CAPTURE), "--report", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip() == (
        "accelgw replay: error: --report: matplotlib is not installed "
        "(pip install 'accelgw[plots]')"
    )


# -- synthetic logs: formats and scale factors ---------------------------------------------------


def cycle_messages(cycles: int, t0: float = 100.0) -> list[can.Message]:
    """SYNC with counter and nine answers per cycle at 200 Hz, on a level, still rig."""
    gravity = SEED9.H @ [0.0, 0.0, -9.80665]
    out = []
    for k in range(cycles):
        t = t0 + k * 0.005
        counter = k % 240 + 1
        out.append(message(t, P.SYNC_COB_ID, bytes([counter])))
        for j, node in enumerate(NODES):
            data = struct.pack("<fBB", float(gravity[j]), 0, counter)
            out.append(message(t + 0.0002 * (j + 1), P.TPDO1_BASE + node, data))
    return out


def message(t: float, can_id: int, data: bytes) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=can_id, data=data, is_extended_id=False)


def upload_response(t: float, node: int, value: float) -> can.Message:
    data = bytes([0x43, 0x00, 0x21, 0x00]) + struct.pack("<f", value)
    return message(t, P.SDO_TX_BASE + node, data)


def write_log(path: Path, messages: list[can.Message]) -> Path:
    with can.Logger(str(path)) as writer:
        for m in messages:
            writer.on_message_received(m)
    return path


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv", ".db"])
def test_every_format_gives_the_same_samples(tmp_path: Path, suffix: str) -> None:
    log = write_log(tmp_path / f"run{suffix}", cycle_messages(50))
    result = replay_log(log, ReplaySetup.from_config(GatewayConfig(), SEED9, config_given=False))
    assert result.samples == 50 and result.assembly.complete == 50
    assert result.final_status() == dict.fromkeys(result.labels, "OK")
    assert result.t[1] == pytest.approx(0.005, abs=1e-5)


def test_scale_factors_come_from_the_sdo_traffic_before_the_first_sync(tmp_path: Path) -> None:
    messages = [upload_response(99.0, node, 1.0 + node / 1000) for node in NODES[:8]]
    messages.append(upload_response(99.5, 2, 1.5))  # a later read before the first SYNC wins
    messages += cycle_messages(20)
    # after the first SYNC: node 9's first transfer is taken; node 1's later write is not
    messages.append(upload_response(100.05, 9, 1.009))
    write = bytes([0x23, 0x00, 0x21, 0x00]) + struct.pack("<f", 1.2)
    messages.append(message(100.06, P.SDO_RX_BASE + 1, write))
    messages.append(
        message(100.061, P.SDO_TX_BASE + 1, bytes([0x60, 0x00, 0x21, 0x00, 0, 0, 0, 0]))
    )
    log = write_log(tmp_path / "run.log", messages)
    result = replay_log(log, ReplaySetup.from_config(GatewayConfig(), SEED9, config_given=False))
    assert result.scale_sources == ["sdo"] * 9
    expected = [1.001, 1.5, 1.003, 1.004, 1.005, 1.006, 1.007, 1.008, 1.009]
    assert result.scale_factors == pytest.approx(expected, rel=1e-6)
    assert result.scale_traffic.seen[0][-1][1:] == (pytest.approx(1.2), "download")


def test_without_sdo_traffic_the_default_is_said_on_stderr(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = write_log(tmp_path / "run.log", cycle_messages(20))
    assert cli.main(["replay", str(log)]) == 0
    err = capsys.readouterr().err
    assert err.strip() == (
        "accelgw replay: no scale factor of x, x', y, y', z, z', S1, S2, S3 in the log's SDO "
        "traffic and no --config: the EDS default 1.0"
    )
    result = replay_log(log, ReplaySetup.from_config(GatewayConfig(), SEED9, config_given=True))
    assert result.scale_sources == ["config"] * 9


# -- progress ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_progress_in_blocks_gives_the_same_run(monkeypatch: pytest.MonkeyPatch) -> None:
    import gateway.replay_log
    from gateway import replay

    whole = replay_log(CAPTURE, capture_setup())
    monkeypatch.setattr(replay, "_RUN_BLOCK", 300)  # the pipeline in seven blocks
    monkeypatch.setattr(gateway.replay_log, "_PROGRESS_EVERY", 1000)
    seen: list[tuple[str, float | None, int]] = []
    blocks = replay_log(CAPTURE, capture_setup(), progress=lambda *a: seen.append(a))
    assert {stage for stage, _, _ in seen} == {"read", "run"}
    reads = [f for stage, f, _ in seen if stage == "read"]
    assert reads == sorted(reads) and all(f is not None and 0 < f <= 1 for f in reads)
    assert [c for stage, _, c in seen if stage == "run"][-1] == whole.samples
    assert blocks.events() == whole.events()
    assert (blocks.run.status == whole.run.status).all()
    np.testing.assert_array_equal(blocks.run.specific_force, whole.run.specific_force)


@pytest.mark.slow
def test_progress_is_drawn_on_a_terminal_and_cleared(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    import gateway.replay_log

    monkeypatch.setattr(gateway.replay_log, "_PROGRESS_EVERY", 1000)
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    assert cli.main(["replay", str(CAPTURE), "--config", str(CAPTURE_CONFIG)]) == 0
    assert "\raccelgw replay: reading the log" in terminal.text
    assert terminal.text.endswith("\r" + " " * 60 + "\r")  # the line is cleared at the end
    assert "\r" not in capsys.readouterr().out


def test_the_pipeline_is_built_as_the_daemon_builds_it() -> None:
    # replay's build_pipeline mirrors GatewayService._build_pipeline: the same settings in
    from types import SimpleNamespace

    from gateway.replay import build_pipeline
    from gateway.service import GatewayService

    config = load_config(CAPTURE_CONFIG).replace(
        fdir={"method": "glt", "confirm_samples": 7, "self_calibration": False}
    )
    scale = [1.0 + k / 100 for k in range(9)]
    theirs = GatewayService._build_pipeline(
        SimpleNamespace(config=config, array=SEED9, sample_rate_hz=None),  # type: ignore[arg-type]
        scale,
    )
    mine = build_pipeline(SEED9, scale, config.fdir, config.source.sync_rate_hz)
    for key in ("method_name", "rate_hz", "confirm_samples", "clear_samples"):
        assert getattr(mine, key) == getattr(theirs, key), key
    assert repr(mine.thresholds) == repr(theirs.thresholds)  # budgets, errors, rate, noise
    assert (mine.recovery is None) == (theirs.recovery is None)
    np.testing.assert_array_equal(mine.scale_factors, theirs.scale_factors)
    np.testing.assert_array_equal(mine.noise_sigma, theirs.noise_sigma)
