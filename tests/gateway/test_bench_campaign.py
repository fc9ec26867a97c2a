"""``accelgw bench fdir``: determinism, parallel = serial, the acceptance points in small form.

Every campaign here is tiny (one small layout, two methods, short flights, fixed seeds); the
full campaign is a command (docs/evaluation.md), never a test.
"""

from __future__ import annotations

import argparse
import io
import json
from dataclasses import replace
from pathlib import Path

import pytest

from evaluation.runner import TrialRunner
from evaluation.statistics import summarise
from evaluation.trials import CampaignConfig
from gateway import cli
from gateway.bench import TARGETS, campaign, report

TINY = [
    "--layouts", "seed-6",
    "--methods", "glt", "px4",
    "--faults", "none", "bias",
    "--sizes", "10",
    "--trials", "2",
    "--fa-flights", "1",
    "--fa-flight-s", "30",
    "--limit-sizes", "8",
    "--limit-spikes", "300",
    "--accept-trials", "2",
    "--no-progress",
]  # fmt: skip


def _args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="accelgw bench fdir")
    campaign.add_arguments(parser)
    return parser.parse_args(argv)


def _run(argv: list[str]) -> int:
    return campaign.run(_args(argv), stdout=io.StringIO())


def test_registered_as_a_bench_target() -> None:
    assert TARGETS["fdir"] == "gateway.bench.campaign"


@pytest.mark.slow
def test_same_seed_same_bytes_and_parallel_equals_serial(tmp_path: Path) -> None:
    serial = tmp_path / "serial.json"
    parallel = tmp_path / "parallel.json"
    other = tmp_path / "other.json"
    assert _run([*TINY, "--no-timing", "--jobs", "1", "--json", str(serial)]) == 0
    # the parallel run also measures the wall-clock cost and writes the report
    report = tmp_path / "report"
    argv = [*TINY, "--jobs", "2", "--json", str(parallel), "--report", str(report)]
    assert _run(argv) == 0
    assert _run([*TINY, "--no-timing", "--jobs", "1", "--seed", "2", "--json", str(other)]) == 0
    a = json.loads(serial.read_text())
    b = json.loads(parallel.read_text())
    assert "timing" not in a and "timing" in b
    b.pop("timing")
    assert campaign.dumps(b) == serial.read_text()  # byte for byte without the wall clock
    assert other.read_text() != serial.read_text()
    # every experiment produced results, and the trials carry every metric
    assert a["limit"] and a["false_alarms"] and a["cells"] and a["trials"]
    assert {"detection_delay_s", "sf_rms", "recal_ppm", "false_alarms"} <= set(a["trials"][0])
    assert a["config"]["seed"] == 1 and a["config"]["methods"] == ["glt", "px4"]
    text = (report / "report.md").read_text()
    assert "## The statistical limit" in text and "| seed-6 |" in text
    for name in ("limit.png", "false_alarms.png", "isolation_bias.png", "cost.png"):
        assert (report / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_glt_per_sample_detection_matches_theory() -> None:
    # Statistically honest small check: 2000 single-sample biases per size, tolerance 4
    # binomial standard errors (and never more than the acceptance's 3 points).
    runner = TrialRunner(replace(CampaignConfig(), limit_spikes=2000))
    for size in (6.0, 8.5):
        r = runner.limit_cell("seed-9", size, seed=5)
        assert r.spikes == 2000
        assert 0.05 < r.theory < 0.95  # a size on the steep part of the curve
        assert abs(r.diff) <= min(r.halfwidth, 0.03)


@pytest.mark.slow
def test_false_alarms_within_the_budget_on_white_noise() -> None:
    # 60 alarms/h spent by the per-sample test; 30 minutes of flight; the declared alarms
    # (at most one per exceedance) must stay below 1.5 x budget (expected <= 30, limit 45).
    cfg = replace(CampaignConfig(), fa_budget=60.0, fa_flight_s=180.0)
    runner = TrialRunner(cfg)
    results = []
    for k in range(10):
        results += runner.fa_trial("seed-9", k, seed=3, methods=["combined"], ideal=True)
    (cell,) = summarise(results)
    assert cell.flight_hours == pytest.approx(0.5)
    assert cell.false_alarms_per_hour <= 1.5 * cfg.fa_budget
    assert cell.false_alarms > 0  # the budget is really spent, not wasted


@pytest.mark.slow
def test_scale_faults_on_seed9_isolated_and_default_not_worse_than_peers() -> None:
    runner = TrialRunner(CampaignConfig())
    methods = ["combined", "px4", "ardupilot"]
    correct = {m: 0 for m in methods}
    for trial in range(9):  # one flight per sensor
        for r in runner.fault_trials("seed-9", "scale", 2.0, trial, seed=11, methods=methods):
            correct[r.method] += r.outcome == "correct"
            if r.method == "combined":
                assert r.outcome == "correct", (trial, r)
                assert r.isolation_delay_s is not None and r.isolation_delay_s < 60.0
    assert correct["combined"] >= correct["px4"]
    assert correct["combined"] >= correct["ardupilot"]


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["--layouts", "seed-99"], "layouts"),
        (["--faults", "melt"], "faults"),
        (["--methods", "oracle"], "methods"),
        (["--trials", "0"], "trials"),
        (["--sizes", "-1"], "sizes"),
        (["--jobs", "999"], "jobs"),
        (["--budget", "0"], "budget"),
        (["--limit-sizes", "-3"], "limit-sizes"),
        (["--layouts", "seed-9", "seed-9"], "layouts"),
    ],
)
def test_bad_arguments_give_one_line(
    argv: list[str], field: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["bench", "fdir", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err and err.startswith("accelgw bench: error:")


def test_progress_lines_when_not_a_terminal() -> None:
    stream = io.StringIO()
    bar = campaign.Progress(20, stream)
    for _ in range(20):
        bar.advance()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 11  # 0 %, 10 %, ..., 100 %
    assert lines[-1].startswith("bench fdir [") and "20/20" in lines[-1]


def test_report_says_what_wrong_blames_cost() -> None:
    row = {
        "experiment": "faults",
        "layout": "seed-6",
        "method": "combined",
        "flights": 40,
        "flights_with_healthy_blamed": 2,
        "healthy_recalibrations": 1,
        "healthy_recal_abs_ppm_median": 115.0,
        "healthy_recal_abs_ppm_max": 115.0,
        "healthy_out_at_end": 1,
        "healthy_blamed_hours": 0.25,
    }
    clean = dict(row, layout="seed-9", flights_with_healthy_blamed=0, healthy_recalibrations=0)
    text = report._wrong_blame_section({"wrong_blame_costs": [row, clean]})
    table = [line for line in text if line.startswith("| faults")]
    assert table == ["| faults | seed-6 | combined | 40 | 2 | 1 | 115 | 115 | 1 | 0.25 |"]
    none = report._wrong_blame_section({"wrong_blame_costs": [clean]})
    assert none[-2] == "No healthy sensor was blamed in any flight."
    assert report._wrong_blame_section({}) == []
