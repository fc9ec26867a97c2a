"""A double fault the geometry cannot tell from a third sensor's fault is reported unisolated.

Three flights of the evaluation campaign (seed 1, `bias2` at 10 sigma: offsets of 10 and 15
sigma on two sensors at once; the exercise profile's coast, then a 1-3 g burn from 10 s to
30 s), their parameters written out here as the campaign draws them. The pairs' parity lies
19 degrees (structural-9) and 7 degrees (seed-5) from a healthy third sensor's fault
direction. Before, the default method confirmed that third sensor: once on a hypothesis named
on the first samples of the episode and confirmed when 40 samples had passed, although those
40 rejected it; and once the coast had rejected it, in the burn, where the healthy-error
allowance of the window grew as large as the misfit. Now a hypothesis must fit the full window
when its sensor is confirmed, every sample since the episode opened, and the calm samples
alone (`fdir.methods.glt.GLT.confirmable`).

(The campaign's other seed-5 and opt-5 bias pairs lie 2 to 8 degrees from a third sensor's
direction; those under about 5 degrees leave a misfit of a fraction of the noise per sample,
which no window of a few seconds can see: they are not here.)
"""

from __future__ import annotations

import numpy as np
import pytest

from fdir import Pipeline, Scenario, SensorArray
from fdir.flight_profile import FlightProfile, Segment
from fdir.scenario import ErrorModel, Fault
from fdir.selfcal import SelfCalibration
from tests.fdir.helpers import RATE, SIGMA


def _exercise(burn: float, lateral: float, ramp: float, phase: float) -> FlightProfile:
    # the campaign's exercise profile up to the end of its burn (the wrong blames came there)
    return FlightProfile(
        [
            Segment(
                "burn", 10.0, 20.0, (1.0, 0.0, 0.0), burn, lateral=lateral, ramp=ramp, phase=phase
            )
        ],
        32.0,
    )


#: (layout, scenario seed, burn parameters, onset, the pair, the healthy sensor once blamed)
CASES = [
    (
        "structural-9",
        10051648027540576096,
        (14.603578716154432, 0.02447667324297902, 0.4930513410050672, 1.340478040587735),
        3.6300609814072993,
        (7, 8),
        6,
    ),
    (
        "structural-9",
        16991548818360643354,
        (17.249206332006207, 0.028947249465203863, 1.3871637543082944, 1.1515192346739958),
        7.131251800814563,
        (0, 1),
        2,
    ),
    (
        "seed-5",
        6363660583984821886,
        (20.409390190485688, 0.021631902615899416, 0.628484948874398, 0.26170376828521724),
        6.15791599242743,
        (3, 4),
        0,
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize(("layout", "seed", "burn", "onset", "pair", "third"), CASES)
def test_a_pair_near_a_third_sensors_direction_blames_no_healthy_sensor(
    layout: str,
    seed: int,
    burn: tuple[float, float, float, float],
    onset: float,
    pair: tuple[int, int],
    third: int,
) -> None:
    array = SensorArray.preset(layout)
    faults = [
        Fault.bias_step(pair[0], onset, 10.0 * SIGMA),
        Fault.bias_step(pair[1], onset, 15.0 * SIGMA),
    ]
    sc = Scenario(
        array,
        seed=seed,
        rate_hz=RATE,
        profile=_exercise(*burn),
        faults=faults,
        errors=ErrorModel(noise_sigma=SIGMA),
    )
    pipe = Pipeline(array, array.scale_factors, SIGMA, RATE, "combined")
    recovery = SelfCalibration()
    pipe.recovery = recovery
    recovery.attach(pipe)
    res = pipe.run(sc.t, sc.raw, sc.present)
    blamed = {e.sensor for e in res.events if e.kind in ("confirmed", "excluded", "recalibrated")}
    assert blamed <= set(pair), f"healthy sensor(s) {sorted(blamed - set(pair))} blamed"
    # the fault is not missed: it is reported (unisolated, or isolated correctly)
    after = sc.t >= onset + 1.0
    assert np.all((res.mode[after] != 0) | (res.status[after] != 0).any(axis=1))
