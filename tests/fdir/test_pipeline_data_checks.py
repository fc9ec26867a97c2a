"""Data checks name the type of a fault the statistical test confirmed first.

A stuck or dead sensor whose value jumps far from the truth is confirmed FAILED by the parity
test within a few samples, long before ``stuck_after`` repeats or ``dead_after`` rejected
values have been counted. The checks must still name the fault, so that it is EXCLUDED (and
never offered to self-calibration), in `step` and in `run` alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from fdir import Pipeline, Scenario, SensorArray
from fdir.flight_profile import GRAVITY, FlightProfile
from fdir.scenario import Fault


def _steady_burn(fault: Fault) -> Scenario:
    array = SensorArray.preset("seed-9")
    # a steady burn: the scale and bias fits cannot tell a frozen output's type apart
    profile = FlightProfile.constant(12.0, 2.0 * GRAVITY)
    return Scenario(array, seed=5, profile=profile, faults=[fault])


@pytest.mark.parametrize(
    ("fault", "kind"),
    [
        (Fault.stuck("z'", 2.0, value=0.5), "stuck"),
        (Fault.dead("y", 2.0, mode="nan"), "dead"),
    ],
)
@pytest.mark.parametrize("batch", [False, True])
def test_confirmed_gross_fault_is_named_and_excluded(fault: Fault, kind: str, batch: bool) -> None:
    flight = _steady_burn(fault)
    array = flight.array
    pipe = Pipeline(array, noise_sigma=2e-3, rate_hz=200.0)
    j = array.index(str(fault.sensor)) if isinstance(fault.sensor, str) else int(fault.sensor)
    if batch:
        events = pipe.run(flight.t, flight.raw, flight.present).events
    else:
        events = [
            ev
            for k in range(len(flight))
            for ev in pipe.step(flight.t[k], flight.raw[k], flight.present[k]).events
        ]
    mine = [(ev.kind, ev.fault) for ev in events if ev.sensor == j]
    assert ("excluded", "") in [(k, "") for k, _ in mine]
    assert any(k in ("confirmed", "classified") and f == kind for k, f in mine), mine
    assert pipe.status[j] == "EXCLUDED"
    assert pipe.fault_types[j] == kind
    # nobody else was blamed
    assert {ev.sensor for ev in events if ev.kind == "confirmed"} == {j}


def test_step_and_run_agree_on_the_classification() -> None:
    flight = _steady_burn(Fault.stuck("S2", 3.0, value=-1.0))
    array = SensorArray.preset("seed-9")
    by_step = Pipeline(array)
    stepped = [
        (ev.kind, ev.sensor, round(ev.t, 6), ev.fault)
        for k in range(len(flight))
        for ev in by_step.step(flight.t[k], flight.raw[k], flight.present[k]).events
    ]
    ran = [
        (ev.kind, ev.sensor, round(ev.t, 6), ev.fault)
        for ev in Pipeline(array).run(flight.t, flight.raw, flight.present).events
    ]
    assert stepped == ran
    # named "stuck" within a second: by the data check itself, or by reclassifying the sensor
    # the parity test confirmed first
    named = [
        (s, f)
        for k, s, t, f in stepped
        if k in ("confirmed", "classified") and f == "stuck" and 3.0 <= t < 4.0
    ]
    assert named == [(7, "stuck")]  # S2 is sensor 7 of seed-9
    assert np.all(np.asarray(by_step.status) != "SUSPECT")
