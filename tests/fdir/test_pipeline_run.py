"""Pipeline.run against Pipeline.step, the Estimate/RunResult columns, and the recovery seam."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest

from fdir import Estimate, Pipeline, RunResult, Scenario, SensorArray
from fdir.estimate import MODE_NAMES, STATUS_NAMES
from fdir.flight_profile import FlightProfile, Segment
from fdir.recovery import Recovery, RecoveryAction, StepRecord
from fdir.scenario import Fault

ARRAY = SensorArray.preset("seed-9")

PROFILE = FlightProfile(
    [
        Segment("burn", 1.0, 8.0, (1.0, 0.0, 0.0), 15.0, lateral=0.03),
        Segment("translation", 10.0, 3.0, (0.0, 1.0, 0.0), 1.0),
        Segment("attitude", 13.0, 4.0, (0.3, 0.2, 1.0), math.radians(4.0)),
        Segment("burn", 18.0, 6.0, (1.0, 0.0, 0.0), 25.0, lateral=0.02),
    ],
    26.0,
)


def by_step(pipe: Pipeline, sc: Scenario) -> list[Estimate]:
    return [pipe.step(sc.t[k], sc.raw[k], sc.present[k]) for k in range(len(sc))]


def event_key(events: Sequence[object]) -> list[tuple[object, ...]]:
    return [(e.kind, e.sensor, e.t, e.fault, e.detail) for e in events]  # type: ignore[attr-defined]


@pytest.mark.slow
@pytest.mark.parametrize("method", ["combined", "glt", "sequential", "relations"])
def test_run_gives_the_same_results_as_step(method: str) -> None:
    faults = [
        Fault.scale_step(0, 3.0, 5e-3),
        Fault.bias_step(7, 11.0, 0.05),
        Fault.spikes(4, 5.0, 20.0, 0.3, 0.5),
        Fault.dead(2, 14.0, "nan", end=14.05),
        Fault.dead(5, 19.0, "absent"),
        Fault.stuck(3, 21.0),
    ]
    sc = Scenario(ARRAY, seed=21, profile=PROFILE, faults=faults)
    steps = by_step(Pipeline(ARRAY, method=method, block_size=64), sc)
    res = Pipeline(ARRAY, method=method, block_size=64).run(sc.t, sc.raw, sc.present)
    assert isinstance(res, RunResult) and len(res) == len(sc)
    assert event_key(res.events) == event_key([e for est in steps for e in est.events])
    status = np.array([[STATUS_NAMES.index(s) for s in est.status] for est in steps])
    np.testing.assert_array_equal(res.status, status)
    np.testing.assert_array_equal(res.mode, [MODE_NAMES.index(est.mode) for est in steps])
    np.testing.assert_array_equal(res.valid, [est.valid for est in steps])
    np.testing.assert_array_equal(res.used, np.array([est.used for est in steps]))
    force = np.array([est.specific_force for est in steps])
    np.testing.assert_allclose(res.specific_force, force, rtol=0, atol=1e-9, equal_nan=True)
    recon = np.array([est.reconstructed for est in steps])
    np.testing.assert_allclose(res.reconstructed, recon, rtol=1e-12, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(
        res.statistic, [est.statistic for est in steps], rtol=1e-6, atol=1e-6, equal_nan=True
    )
    np.testing.assert_allclose(
        res.evidence, np.array([est.evidence for est in steps]), rtol=1e-5, atol=1e-5
    )
    np.testing.assert_array_equal(res.bases, [est.bases for est in steps])
    np.testing.assert_array_equal(res.fault_tolerance, [est.fault_tolerance for est in steps])
    # something happened in this flight
    assert {e.kind for e in res.events} >= {"isolated", "confirmed", "excluded", "offline"}


@pytest.mark.slow
def test_run_result_estimate_matches_step_estimate() -> None:
    sc = Scenario(ARRAY, seed=22, profile=PROFILE, faults=[Fault.bias_step(1, 4.0, 0.1)])
    steps = by_step(Pipeline(ARRAY), sc)
    res = Pipeline(ARRAY).run(sc.t, sc.raw, sc.present)
    k = sc.index_at(4.0)
    a, b = res.estimate(k), steps[k]
    assert a.status == b.status and a.mode == b.mode and a.valid == b.valid
    assert event_key(a.events) == event_key(b.events)
    np.testing.assert_allclose(a.specific_force, b.specific_force, atol=1e-9)
    assert res.first("confirmed", 1) is not None
    assert res.status_is("EXCLUDED")[-1, 1]
    assert res.mode_is("DEGRADED")[-1]


def test_estimate_fields_of_a_nominal_sample() -> None:
    pipe = Pipeline(ARRAY)
    a = np.array([1.0, 2.0, -3.0])
    est = pipe.step(0.0, ARRAY.H @ a)
    np.testing.assert_allclose(est.specific_force, a, atol=1e-12)
    assert est.valid and est.mode == "NOMINAL" and est.status == ("OK",) * 9
    assert est.events == () and est.flags == ()
    assert est.used.all() and not est.rejected.any()
    np.testing.assert_allclose(est.reconstructed, ARRAY.H @ a)
    assert est.bases == 51  # from fdir.parity.count_bases, checked in test_reconstruction
    assert est.fault_tolerance == 1 and est.detectable == 3
    assert est.statistic >= 0.0 and est.threshold > 30.0


def test_scale_factors_are_used_and_reported() -> None:
    kh = np.linspace(0.9, 1.3, 9)
    pipe = Pipeline(ARRAY, kh)
    a = np.array([0.5, -2.0, 9.0])
    est = pipe.step(0.0, kh * (ARRAY.H @ a))
    np.testing.assert_allclose(est.specific_force, a, atol=1e-12)
    np.testing.assert_array_equal(pipe.scale_factors, kh)
    pipe.scale_factors[0] = 5.0  # a copy: the pipeline's belief is not changed
    assert pipe.scale_factors[0] == kh[0]


class TrueScale(Recovery):
    """Recalibrates a FAILED scale-factor sensor from healthy data by least squares (eq. 6)."""

    def __init__(self, need: int = 400) -> None:
        self.need = need
        self.sums: dict[int, list[float]] = {}
        self.seen_types: set[str] = set()

    def attach(self, pipeline: Pipeline) -> None:
        self.pipeline = pipeline

    def wants_samples(self) -> bool:
        return any(s in ("FAILED", "CALIBRATING") for s in self.pipeline.status)

    def observe(self, record: StepRecord) -> list[RecoveryAction]:
        actions: list[RecoveryAction] = []
        for j, code in enumerate(record.status):
            name = STATUS_NAMES[int(code)]
            if name not in ("FAILED", "CALIBRATING"):
                continue
            self.seen_types.add(record.fault_types[j])
            if record.fault_types[j] != "scale":
                continue
            if name == "FAILED":
                actions.append(RecoveryAction("calibrating", j))
                self.sums[j] = [0.0, 0.0, 0]  # type: ignore[list-item]
                continue
            u = float(record.H[j] @ record.a_hat)
            s = self.sums[j]
            s[0] += record.raw[j] * u
            s[1] += u * u
            s[2] += 1
            if s[2] >= self.need:
                k = s[0] / s[1]  # K_j = sum f u / sum u^2
                actions.append(RecoveryAction("recalibrated", j, k, 0.99, "test"))
        return actions


def test_recovery_seam_recalibrates_a_scale_fault_and_restores_redundancy() -> None:
    profile = FlightProfile(
        [
            Segment("burn", 0.0, 4.0, (1.0, 0.0, 0.0), 10.0, ramp=0.5),
            Segment("burn", 5.0, 8.0, (1.0, 0.0, 0.0), 20.0, ramp=2.0),
        ],
        14.0,
    )
    sc = Scenario(ARRAY, seed=5, profile=profile, faults=[Fault.scale_step(1, 2.0, 1e-2)])
    rec = TrueScale()
    pipe = Pipeline(ARRAY, recovery=rec)
    res = pipe.run(sc.t, sc.raw, sc.present)
    kinds = [(e.kind, e.sensor) for e in res.events if e.sensor == 1]
    assert kinds[:2] == [("isolated", 1), ("confirmed", 1)]
    assert ("calibrating", 1) in kinds
    ev = res.first("recalibrated", 1)
    assert ev is not None
    assert ev.old == 1.0 and ev.confidence == 0.99
    assert abs(ev.new / 1.01 - 1.0) < 2e-4
    assert pipe.scale_factors[1] == ev.new
    assert pipe.status[1] == "OK"
    assert res.mode_is("NOMINAL")[-1]
    assert "scale" in rec.seen_types
    # after recalibration the sensor is in service again and not blamed
    after = sc.t > ev.t
    assert res.used[after, 1].all()
    assert [e.kind for e in res.events if e.sensor == 1 and e.t > ev.t] == []


def test_recovery_actions_are_checked() -> None:
    pipe = Pipeline(ARRAY)
    with pytest.raises(Exception, match="only FAILED or CALIBRATING"):
        pipe.apply(RecoveryAction("recalibrated", 0, 1.01))
    with pytest.raises(Exception, match="not FAILED"):
        pipe.apply(RecoveryAction("calibrating", 0))
    with pytest.raises(Exception, match="recovery action kind"):
        pipe.apply(RecoveryAction("bogus", 0))
    with pytest.raises(Exception, match="sensor"):
        pipe.apply(RecoveryAction("excluded", 12))
    ev = pipe.apply(RecoveryAction("excluded", 3, detail="operator"))
    assert ev is not None and ev.kind == "excluded" and pipe.status[3] == "EXCLUDED"
    inc = pipe.include(3, 1.0)
    assert inc.kind == "included" and pipe.status[3] == "OK"
    with pytest.raises(Exception, match="scale_factor"):
        pipe.set_scale_factor(0, -1.0)


def test_operator_exclusion_changes_the_estimate_set() -> None:
    pipe = Pipeline(ARRAY)
    pipe.exclude(0, 0.0)
    a = np.array([2.0, 0.0, 1.0])
    raw = ARRAY.H @ a
    raw[0] += 5.0  # would be a gross fault, but the sensor is out of service
    est = pipe.step(0.01, raw)
    assert not est.used[0] and est.valid and est.mode == "DEGRADED"
    np.testing.assert_allclose(est.specific_force, a, atol=1e-12)
    assert est.reconstructed[0] == pytest.approx(2.0)
    assert est.fault_tolerance == 1 and est.bases < 51
