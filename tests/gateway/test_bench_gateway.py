"""``accelgw bench gateway``: the bus-limit arithmetic, its options, its verdicts, and a smoke run.

No timing is checked: a benchmark is a command, never a timed test. The smoke run starts the
rig and the baseline listener as processes of their own on a UDP port picked for the run.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
import types
from pathlib import Path
from typing import Any

import pytest

from gateway import cli
from gateway.bench import TARGETS
from gateway.bench import gateway as bench

_FIELDS = {f.name for f in dataclasses.fields(bench.RateResult)}


def test_gateway_target_is_registered() -> None:
    assert TARGETS["gateway"] == "gateway.bench.gateway"


@pytest.mark.parametrize(
    ("dlc", "worst", "plain"),
    [(0, 55, 47), (1, 65, 55), (6, 115, 95), (8, 135, 111)],
)
def test_frame_bits_with_and_without_worst_case_stuffing(dlc: int, worst: int, plain: int) -> None:
    assert bench.frame_bits(dlc, stuffing=True) == worst
    assert bench.frame_bits(dlc, stuffing=False) == plain


def test_frame_bits_refuses_a_dlc_beyond_classic_can() -> None:
    with pytest.raises(ValueError, match=r"data_bytes: value 9 outside 0\.\.8"):
        bench.frame_bits(9, stuffing=True)


def test_bus_limit_of_sync_nine_tpdos_and_the_dbcs_five_periodic_frames() -> None:
    limit = bench.bus_limit()
    assert limit.frames == (
        ("SYNC", 1, 1),
        ("TPDO1", 6, 9),
        ("SpecificForceX", 8, 1),
        ("SpecificForceY", 8, 1),
        ("SpecificForceZ", 8, 1),
        ("Health", 8, 1),
        ("Diagnosis", 8, 1),
    )
    # the figures of docs/messages.md: 65 + 9 x 115 + 5 x 135 and 55 + 9 x 95 + 5 x 111
    assert (limit.bits_worst, limit.bits_unstuffed) == (1775, 1465)
    assert limit.cycles_worst == pytest.approx(563.38, abs=0.01)
    assert limit.cycles_unstuffed == pytest.approx(682.59, abs=0.01)
    assert bench.default_rates(limit) == (200.0, 400.0, 563.0, 600.0, 682.0, 800.0, 1000.0)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--rates", "200,fast"], "--rates: value 'fast' is not a number"),
        (["--rates", "5"], "--rates: value 5 outside 10..1000 Hz"),
        (["--rates", "1200"], "--rates: value 1200 outside 10..1000 Hz"),
        (["--seconds", "0.1"], "--seconds: value 0.1 outside 0.5..3600"),
        (["--port", "80"], "--port: value 80 outside 1024..65535 (0: a free one)"),
        (["--json", "no-such-directory/figures.json"], "does not exist (it is not created)"),
    ],
)
def test_bad_options_are_refused_in_one_line_before_anything_runs(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    if argv[0] == "--json":
        argv = ["--json", str(tmp_path / argv[1])]
    assert cli.main(["bench", "gateway", *argv]) == cli.EXIT_USAGE
    captured = capsys.readouterr()
    assert captured.out == ""  # refused before the first line of the report
    assert captured.err.startswith("accelgw bench: error: ") and captured.err.count("\n") == 1
    assert message in captured.err


def _result(rate: float, **changes: float) -> bench.RateResult:
    values: dict[str, Any] = dict.fromkeys(_FIELDS, 1.0)
    values.update(rate_hz=rate, missed=0, cpu_share=0.2, latency_p99_ms=1.0)
    values.update(changes)
    return bench.RateResult(**values)


def test_verdict_at_the_bus_limit_and_the_highest_rate_without_a_missed_cycle() -> None:
    limit = bench.bus_limit()
    results = [_result(200.0), _result(682.0, cpu_share=0.5), _result(800.0, missed=3)]
    v = bench.verdict(results, limit)
    assert v.highest_sustained_hz == 682.0 and v.goal_rate_hz == 682.0
    assert v.sustained and not v.cpu_goal_met and v.latency_goal_met
    v = bench.verdict([_result(682.0, missed=1, cpu_share=0.1, latency_p99_ms=3.0)], limit)
    assert v.highest_sustained_hz is None and not v.cpu_goal_met and not v.latency_goal_met
    v = bench.verdict([_result(200.0)], limit)
    assert not v.measured_at_goal_rate and v.highest_sustained_hz == 200.0


def test_only_a_rate_without_cycles_latency_or_baseline_frames_is_wrong() -> None:
    assert bench.wrong_results([_result(200.0, missed=50, latency_p99_ms=40.0)]) == []
    # a slow service still working through the samples of its start: slow, not wrong
    assert bench.wrong_results([_result(1000.0, latency_samples=0, latency_unstamped=900)]) == []
    wrong = bench.wrong_results(
        [
            _result(200.0, cycles=0),
            _result(400.0, latency_samples=0, latency_unstamped=0),
            _result(600.0, baseline_frames=0),
        ]
    )
    assert wrong == [
        "200 Hz: no cycle closed or processed in 1.0 s",
        "400 Hz: no sample's SpecificForce frames were seen sent",
        "600 Hz: the baseline listener received no frame",
    ]


def test_thread_roles_tell_the_service_threads_from_the_rig_and_the_baseline() -> None:
    main = threading.main_thread().ident
    assert main is not None
    notifier = 'Notifier for bus "Virtual bus channel c"'
    before = {main: ("MainThread", 1.0), 11: (notifier, 5.0), 12: (notifier, 2.0)}
    after = {
        main: ("MainThread", 1.5),
        11: (notifier, 5.25),  # the rig's notifier: there before the service
        12: (notifier, 2.125),  # the baseline's
        13: (notifier, 0.5),  # the service's: new since the service started
        14: ("canopen-source-sync", 0.0625),
        15: ("accelgw-writeback", 0.03125),
        16: ("Cyclic send task for 0x701", 0.0078125),  # a node's heartbeat
    }
    roles = bench.thread_roles(before, after, preexisting={main, 11, 12}, baseline={12})
    assert roles == {
        "cycle": 0.5,
        "receive": 0.5,
        "sync": 0.0625,
        "service_other": 0.03125,
        "rig": 0.25 + 0.0078125,
        "baseline": 0.125,
    }


def _check_report(out: str, doc: dict[str, Any]) -> None:
    assert "worst-case bit stuffing 1775 bits/cycle -> 563.4 cycles/s" in out
    assert "without stuff bits 1465 bits/cycle -> 682.6 cycles/s" in out
    assert "SYNC 100 Hz, " in out and "service CPU " in out and "latency hand-over" in out
    assert "python-can Notifier + counting listener: " in out
    assert "highest SYNC rate with no missed cycle: " in out
    assert "goals at the bus limit (682 Hz): not measured (not in --rates)" in out
    assert "result: correct" in out
    assert doc["command"] == "accelgw bench gateway" and doc["machine"]["cores"] >= 1
    assert len(doc["machine"]["load_average_before"]) == 3
    assert doc["bus_limit"]["bits_worst"] == 1775 and doc["wrong"] == []
    (rate,) = doc["rates"]
    assert set(rate) == _FIELDS and rate["rate_hz"] == 100.0
    assert rate["cycles"] > 0 and rate["processed"] > 0 and rate["latency_samples"] > 0
    assert rate["published_frames"] >= 5 * rate["processed"] - 5
    assert rate["baseline_frames"] > 0
    for name in ("cpu_us_per_cycle", "latency_p50_ms", "latency_p99_ms", "rig_cpu_share"):
        assert isinstance(rate[name], float) and math.isfinite(rate[name]), name
    assert rate["missed"] == rate["overruns"] + rate["incomplete"] + rate["dropped"]
    assert doc["verdict"]["measured_at_goal_rate"] is False


def test_a_short_run_in_one_process_on_the_virtual_bus(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_file = tmp_path / "gateway.json"
    argv = ["bench", "gateway", "--interface", "virtual", "--rates", "100", "--seconds", "1"]
    assert cli.main([*argv, "--json", str(out_file)]) == 0
    out = capsys.readouterr().out
    doc = json.loads(out_file.read_text())
    _check_report(out, doc)
    assert "rig threads " in out and "whole process " in out and doc["interface"] == "virtual"
    (rate,) = doc["rates"]
    # the service's threads, the rig's and the baseline's are parts of the process's CPU
    assert rate["cpu_share"] < rate["process_cpu_share"]


@pytest.mark.slow
def test_a_short_run_at_one_rate_reports_every_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_file = tmp_path / "gateway.json"
    argv = ["bench", "gateway", "--quick", "--rates", "100", "--seconds", "1.5"]
    assert cli.main([*argv, "--json", str(out_file)]) == 0
    out = capsys.readouterr().out
    doc = json.loads(out_file.read_text())
    _check_report(out, doc)
    assert "rig process " in out and doc["interface"] == "udp_multicast"


class _Bus:
    def __init__(self) -> None:
        self.sent: list[int] = []

    def send(self, msg: Any, timeout: float | None = None) -> None:
        self.sent.append(msg.arbitration_id)


def test_a_sample_whose_frames_were_not_sent_gets_no_latency_from_the_previous_send() -> None:
    """A sample the publisher could not encode sends nothing: pairing it with the last
    sample's send stamp would report a wrong (even negative) latency."""
    probe = bench._LatencyProbe()
    probe.stamp = bench._SendStamp(_Bus(), frame_id=0x692)
    probe.recording = True
    sample = types.SimpleNamespace(seq=1, t=10.0)
    probe.handed[1] = 10.001
    probe.stamp.send(types.SimpleNamespace(arbitration_id=0x692))
    probe.on_estimate(sample, None)
    assert len(probe.handover_ms) == 1 and probe.handover_ms[0] >= 0.0
    probe.handed[2] = time.monotonic()
    probe.on_estimate(types.SimpleNamespace(seq=2, t=10.005), None)  # nothing was sent
    assert len(probe.handover_ms) == 1 and len(probe.sync_ms) == 1
    assert probe.unstamped == 0
    # a sample of the window handed over before the probe was attached: counted apart
    probe.stamp.send(types.SimpleNamespace(arbitration_id=0x692))
    probe.on_estimate(types.SimpleNamespace(seq=3, t=10.010), None)
    assert probe.unstamped == 1 and len(probe.handover_ms) == 1
