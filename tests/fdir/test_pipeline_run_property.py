"""`run()` equals `step()` sample for sample, events included (issue 10.5), over random flights
with faults, with and without the self-calibration (whose recalibrations hand the flight back
to the vectorised path)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fdir import Pipeline, Scenario, SensorArray
from fdir.estimate import MODE_NAMES, STATUS_NAMES, Event
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.scenario import Fault
from fdir.selfcal import SelfCalibration
from tests.fdir.helpers import RATE, SIGMA

SECONDS = 36.0


def _profile() -> FlightProfile:
    segs = [Segment("burn", 5.0, SECONDS - 9.0, (1.0, 0.0, 0.0), 2 * GRAVITY, lateral=0.05)]
    for k in range(int((SECONDS - 9.0) // 5.0)):
        sgn = 1.0 if k % 2 == 0 else -1.0
        segs.append(Segment("translation", 5.0 + 5.0 * k, 4.0, (0.0, sgn, 0.0), 1.5, ramp=0.2))
        segs.append(Segment("translation", 7.5 + 5.0 * k, 4.0, (0.0, 0.0, sgn), 1.5, ramp=0.2))
    return FlightProfile(segs, SECONDS)


PROFILE = _profile()


def _fault(kind: str, sensor: int, start: float, size: float) -> Fault:
    if kind == "scale_step":
        return Fault.scale_step(sensor, start, size * 1e-2)
    if kind == "bias_step":
        return Fault.bias_step(sensor, start, size * 0.2)
    if kind == "stuck":
        return Fault.stuck(sensor, start)
    if kind == "dead":
        return Fault.dead(sensor, start, "nan" if size > 0.5 else "absent", end=start + size)
    return Fault.spikes(sensor, start, start + 3.0, 0.2 + size, 2.0)


KINDS = ("scale_step", "bias_step", "stuck", "dead", "spikes")


def _key(e: Event) -> tuple[object, ...]:
    return (e.kind, e.sensor, e.t, e.fault, e.detail, e.old, e.new)


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@pytest.mark.slow
@settings(max_examples=6, deadline=None, derandomize=True)
@example(layout="seed-9", seed=22, faults=[("scale_step", 6, 20.0, 0.5)], recovery=True)
@given(
    layout=st.sampled_from(["seed-7", "seed-9"]),
    seed=st.integers(0, 10_000),
    faults=st.lists(
        st.tuples(
            st.sampled_from(KINDS),
            st.integers(0, 6),
            st.floats(6.0, 30.0),
            st.floats(0.05, 1.0),
        ),
        min_size=1,
        max_size=2,
        unique_by=lambda f: f[1],
    ),
    recovery=st.booleans(),
)
def test_run_equals_step_sample_for_sample(
    layout: str, seed: int, faults: list[tuple[str, int, float, float]], recovery: bool
) -> None:
    array = SensorArray.preset(layout)
    sc = Scenario(array, seed=seed, profile=PROFILE, faults=[_fault(*f) for f in faults])

    def pipeline() -> Pipeline:
        rc = SelfCalibration() if recovery else None
        return Pipeline(array, sc.scale_factors, SIGMA, RATE, recovery=rc, block_size=512)

    one = pipeline()
    steps = [one.step(float(sc.t[k]), sc.raw[k], sc.present[k]) for k in range(len(sc))]
    res = pipeline().run(sc.t, sc.raw, sc.present)
    by_step = [_key(e) for est in steps for e in est.events]
    by_run = [_key(e) for e in res.events]
    assert len(by_step) == len(by_run) and all(
        all(_same(x, y) if isinstance(x, float) else x == y for x, y in zip(a, b, strict=True))
        for a, b in zip(by_step, by_run, strict=True)
    ), (by_step, by_run)
    np.testing.assert_array_equal(
        res.status, [[STATUS_NAMES.index(s) for s in est.status] for est in steps]
    )
    np.testing.assert_array_equal(res.mode, [MODE_NAMES.index(est.mode) for est in steps])
    np.testing.assert_array_equal(res.valid, [est.valid for est in steps])
    np.testing.assert_array_equal(res.used, [est.used for est in steps])
    force = np.array([est.specific_force for est in steps])
    np.testing.assert_allclose(res.specific_force, force, rtol=0, atol=1e-9, equal_nan=True)
