"""Double faults of the campaign that once had a healthy sensor blamed or recalibrated.

Each case is one seeded fault flight of the evaluation campaign (seed 1), rerun through the
default method as the campaign runs it. In the campaign of 2026-12-17 (one of them: of
2026-12-18; six: of 2026-12-25) every one of them blamed a healthy sensor; the right answer
is both faulty sensors, or UNISOLATED.
"""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.runner import TrialRunner
from evaluation.trials import CampaignConfig
from fdir.methods.sequential import Sequential
from fdir.pipeline import Pipeline
from fdir.selfcal import SelfCalibration

SEED = 1


@pytest.fixture(scope="module")
def runner() -> TrialRunner:
    return TrialRunner(CampaignConfig())


# (layout, trial): two scale faults of 2x and 3x the admissible error at once
SCALE_PAIRS_THAT_BLAMED_A_HEALTHY_SENSOR = [
    # the sequential test took a third sensor
    ("structural-9", 2),  # two sensors of one axis: the third one of that axis was named
    ("structural-9", 4),
    ("structural-9", 5),
    ("structural-9", 1),  # 2026-12-18: with an axis barely excited, one pair was not ruled out
    ("opt-4", 2),
    ("opt-6", 1),  # ... and the wrong one was recalibrated by +3127 ppm
    ("seed-5", 2),
    ("seed-6", 3),
    # 2026-12-25: under the burn along x on five sensors (two parity dimensions: any pair of
    # columns spans the parity) the pair looked like one offset of a third sensor, and the
    # GLT named it
    ("opt-5", 0),
    ("opt-5", 1),
    ("opt-5", 2),
    ("opt-5", 3),
    ("opt-5", 5),
    ("seed-5", 1),
]


@pytest.mark.parametrize(("layout", "trial"), SCALE_PAIRS_THAT_BLAMED_A_HEALTHY_SENSOR)
def test_two_scale_faults_never_blame_a_healthy_sensor(
    runner: TrialRunner, layout: str, trial: int
) -> None:
    res = runner.fault_trials(layout, "scale2", 2.0, trial, SEED, ["combined"])[0]
    assert [b for b in res.blamed if b not in res.faulty] == [], res
    assert res.healthy_recalibrations == []
    assert res.healthy_out_at_end == [], res
    assert res.outcome in ("correct", "unisolated")


# (layout, trial): two offsets of 10 and 15 sigma at once in a coast, on layouts that isolate
# one additive fault but not two; their parity lies 2 to 5 degrees from a third sensor's column
BIAS_PAIRS_NEAR_A_THIRD_COLUMN = [("seed-5", 2), ("seed-6", 2), ("opt-5", 1), ("opt-5", 4)]


@pytest.mark.parametrize(("layout", "trial"), BIAS_PAIRS_NEAR_A_THIRD_COLUMN)
def test_two_offsets_near_a_third_column_are_not_blamed_on_it(
    runner: TrialRunner, layout: str, trial: int
) -> None:
    res = runner.fault_trials(layout, "bias2", 10.0, trial, SEED, ["combined"])[0]
    assert [b for b in res.blamed if b not in res.faulty] == [], res
    assert res.outcome == "unisolated"


def test_a_reference_with_a_second_fault_writes_no_scale_factor(runner: TrialRunner) -> None:
    # opt-5, faults on sensors 2 and 3 at the start of the burn along x: the parity of the
    # pair lies along sensor 0's column, the GLT took sensor 0 (a wrong blame until the
    # scale-pair rival, see above), and the reference {1, 2, 3, 4} that eq. 6 then used is
    # consistent all through the burn; it was recalibrated by -1092 ppm. The reference check
    # sees the pair once another axis is excited.
    res = runner.fault_trials("opt-5", "scale2", 2.0, 2, SEED, ["combined"])[0]
    assert res.healthy_recalibrations == []


def _run_both_ways(layout: str) -> tuple[Pipeline, Pipeline]:
    runner = TrialRunner(CampaignConfig())
    sc, _truth = runner.scenario(layout, "scale", 2.0, 0, SEED)
    pipes = []
    for stepwise in (False, True):
        arr = runner.array(layout)
        pipe = Pipeline(arr, arr.scale_factors, 2e-3, 200.0, "sequential")
        pipe.recovery = None
        if stepwise:
            for i in range(sc.t.shape[0]):
                pipe.step(float(sc.t[i]), sc.raw[i], sc.present[i])
        else:
            pipe.run(sc.t, sc.raw, sc.present)
        pipes.append(pipe)
    return pipes[0], pipes[1]


def test_the_window_gram_matrix_is_the_same_by_run_and_by_step() -> None:
    ran, stepped = _run_both_ways("seed-7")
    a, b = ran.method, stepped.method
    assert isinstance(a, Sequential) and isinstance(b, Sequential)
    # its diagonal is the per-sensor sum B, kept separately
    np.testing.assert_allclose(np.diag(a._gram), a.state[1], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a._gram, b._gram, rtol=1e-7, atol=1e-9 * np.abs(a._gram).max())


def test_self_calibration_is_attached_by_the_runner(runner: TrialRunner) -> None:
    # the cases above exercise the project's recovery, as the campaign does
    pipe = runner.pipeline("opt-5", "combined")
    assert isinstance(pipe.recovery, SelfCalibration)
