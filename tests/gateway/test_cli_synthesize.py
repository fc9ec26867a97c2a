"""``accelgw synthesize``: the report, its JSON form and the one-line errors."""

from __future__ import annotations

import json

import pytest

from fdir.geometry import SensorArray
from fdir.synthesis import layout_figures
from gateway.cli import main


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["synthesize", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_text_report_for_eight_sensors(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run(capsys, "8", "--no-optimise", "--top", "3")
    assert code == 0 and err == ""
    assert "enumerated: 441 allocations" in out and "98 classes" in out
    assert "admissible: 43 of 98 classes" in out
    assert "best first (top 3 of 43)" in out
    assert "seed-8: x x' y y' z z' S S'): admissible, rank" in out
    assert "Optimised layout" not in out


@pytest.mark.slow
def test_json_report_keeps_the_documents_choice(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run(capsys, "9", "--json", "--no-optimise")
    assert code == 0 and err == ""
    obj = json.loads(out)
    assert obj["n"] == 9 and obj["optimised"] is None
    counts = obj["counts"]
    assert counts["admissible"] == len(obj["admissible"])  # JSON lists every survivor
    assert counts["allocations"] >= counts["classes"] >= counts["passed_a_and_b"]
    doc = obj["document_choice"]
    assert doc["preset"] == "seed-9" and doc["admissible"] is True
    row = next(r for r in obj["admissible"] if r["preset"] == "seed-9")
    assert row["rank"] == doc["rank"]
    assert row["allocation"] == "2x 2y 2z S1 S2 S3"
    assert row["isolable_faults"] == 1 and row["scale_factor_isolable_faults"] == 4
    assert [r["rank"] for r in obj["admissible"]] == list(range(1, counts["admissible"] + 1))


@pytest.mark.slow
def test_json_optimised_layout_reproduces_preset(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _err = _run(capsys, "6", "--json")
    assert code == 0
    opt = json.loads(out)["optimised"]
    assert opt["preset"] == "opt-6" and len(opt["free_axes"]) == 6
    assert opt["mode"] == opt["default_mode"] == "free"
    assert opt["recorded"]["reproduced"] is True and opt["recorded"]["default_settings"] is True
    assert opt["recorded"]["preset"] == "opt-6"
    recorded = layout_figures(SensorArray.preset("opt-6").H)
    assert opt["figures"]["min_isolation_angle_deg"] == pytest.approx(
        recorded.min_isolation_angle_deg, abs=0.05
    )
    assert opt["analysis"]["isolable_faults"] == 1


def test_primaries_mode_reproduces_seed_5(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run(capsys, "5", "--mode", "primaries")
    assert code == 0 and err == ""
    assert (
        "Optimised layout seed-5 (its S4, S5 are A1, A2), mode primaries "
        "(the recorded opt-5 uses mode free): x, y, z kept + 2 free axis(es)"
    ) in out
    assert "precision index 2.0800 (bound 2.0000, 9/n 1.8000)" in out
    assert "recorded preset seed-5: angle 35.264 deg" in out and ": reproduced (" in out
    assert "A3 " not in out


def test_other_mode_is_a_comparison_not_a_check(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _err = _run(capsys, "4", "--mode", "primaries", "--json")
    assert code == 0
    opt = json.loads(out)["optimised"]
    assert opt["mode"] == "primaries" and opt["default_mode"] == "free"
    assert opt["preset"] is None and len(opt["free_axes"]) == 1
    rec = opt["recorded"]
    assert rec["preset"] == "opt-4" and rec["mode"] == "free" and rec["default_settings"] is False
    # x, y, z kept: 2.5 whatever the fourth axis; the free tetrahedron reaches 9/4
    assert opt["figures"]["precision_index"] == pytest.approx(2.5, abs=1e-6)
    assert rec["figures"]["precision_index"] == pytest.approx(2.25, abs=1e-5)
    assert opt["figures"]["precision_bound"] == 2.5 and rec["figures"]["precision_bound"] == 2.25


@pytest.mark.slow
def test_text_report_names_the_mode(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _err = _run(capsys, "6", "--mode", "free", "--top", "1")
    assert code == 0
    assert (
        "Optimised layout opt-6, mode free (the mode of the recorded opt-6): all 6 axes free, "
        "A1 on +x and A2 in the xy plane"
    ) in out
    assert "  A6 " in out and "recorded preset opt-6:" in out and ": reproduced (" in out


@pytest.mark.slow
def test_require_isolable_filters(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _err = _run(capsys, "9", "--require-isolable", "2", "--json", "--no-optimise")
    assert code == 0
    obj = json.loads(out)
    assert obj["admissible"] and all(r["isolable_faults"] >= 2 for r in obj["admissible"])
    assert obj["document_choice"]["admissible"] is False
    assert "(c) fails" in obj["document_choice"]["reason"]


def test_free_axes_bring_in_seed_5(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _err = _run(capsys, "5", "--free-axes", "--no-optimise")
    assert code == 0
    assert "catalogue x, y, z, S1, S2, S3, S, S4, S5" in out
    assert "(seed-5: x y z S4 S5): not admissible: (a) fails" in out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["3"], "N: 3 is out of range (expected 4 <= N <= 10)"),
        (["11"], "N: 11 is out of range (expected 4 <= N <= 10)"),
        (["nine"], "N: 'nine' is not an integer (expected 4 <= N <= 10)"),
        (["7.5"], "N: '7.5' is not an integer"),
        (["9", "--require-isolable", "-1"], "--require-isolable: -1, must be >= 0"),
        (["9", "--require-isolable", "x"], "--require-isolable: 'x' is not an integer"),
        (["9", "--require-isolable", "4"], "--require-isolable: 4 additive faults need"),
        (["6", "--require-isolable", "2"], "at most 1 for n = 6"),
        (["6", "--no-optimise", "--starts", "4"], "--starts: '4' has no effect with --no-optimise"),
        (["6", "--no-optimise", "--seed", "1"], "--seed: '1' has no effect with --no-optimise"),
        (
            ["6", "--no-optimise", "--mode", "free"],
            "--mode: 'free' has no effect with --no-optimise",
        ),
        (["6", "--mode", "skew"], "--mode: 'skew' is not one of free, primaries"),
        (["6", "--starts", "0"], "--starts: 0 is out of range"),
        (["6", "--top", "-2"], "--top: -2 is out of range (expected >= 0)"),
    ],
)
def test_bad_input_is_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    code, out, err = _run(capsys, *argv)
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("accelgw synthesize: error: ")
    assert needle in err
    assert "Traceback" not in err
