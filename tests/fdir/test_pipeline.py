"""Acceptance of the FDIR runtime (issue 3) on seeded scenarios.

Truth comes from the scenario generator; least-squares references are computed here with
``numpy.linalg.lstsq``, independently of the pipeline's precomputed matrices.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fdir import Pipeline, Scenario, SensorArray
from fdir.estimate import MODE_NAMES, STATUS_NAMES
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.relations import select_relations, syndrome
from fdir.scenario import Fault
from tests.fdir.helpers import SIGMA


def lstsq_force(h: np.ndarray, m: np.ndarray, rows: list[int]) -> np.ndarray:
    """Least-squares specific force from the given sensors, per sample: (N, 3)."""
    sol, *_ = np.linalg.lstsq(h[rows], m[:, rows].T, rcond=None)
    return np.asarray(sol.T)


def blamed(result, kinds=("isolated", "confirmed")) -> set[int]:
    return {e.sensor for e in result.events if e.kind in kinds and e.sensor >= 0}


def run(array: SensorArray, scenario: Scenario, **options) -> object:
    pipe = Pipeline(array, scenario.scale_factors, SIGMA, scenario.rate_hz, **options)
    return pipe.run(scenario.t, scenario.raw, scenario.present)


# -- fault-free flight ------------------------------------------------------------------------


@pytest.mark.slow
def test_fault_free_hour_on_seed9_declares_nothing_and_matches_least_squares() -> None:
    array = SensorArray.preset("seed-9")
    sc = Scenario(array, seed=9, duration=3600.0)
    assert len(sc) == 720_000
    res = run(array, sc)
    assert res.events == []
    assert res.valid.all()
    assert (res.status == STATUS_NAMES.index("OK")).all()
    assert (res.mode == MODE_NAMES.index("NOMINAL")).all()
    m = sc.raw / sc.scale_factors
    optimum = lstsq_force(array.H, m, list(range(9)))
    rms = np.sqrt(np.mean(np.sum((res.specific_force - sc.specific_force) ** 2, axis=1)))
    rms_opt = np.sqrt(np.mean(np.sum((optimum - sc.specific_force) ** 2, axis=1)))
    assert rms <= 1.10 * rms_opt
    # the profile really is the document's: burns of 0.5-3 g along +x, coasts, lateral pulses
    ax = sc.specific_force[:, 0]
    assert 0.5 * GRAVITY <= ax.max() <= 3.0 * GRAVITY + 1e-9
    assert np.mean(np.abs(ax) < 0.05) > 0.3


# -- one scale-factor step during a burn along the sensor's axis --------------------------------


@pytest.mark.parametrize("sensor", range(9))
def test_scale_step_isolated_confirmed_and_reconstructed_on_seed9(sensor: int) -> None:
    array = SensorArray.preset("seed-9")
    axis = tuple(float(v) for v in array.H[sensor])
    profile = FlightProfile.constant(6.0, GRAVITY, axis, ramp=0.5)
    onset = 3.0
    sc = Scenario(
        array, seed=300 + sensor, profile=profile, faults=[Fault.scale_step(sensor, onset, 5e-3)]
    )
    res = run(array, sc)
    confirmed = res.first("confirmed", sensor)
    assert confirmed is not None and confirmed.t - onset <= 1.0
    assert blamed(res) == {sensor}
    after = np.flatnonzero(sc.t >= confirmed.t)
    assert (res.status[after, sensor] == STATUS_NAMES.index("FAILED")).all()
    assert res.valid.all()
    # reconstructed raw output against the fault-free truth Kh h . a
    healthy = [i for i in range(9) if i != sensor]
    hg = array.H[healthy]
    h = array.H[sensor]
    sigma_rec = SIGMA * float(np.sqrt(h @ np.linalg.inv(hg.T @ hg) @ h))
    truth = sc.ideal_raw()[after, sensor]
    err = res.reconstructed[after, sensor] - truth
    assert np.mean(np.abs(err) <= 3.0 * sigma_rec) >= 0.99
    assert np.sqrt(np.mean(err**2)) <= 1.25 * sigma_rec
    # the specific force stays as good as least squares over the healthy sensors
    m = sc.raw / sc.scale_factors
    ref = lstsq_force(array.H, m[after], healthy)
    f_err = np.linalg.norm(res.specific_force[after] - sc.specific_force[after], axis=1)
    ref_err = np.linalg.norm(ref - sc.specific_force[after], axis=1)
    assert np.sqrt(np.mean(f_err**2)) <= 1.05 * np.sqrt(np.mean(ref_err**2))


# -- two simultaneous faults ----------------------------------------------------------------------

THREE_D = FlightProfile.constant(5.0, 15.0, (1.0, 0.6, 0.4), ramp=0.5)


@pytest.mark.parametrize(
    ("preset", "pair"),
    [
        ("seed-7", (0, 6)),
        ("seed-7", (3, 4)),
        ("seed-8", (0, 1)),
        ("seed-8", (2, 7)),
        ("seed-9", (0, 1)),
        ("seed-9", (4, 7)),
    ],
)
def test_two_scale_faults_of_different_sizes_both_isolated(
    preset: str, pair: tuple[int, int]
) -> None:
    array = SensorArray.preset(preset)
    faults = [Fault.scale_step(pair[0], 2.0, 5e-3), Fault.scale_step(pair[1], 2.0, 1.5e-2)]
    sc = Scenario(array, seed=70 + pair[0], profile=THREE_D, faults=faults)
    res = run(array, sc)
    assert blamed(res) == set(pair)
    for j in pair:
        ev = res.first("confirmed", j)
        assert ev is not None and ev.t - 2.0 < 0.5


@pytest.mark.parametrize("preset", ["opt-7", "opt-8", "opt-9"])
def test_two_bias_faults_on_optimised_layouts_both_isolated(preset: str) -> None:
    array = SensorArray.preset(preset)
    profile = FlightProfile(
        [
            Segment("burn", 0.5, 2.0, (1.0, 0.0, 0.0), 10.0),
            Segment("translation", 2.5, 1.0, (0.0, 1.0, 0.0), 0.3),
        ],
        4.0,
    )
    for pair in itertools.combinations(range(array.n), 2):
        faults = [Fault.bias_step(pair[0], 1.0, 0.05), Fault.bias_step(pair[1], 1.0, -0.08)]
        sc = Scenario(array, seed=sum(pair), profile=profile, faults=faults)
        res = run(array, sc)
        assert blamed(res) == set(pair), (preset, pair)
        assert all(res.first("confirmed", j) is not None for j in pair)


# -- seed-4: scale-factor isolation depends on excitation ----------------------------------------

EXCITED = FlightProfile(
    [
        Segment("burn", 1.0, 20.0, (1.0, 0.0, 0.0), 10.0, lateral=0.03),
        Segment("translation", 22.0, 10.0, (0.0, 1.0, 0.0), 2.0),
        Segment("translation", 34.0, 10.0, (0.0, 0.0, 1.0), 2.0),
        Segment("burn", 46.0, 20.0, (1.0, 0.0, 0.0), 15.0, lateral=0.03),
        Segment("translation", 68.0, 10.0, (0.0, -1.0, 0.0), 2.0),
        Segment("translation", 80.0, 10.0, (0.0, 0.0, -1.0), 2.0),
    ],
    95.0,
)


@pytest.mark.slow
@pytest.mark.parametrize("sensor", range(4))
def test_seed4_scale_fault_isolated_by_sequential_test_when_excited(sensor: int) -> None:
    array = SensorArray.preset("seed-4")
    sc = Scenario(
        array, seed=40 + sensor, profile=EXCITED, faults=[Fault.scale_step(sensor, 10.0, 3e-3)]
    )
    res = run(array, sc)
    assert blamed(res) == {sensor}
    # four sensors cannot tell the sequential test's scale culprit from an offset of any
    # sensor: the type stays "unknown" until the classifier has rejected the offset
    ev = res.first("confirmed", sensor)
    assert ev is not None and ev.fault == "unknown"
    ev = res.first("classified", sensor)
    assert ev is not None and ev.fault == "scale"


@pytest.mark.slow
@pytest.mark.parametrize("sensor", range(4))
def test_seed4_burn_along_one_axis_reports_unisolated_never_a_wrong_culprit(sensor: int) -> None:
    array = SensorArray.preset("seed-4")
    profile = FlightProfile.constant(40.0, 15.0, (1.0, 0.0, 0.0), ramp=0.5)
    sc = Scenario(
        array, seed=50 + sensor, profile=profile, faults=[Fault.scale_step(sensor, 10.0, 3e-3)]
    )
    res = run(array, sc)
    assert blamed(res) == set()
    after = sc.t >= 10.5
    if array.labels[sensor] in ("x", "S"):  # excited by the burn: detected, culprit unknown
        assert res.mode_is("UNISOLATED")[after].all()
        assert not res.valid[after].any()
    else:  # a fault on an unexcited axis leaves no trace
        assert res.events == []


# -- slow drift -------------------------------------------------------------------------------


@pytest.mark.slow
def test_ramp_drift_detected_before_error_exceeds_admissible_by_half() -> None:
    array = SensorArray.preset("seed-9")
    onset, over, reach = 300.0, 600.0, 1e-3
    sc = Scenario(
        array, seed=11, duration=1500.0, faults=[Fault.scale_ramp("x'", onset, reach, over)]
    )
    res = run(array, sc)
    first = res.first("isolated", 1)
    assert first is not None
    assert (first.t - onset) / over * reach <= 1.5 * reach
    assert blamed(res) == {1}
    assert res.first("confirmed", 1) is not None
    assert res.valid.all()


# -- stuck, dead, noisy; LOST ------------------------------------------------------------------

SHORT = FlightProfile(
    [
        Segment("burn", 1.0, 30.0, (1.0, 0.0, 0.0), 12.0, lateral=0.03),
        Segment("translation", 32.0, 5.0, (0.0, 1.0, 0.0), 1.0),
    ],
    40.0,
)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fault", "status", "kind"),
    [
        (Fault.stuck(0, 10.0), "EXCLUDED", "stuck"),
        (Fault.dead(2, 10.0, "absent"), "OFFLINE", ""),
        (Fault.dead(4, 10.0, "nan"), "EXCLUDED", "dead"),
        (Fault.noise_burst(6, 10.0, 30.0, 0.05), "EXCLUDED", "noisy"),
        (Fault.bias_step(8, 10.0, 0.05), "EXCLUDED", "bias"),
        (Fault.sign_flip(3, 10.0), "EXCLUDED", "sign"),
    ],
)
def test_stuck_dead_and_noisy_sensors_are_taken_out(fault: Fault, status: str, kind: str) -> None:
    array = SensorArray.preset("seed-9")
    sc = Scenario(array, seed=12, profile=SHORT, faults=[fault])
    res = run(array, sc)
    j = int(fault.sensor)
    assert res.status[-1, j] == STATUS_NAMES.index(status)
    assert blamed(res, ("isolated", "confirmed", "offline")) == {j}
    assert res.valid.all()
    if kind:
        assert res.first("excluded", j).fault == kind
    # out within a second of the onset
    out = np.flatnonzero(~res.used[:, j])
    assert sc.t[out[0]] - 10.0 < 1.0


def test_healthy_set_that_no_longer_spans_is_lost() -> None:
    array = SensorArray.preset("seed-9")
    # y, y', S1, S2 die one after the other: x, x', z, z', S3 all lie in the XZ plane
    faults = [Fault.dead(j, 10.0 + 5.0 * i, "absent") for i, j in enumerate([2, 3, 6, 7])]
    sc = Scenario(array, seed=13, profile=SHORT, faults=faults)
    res = run(array, sc)
    modes = [(e.detail, e.t) for e in res.events if e.kind == "mode"]
    # the first absent sample of S2 already leaves a set that does not span
    # (single absent samples leave the status alone: y goes OFFLINE after 20 of them)
    assert modes == [("DEGRADED", 10.095), ("LOST", 25.0)]
    k_lost = sc.index_at(25.0)
    # from S1's first absent sample on, S2 is the only sensor left with a component along y:
    # in no parity relation, its offset would pass unchecked, and the estimate, though it
    # still spans, is no longer valid (issue 10.2)
    k_blind = sc.index_at(20.0)
    assert res.valid[:k_blind].all() and res.monitored[:k_blind].all()
    assert not res.valid[k_blind:].any() and not res.monitored[k_blind:].any()
    lost = [(e.t, e.detail) for e in res.events_of("monitoring")]
    assert lost[0][0] == 20.0 and "on S2 would go undetected" in lost[0][1]
    assert lost[1:] == [(25.0, "lost: the sensors in use do not span 3-D")]
    assert res.mode_is("LOST")[k_lost:].all()
    assert np.isnan(res.specific_force[k_lost:]).all()


# -- the document's method: the logical diagnosis table ----------------------------------------

TABLE_PRESETS = ["seed-5", "seed-6", "seed-7", "seed-8", "seed-9"]
QUIET = FlightProfile.constant(1.0, 5.0, (0.6, 0.5, 0.62), ramp=0.0)


@pytest.mark.parametrize("preset", TABLE_PRESETS)
def test_relations_method_isolates_every_single_fault(preset: str) -> None:
    array = SensorArray.preset(preset)
    for j in range(array.n):
        sc = Scenario(array, seed=j, profile=QUIET, faults=[Fault.bias_step(j, 0.2, 0.5)])
        res = run(array, sc, method="relations")
        assert blamed(res) == {j}, (preset, j)
        assert res.first("confirmed", j) is not None


@pytest.mark.slow
@pytest.mark.parametrize("preset", TABLE_PRESETS)
def test_relations_method_double_faults_follow_the_table(preset: str) -> None:
    array = SensorArray.preset(preset)
    full = (1 << array.n) - 1
    test = Pipeline(array, method="relations").method.test_for(full)  # type: ignore[attr-defined]
    table = select_relations(array).diagnosis_table(2)
    outcomes = {"isolated": 0, "other": 0}
    for pair in itertools.combinations(range(array.n), 2):
        b = np.zeros(array.n)
        b[list(pair)] = (0.5, -0.7)
        # the syndrome these faults produce without noise; the table assumes the OR of the
        # columns, which two faults cancelling in one relation can break
        expected = table.decode(np.abs(test.C @ b) * test.inv_eps > 1.0)
        assigned = table.decode(syndrome(table.table, pair))
        faults = [Fault.bias_step(pair[0], 0.2, 0.5), Fault.bias_step(pair[1], 0.2, -0.7)]
        sc = Scenario(array, seed=sum(pair), profile=QUIET, faults=faults)
        res = run(array, sc, method="relations")
        if expected.status == "isolated":
            outcomes["isolated"] += 1
            assert expected.faults == pair
            assert blamed(res) == set(pair), (preset, pair)
        else:
            outcomes["other"] += 1
            assert blamed(res) == set(), (preset, pair)
            assert res.mode_is("UNISOLATED")[sc.t >= 0.25].all()
        if assigned.status != "isolated":
            assert expected.status != "isolated"
    if preset in ("seed-7", "seed-8", "seed-9"):
        assert outcomes["other"] == 0
    if preset == "seed-5":
        assert outcomes["isolated"] == 0
