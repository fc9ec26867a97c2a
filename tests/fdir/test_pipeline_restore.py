"""`Pipeline.restore_scale_factor`: the device holds another factor than the one adopted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.pipeline import Pipeline
from fdir.scenario import Fault, Scenario
from fdir.selfcal import SelfCalibration
from tests.fdir.helpers import RATE, SIGMA, pulsed_burn_profile

ARRAY = SensorArray.preset("seed-9")
SENSOR = 6


SCENARIO = Scenario(
    ARRAY, seed=22, profile=pulsed_burn_profile(70.0), faults=[Fault.scale_step(SENSOR, 20.0, 5e-3)]
)


def _pipeline() -> Pipeline:
    return Pipeline(ARRAY, SCENARIO.scale_factors, SIGMA, RATE, recovery=SelfCalibration())


def _run_until(pipe: Pipeline, t_end: float, start: int = 0) -> tuple[int, list[object]]:
    """Step the scenario from sample ``start`` while t < t_end; (next index, events)."""
    events: list[object] = []
    k = start
    while k < len(SCENARIO) and SCENARIO.t[k] < t_end:
        events.extend(pipe.step(float(SCENARIO.t[k]), SCENARIO.raw[k], SCENARIO.present[k]).events)
        k += 1
    return k, events


@pytest.mark.slow
@pytest.mark.parametrize(
    # 20.6 s: just after the eq. 6 window opened (the GLT confirms 0.5 s after the onset, when
    # the classifier already calls it "scale"); 25 s: well into the window; 33 s: recalibrated
    ("t_restore", "status_before"),
    [(20.6, "CALIBRATING"), (25.0, "CALIBRATING"), (33.0, "OK")],
)
def test_restore_puts_the_sensor_back_to_failed_scale_and_it_recalibrates_again(
    t_restore: float, status_before: str
) -> None:
    pipe = _pipeline()
    k, _ = _run_until(pipe, t_restore)
    assert pipe.status[SENSOR] == status_before
    adopted = float(pipe.scale_factors[SENSOR])
    device = float(SCENARIO.scale_factors[SENSOR])
    event = pipe.restore_scale_factor(SENSOR, device, t=t_restore, detail="SDO write refused")
    assert event.kind == "restored" and event.sensor == SENSOR
    assert event.old == adopted and event.new == device
    assert event.fault == "scale" and event.detail == "SDO write refused"
    assert pipe.status[SENSOR] == "FAILED" and pipe.fault_types[SENSOR] == "scale"
    assert pipe.scale_factors[SENSOR] == device
    assert not pipe.healthy[SENSOR]
    # the restored event comes out with the next sample; the estimate leaves the sensor out
    est = pipe.step(float(SCENARIO.t[k]), SCENARIO.raw[k], SCENARIO.present[k])
    assert not est.used[SENSOR]
    assert event in est.events
    # its output is rebuilt from the others, with the restored factor
    expected = device * float(ARRAY.H[SENSOR] @ SCENARIO.specific_force[k])
    assert abs(est.reconstructed[SENSOR] - expected) < 10 * SIGMA * device
    # a later recalibration (eq. 6 against the new belief) still happens
    _, later = _run_until(pipe, math.inf, k + 1)
    again = [e for e in later if getattr(e, "kind", "") == "recalibrated"]
    assert len(again) == 1, later
    assert again[0].old == device
    e = SCENARIO.scale_error[SENSOR] + SCENARIO.drift[SENSOR] * again[0].t + 5e-3
    assert abs(again[0].new / (device * (1.0 + e)) - 1.0) < 100e-6
    assert pipe.status[SENSOR] == "OK"


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf, "1.0", True])
def test_restore_refuses_a_bad_value(value: object) -> None:
    pipe = _pipeline()
    with pytest.raises(ConfigurationError, match=r"scale_factor: sensor 'S1' value"):
        pipe.restore_scale_factor(SENSOR, value)  # type: ignore[arg-type]
    assert pipe.status[SENSOR] == "OK"
    np.testing.assert_array_equal(pipe.scale_factors, SCENARIO.scale_factors)


def test_restore_without_a_recovery_component_and_bad_index() -> None:
    pipe = Pipeline(ARRAY, SCENARIO.scale_factors, SIGMA, RATE)
    ev = pipe.restore_scale_factor(0, 1.001)
    assert ev.kind == "restored" and math.isnan(ev.t)
    assert pipe.status[0] == "FAILED" and pipe.fault_types[0] == "scale"
    assert pipe.mode == "DEGRADED"
    with pytest.raises(ConfigurationError, match="sensor: 9 outside"):
        pipe.restore_scale_factor(9, 1.0)


@pytest.mark.parametrize("status", ["EXCLUDED", "OFFLINE"])
def test_restore_of_a_sensor_out_of_service_for_another_reason_keeps_its_status(
    status: str,
) -> None:
    pipe = Pipeline(ARRAY, SCENARIO.scale_factors, SIGMA, RATE)
    if status == "EXCLUDED":
        pipe.exclude(SENSOR, t=1.0)
    else:
        for k in range(pipe.offline_after):
            present = np.ones(ARRAY.n, dtype=bool)
            present[SENSOR] = False
            pipe.step(float(SCENARIO.t[k]), SCENARIO.raw[k], present)
    assert pipe.status[SENSOR] == status
    ev = pipe.restore_scale_factor(SENSOR, 1.002, t=2.0)
    assert ev.kind == "restored" and ev.new == 1.002
    assert pipe.status[SENSOR] == status and pipe.scale_factors[SENSOR] == 1.002
