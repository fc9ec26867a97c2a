"""The document's method spends its false-alarm budget in thrust as in a coast (issue 10.6).

The relations' tolerances were set for white noise alone; under a burn the healthy sensors'
scale-factor errors (the documented 50 ppm spread) shift every relation by a constant, and
fault-free flights raised alarms at several times the budget (structural-9's duplicate
relations most: two sensors on one axis 50 ppm apart in a 3 g burn differ by one noise sigma
of their relation). The tolerances now carry the healthy-error allowance
(`fdir.methods.relations.Relations.tolerances`).
"""

from __future__ import annotations

import numpy as np
import pytest

from fdir import Pipeline, Scenario, SensorArray
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.methods.relations import Relations
from tests.fdir.helpers import RATE, SIGMA

#: Alarms per hour the tests' thresholds are set for: high, so that alarms can be counted.
BUDGET = 36.0

BURN = FlightProfile(
    [Segment("burn", 0.0, 61.0, (1.0, 0.0, 0.0), 3.0 * GRAVITY, lateral=0.02)], 60.0
)


def _alarms_in_burns(layout: str, flights: int) -> tuple[int, float]:
    """(unisolated or isolated alarm episodes, flight hours) in fault-free 3 g burns."""
    array = SensorArray.preset(layout)
    alarms = 0
    for seed in range(flights):
        sc = Scenario(array, seed=2000 + seed, profile=BURN)
        pipe = Pipeline(
            array, sc.scale_factors, SIGMA, RATE, "relations", false_alarm_budget=BUDGET
        )
        res = pipe.run(sc.t, sc.raw, sc.present)
        alarms += len(res.events_of("detected")) + len(res.events_of("isolated"))
    return alarms, flights * 60.0 / 3600.0


@pytest.mark.slow
def test_fault_free_3g_burns_spend_at_most_the_budget() -> None:
    # 30 one-minute burns on structural-9 (0.5 h, 30 draws of the healthy errors): 18 alarms
    # expected at the budget; before the allowance they raised far more (see the module)
    alarms, hours = _alarms_in_burns("structural-9", flights=30)
    assert alarms / hours <= 1.5 * BUDGET


def test_tolerances_widen_with_the_axis_readings_only() -> None:
    pipe = Pipeline(SensorArray.preset("structural-9"), method="relations")
    method = pipe.method
    assert isinstance(method, Relations)
    test = method.test_for(pipe.geometry.full_mask)
    assert test is not None
    # in a coast the tolerances are the white-noise ones
    np.testing.assert_array_equal(method.tolerances(test, np.zeros(9)), test.eps)
    # under a 3 g burn along x the relations of the x sensors widen by e0 |c| u, the others not
    u = pipe.array.H @ np.array([3.0 * GRAVITY, 0.0, 0.0])
    wider = method.tolerances(test, u) - test.eps
    e0 = pipe.thresholds.healthy_scale_error
    expected = e0 * np.sqrt((test.C * test.C) @ (u * u))
    np.testing.assert_allclose(wider, expected, rtol=1e-12, atol=1e-15)
    on_x = np.abs(test.C[:, :3]).sum(axis=1) > 0.0
    assert np.all(wider[on_x] > 0.0) and np.all(wider[~on_x] < 1e-12)
