"""Bad input: rejected at construction with a clear message; garbage samples flagged, no crash."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fdir import Pipeline, SensorArray
from fdir.errors import ConfigurationError, FdirError
from fdir.recovery import Recovery

ARRAY = SensorArray.preset("seed-9")
H = ARRAY.H


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"scale_factors": [1.0] * 8}, ["scale_factors", "9", "8"]),
        ({"scale_factors": [1.0] * 8 + [0.0]}, ["scale_factors", "S3", "0.0"]),
        ({"scale_factors": [1.0] * 8 + [-2.0]}, ["scale_factors", "-2.0"]),
        ({"scale_factors": [1.0] * 8 + [math.nan]}, ["scale_factors", "nan"]),
        ({"noise_sigma": -1e-3}, ["noise_sigma", "-0.001"]),
        ({"noise_sigma": [2e-3] * 4}, ["noise_sigma", "(4,)"]),
        ({"noise_sigma": 0.0}, ["noise_sigma", "0.0"]),
        ({"rate_hz": 0.0}, ["rate_hz", "0.0"]),
        ({"rate_hz": math.inf}, ["rate_hz", "inf"]),
        ({"rate_hz": 1e6}, ["rate_hz", "100000"]),
        ({"method": "nonsense"}, ["method", "nonsense", "combined", "glt"]),
        ({"method": 3}, ["method", "3"]),
        ({"method_options": {"glt": {"max_faults": 3}}}, ["max_faults", "3", "maximum 2"]),
        ({"method": "glt", "method_options": {"bogus": 1}}, ["bogus", "unknown"]),
        ({"method": "glt", "method_options": {"isolation_margin": "x"}}, ["isolation_margin"]),
        ({"false_alarm_budget": 0.0}, ["false_alarm_budget", "0.0"]),
        ({"false_alarm_budget": 1e9}, ["false_alarm_budget", "per hour"]),
        ({"admissible_scale_error": -1.0}, ["admissible_scale_error", "-1.0"]),
        ({"healthy_scale_error": 2e-3}, ["healthy_scale_error", "admissible_scale_error"]),
        ({"confirm_samples": 0}, ["confirm_samples", "0", ">= 1"]),
        ({"clear_samples": 2.5}, ["clear_samples", "2.5"]),
        ({"stuck_after": -1}, ["stuck_after", "-1"]),
        ({"full_scale": -5.0}, ["full_scale", "-5.0"]),
        ({"window_s": 0.0}, ["window_s", "0.0"]),
        ({"exclude_other_faults": "yes"}, ["exclude_other_faults", "yes"]),
        ({"recovery": object()}, ["recovery"]),
        ({"block_size": 1}, ["block_size", "1"]),
    ],
)
def test_construction_rejects_bad_options_naming_field_and_value(
    kwargs: dict[str, object], words: list[str]
) -> None:
    with pytest.raises(ConfigurationError) as info:
        Pipeline(ARRAY, **kwargs)  # type: ignore[arg-type]
    message = str(info.value)
    assert "\n" not in message
    for word in words:
        assert word in message, (word, message)


def test_construction_rejects_a_non_array() -> None:
    with pytest.raises(ConfigurationError, match="array: expected a SensorArray"):
        Pipeline(H)  # type: ignore[arg-type]


def test_errors_are_fdir_errors_and_value_errors() -> None:
    with pytest.raises(FdirError):
        Pipeline(ARRAY, rate_hz=-1.0)
    with pytest.raises(ValueError):
        Pipeline(ARRAY, rate_hz=-1.0)


@pytest.mark.parametrize(
    ("raw", "present", "field"),
    [
        (np.zeros(8), None, "raw"),
        (np.zeros((9, 1)), None, "raw"),
        (np.zeros(9), np.ones(8, dtype=bool), "present"),
    ],
)
def test_step_rejects_wrong_shapes(raw: np.ndarray, present: np.ndarray | None, field: str) -> None:
    pipe = Pipeline(ARRAY)
    with pytest.raises(ConfigurationError, match=field):
        pipe.step(0.0, raw, present)


def test_run_rejects_wrong_shapes() -> None:
    pipe = Pipeline(ARRAY)
    with pytest.raises(ConfigurationError, match="raw: expected shape \\(3, 9\\)"):
        pipe.run(np.arange(3.0), np.zeros((3, 8)))
    with pytest.raises(ConfigurationError, match="t: expected shape"):
        pipe.run(np.zeros((3, 1)), np.zeros((3, 9)))
    with pytest.raises(ConfigurationError, match="present"):
        pipe.run(np.arange(3.0), np.zeros((3, 9)), np.ones((3, 8), dtype=bool))


A = np.array([3.0, -1.0, 9.0])


def clean(k: int, rng: np.random.Generator) -> np.ndarray:
    return np.asarray(H @ A + rng.normal(0.0, 2e-3, 9))


def lsq(rows: list[int], m: np.ndarray) -> np.ndarray:
    sol, *_ = np.linalg.lstsq(H[rows], m[rows], rcond=None)
    return np.asarray(sol)


@pytest.mark.parametrize("garbage", [math.nan, math.inf, -math.inf, 1e12, -7e4])
def test_garbage_value_is_rejected_flagged_and_left_out(garbage: float) -> None:
    rng = np.random.default_rng(1)
    pipe = Pipeline(ARRAY)
    for k in range(50):
        pipe.step(k / 200.0, clean(k, rng))
    raw = clean(50, rng)
    raw[3] = garbage
    est = pipe.step(50 / 200.0, raw)
    assert "bad-value" in est.flags
    assert est.rejected.tolist() == [i == 3 for i in range(9)]
    assert est.valid
    assert not est.used[3]
    rows = [i for i in range(9) if i != 3]
    np.testing.assert_allclose(est.specific_force, lsq(rows, raw), atol=1e-12)
    assert np.isfinite(est.reconstructed).all()
    np.testing.assert_allclose(est.reconstructed[3], H[3] @ est.specific_force, atol=1e-12)
    assert est.status[3] == "OK"  # one bad value is not yet a failure


@pytest.mark.parametrize(
    ("t_bad", "flag"),
    [
        (0.1, "time-not-increasing"),
        (0.2, "time-not-increasing"),
        (math.nan, "time-not-finite"),
        (math.inf, "time-not-finite"),
    ],
)
def test_time_that_does_not_advance_is_rejected_without_state_change(
    t_bad: float, flag: str
) -> None:
    rng = np.random.default_rng(2)
    pipe = Pipeline(ARRAY)
    for k in range(41):
        pipe.step(k / 200.0, clean(k, rng))
    before = (pipe.status, pipe.mode, pipe.scale_factors.tolist())
    est = pipe.step(t_bad, clean(41, rng))
    assert flag in est.flags
    assert not est.valid
    assert np.isnan(est.specific_force).all()
    assert [e.kind for e in est.events] == ["rejected"]
    assert (pipe.status, pipe.mode, pipe.scale_factors.tolist()) == before
    # the next good sample is processed normally
    nxt = pipe.step(41 / 200.0 + 1e-3, clean(42, rng))
    assert nxt.valid and not nxt.flags


def test_persistent_nan_fails_the_sensor_as_dead_and_output_stays_valid() -> None:
    rng = np.random.default_rng(3)
    pipe = Pipeline(ARRAY, dead_after=10)
    kinds = []
    for k in range(30):
        raw = clean(k, rng)
        if k >= 5:
            raw[6] = math.nan
        est = pipe.step(k / 200.0, raw)
        kinds += [(e.kind, e.sensor, e.fault) for e in est.events]
        assert est.valid
        assert np.isfinite(est.specific_force).all()
    assert ("confirmed", 6, "dead") in kinds
    assert ("excluded", 6, "dead") in kinds
    assert pipe.status[6] == "EXCLUDED"


finite_or_not = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-50.0, max_value=50.0),
)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, derandomize=True)
@example(
    # an absent sensor's huge value while another is SUSPECT: the classifier's sums must not
    # even square it (found by this test: an overflow warning in Pipeline._accumulate)
    values=[[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 4.4178966916967563e151, 0.0, 0.0]],
    presents=[[False, False, True, True, True, False, False, True, True]] + [[False] * 9] * 5,
    times=[1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
)
@given(
    values=st.lists(st.lists(finite_or_not, min_size=9, max_size=9), min_size=1, max_size=6),
    presents=st.lists(st.lists(st.booleans(), min_size=9, max_size=9), min_size=6, max_size=6),
    times=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=6, max_size=6),
)
def test_any_garbage_never_crashes_and_never_gives_a_silent_wrong_estimate(
    values: list[list[float]], presents: list[list[bool]], times: list[float]
) -> None:
    pipe = Pipeline(ARRAY)
    rng = np.random.default_rng(4)
    for k in range(20):
        pipe.step(k / 200.0, clean(k, rng))
    for raw, present, t in zip(values, presents, times, strict=False):
        r = np.array(raw, dtype=np.float64)
        p = np.array(present, dtype=bool)
        est = pipe.step(t, r, p)
        assert len(est.status) == 9
        if est.valid:
            # a valid estimate is the least-squares one over the sensors it says it used,
            # and every one of those delivered a finite, plausible value
            used = [i for i in range(9) if est.used[i]]
            assert all(p[i] and abs(r[i]) <= pipe.full_scale for i in used)
            np.testing.assert_allclose(est.specific_force, lsq(used, r), rtol=1e-9, atol=1e-9)
        else:
            assert est.mode in ("UNISOLATED", "LOST") or est.flags


def test_a_subclass_of_recovery_is_taken_as_the_recovery() -> None:
    # (anything else is refused: the case "recovery" of the table of bad arguments above)
    class Mine(Recovery):
        pass

    mine = Mine()
    assert Pipeline(ARRAY, recovery=mine).recovery is mine
