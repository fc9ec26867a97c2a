"""The publisher: an Estimate becomes the frames of one sample, decodable with plain cantools."""

from __future__ import annotations

import itertools
import logging
import math
import struct
import subprocess
import sys
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

from dbc import FORCE_AXES, Codec, E2EChecker, E2EStatus
from drivers.testing import LeakCheck
from fdir import Pipeline, Scenario, SensorArray
from fdir.estimate import FLAG_NAMES, MODE_NAMES, STATUS_NAMES, Estimate, Event
from gateway.publisher import (
    FLAG_SIGNALS,
    DeltaVelocityIntegrator,
    Publisher,
    PublishError,
    event_reason,
)

_names = itertools.count()


@pytest.fixture
def no_leaks() -> Iterator[None]:
    """For the tests that open buses: nothing may be left open (tests/integration's check)."""
    check = LeakCheck()
    yield
    leaks = check.leaks()
    if leaks:
        pytest.fail("resource leak: " + "; ".join(leaks), pytrace=False)


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


@pytest.fixture(scope="module")
def plain() -> Any:
    """The DBC loaded by plain cantools from its file, as a user's `cantools decode` does."""
    path = Path(str(resources.files("dbc").joinpath("accelgw.dbc")))
    return cantools.database.load_file(path)


def make_estimate(n: int = 9, **over: Any) -> Estimate:
    fields: dict[str, Any] = {
        "t": 1.25,
        "specific_force": np.array([0.12345, -9.80665, 29.4]),
        "valid": True,
        "status": ("OK",) * n,
        "mode": "NOMINAL",
        "reconstructed": np.ones(n),
        "used": np.ones(n, dtype=bool),
        "statistic": 3.75,
        "threshold": 47.6485933326014,
        "evidence": np.linspace(0.0, 0.4, n),
        "fault_tolerance": 1,
        "detectable": 3,
        "bases": 51,
    }
    fields.update(over)
    return Estimate(**fields)


def test_an_unmonitored_estimate_sets_the_health_flag_and_is_not_valid(
    codec: Codec, plain: Any
) -> None:
    # three sensors left: the estimate is no longer checked (issue 10.2)
    status = ("FAILED", "OK", "OK", "OK")
    est = make_estimate(
        n=4,
        status=status,
        used=np.array([0, 1, 1, 1], dtype=bool),
        mode="DEGRADED",
        valid=False,
        monitored=False,
        reconstructed=np.ones(4),
        evidence=np.zeros(4),
    )
    decoded = dict(decode_all(plain, Publisher(codec).frames(est)))
    assert decoded["Health"]["FlagUnmonitored"] == 1
    assert all(str(decoded[name]["Valid"]) != "VALID" for name in PERIODIC[:3])


def decode_all(db: Any, frames: list[can.Message]) -> list[tuple[str, dict[str, Any]]]:
    out = []
    for m in frames:
        message = db.get_message_by_frame_id(m.arbitration_id)
        out.append((message.name, message.decode(bytes(m.data))))
    return out


PERIODIC = [*FORCE_AXES, "Health", "Diagnosis"]


def by_name(codec: Codec, frames: list[can.Message], **kw: Any) -> dict[str, dict[str, Any]]:
    """The frames of one sample decoded by our codec, keyed by message name (last wins)."""
    names = {codec.frame_id(n): n for n in codec.names}
    return {
        names[m.arbitration_id]: codec.decode(m.arbitration_id, bytes(m.data), **kw) for m in frames
    }


# -- frames of one sample -------------------------------------------------------------------


def test_frames_decode_with_plain_cantools(codec: Codec, plain: Any) -> None:
    status = ("OK", "SUSPECT", "FAILED", "CALIBRATING", "EXCLUDED", "OFFLINE", "OK", "OK", "OK")
    used = np.array([1, 0, 0, 0, 0, 0, 1, 1, 1], dtype=bool)
    est = make_estimate(status=status, used=used, mode="DEGRADED", flags=("absent",))
    frames = Publisher(codec).frames(est)
    assert [m.arbitration_id for m in frames] == [codec.frame_id(n) for n in PERIODIC]
    assert all(m.dlc == 8 and not m.is_extended_id and not m.is_fd for m in frames)
    decoded = decode_all(plain, frames)
    assert [n for n, _ in decoded] == PERIODIC
    forces = [values for _, values in decoded[:3]]
    health, diag = decoded[3][1], decoded[4][1]
    for axis, force, value in zip("XYZ", forces, est.specific_force, strict=True):
        assert abs(force[f"Force{axis}"] - value) <= 2.5e-5
        # the first sample: its delta-velocity is force / 200 Hz, to the step
        assert abs(force[f"DeltaVelocity{axis}"] - value / 200.0) <= 0.5e-6
        assert str(force["Valid"]) == "VALID" and force["Counter"] == 0
    assert [str(health[f"Status{k}"]) for k in range(9)] == list(status)
    assert str(health["Mode"]) == "DEGRADED"
    assert (health["FaultTolerance"], health["Detectable"]) == (1, 3)
    assert health["InEstimate"] == 0b111000001
    assert health["FlagAbsent"] == 1 and health["FlagBadValue"] == 0
    assert health["FlagUnmonitored"] == 0
    assert diag["Statistic"] == struct.unpack("<f", struct.pack("<f", 3.75))[0]
    assert diag["Threshold"] == pytest.approx(47.6, abs=0.05)
    assert diag["Suspect"] == 8 and diag["SuspectEvidence"] == pytest.approx(0.4, abs=0.05)
    assert {v["Counter"] for _, v in decoded} == {0}


def test_every_frame_passes_the_e2e_check(codec: Codec) -> None:
    pub = Publisher(codec)
    checker = E2EChecker(codec)
    for k in range(40):
        events = (event(),) if k % 7 == 3 else ()
        for m in pub.frames(make_estimate(events=events)):
            result = checker.check(m.arbitration_id, bytes(m.data))
            assert result is not None and result.status is E2EStatus.OK, (k, result)
    assert checker.counts["ScaleFactorEvent"][E2EStatus.OK] == 6
    assert checker.counts["ScaleFactorOld"][E2EStatus.OK] == 6


@pytest.mark.slow
def test_cantools_decode_command_shows_the_names(codec: Codec) -> None:
    # what a bench engineer runs: candump -L can0 | python -m cantools decode dbc/accelgw.dbc
    est = make_estimate(
        status=("OK", "FAILED") + ("OK",) * 7,
        mode="DEGRADED",
        valid=False,
        specific_force=np.array([np.nan, 1.0, 2.0]),
        events=(event("proposed"),),
    )
    lines = [
        f"({k}.000000) can0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()}"
        for k, m in enumerate(Publisher(codec).frames(est))
    ]
    with resources.as_file(resources.files("dbc").joinpath("accelgw.dbc")) as path:
        done = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "-s", str(path)],
            input="\n".join(lines) + "\n",
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        )
    out = done.stdout.splitlines()
    assert len(out) == 7
    assert "SpecificForceX(" in out[0] and "ForceX: INVALID" in out[0]
    assert "Valid: NOT_VALID" in out[0] and "DeltaVelocityX: INVALID" in out[0]
    assert "SpecificForceY(" in out[1] and "ForceY: 1.0 m/s^2" in out[1]
    assert "Status1: FAILED" in out[3] and "Mode: DEGRADED" in out[3]
    assert "Diagnosis(" in out[4]
    assert "ScaleFactorEvent(" in out[5] and "Sensor: 6, Reason: PROPOSED" in out[5]
    assert "ScaleFactorOld(" in out[6] and "OldScaleFactor: 1.0" in out[6]


def test_codec_decodes_what_plain_cantools_decodes(codec: Codec, plain: Any) -> None:
    frames = Publisher(codec).frames(make_estimate(events=(event(),)))
    for (name, values), m in zip(decode_all(plain, frames), frames, strict=True):
        ours = codec.decode(m.arbitration_id, bytes(m.data))
        assert ours == {k: v if isinstance(v, int | float) else str(v) for k, v in values.items()}
        assert codec.frame_id(name) == m.arbitration_id


def test_counter_advances_per_cycle_modulo_16(codec: Codec) -> None:
    pub = Publisher(codec)
    seen = []
    for _ in range(19):
        frames = pub.frames(make_estimate())
        counters = {codec.decode(m.arbitration_id, bytes(m.data))["Counter"] for m in frames}
        assert len(counters) == 1  # one value in every periodic frame of the sample
        seen.append(counters.pop())
    assert seen == [k % 16 for k in range(19)]
    assert pub.counter == 19 % 16


def test_nan_force_is_the_invalid_pattern_with_valid_clear(codec: Codec) -> None:
    est = make_estimate(specific_force=np.full(3, np.nan), valid=False, mode="LOST")
    pub = Publisher(codec)
    frames = pub.frames(est)
    for axis, m in zip("XYZ", frames[:3], strict=True):
        raw = codec.message(f"SpecificForce{axis}").decode(
            bytes(m.data), decode_choices=False, scaling=False
        )
        assert raw[f"Force{axis}"] == raw[f"DeltaVelocity{axis}"] == -(1 << 23)  # 0x800000
        assert raw["Valid"] == 0
    names = by_name(codec, frames)
    assert names["SpecificForceX"]["ForceX"] == "INVALID"
    assert names["SpecificForceX"]["Valid"] == "NOT_VALID"
    assert pub.not_integrated == 1


def test_one_nan_axis_invalidates_a_valid_estimate(codec: Codec) -> None:
    est = make_estimate(specific_force=np.array([1.0, np.nan, 2.0]), valid=True)
    got = by_name(codec, Publisher(codec).frames(est))
    assert got["SpecificForceY"]["ForceY"] == "INVALID" and got["SpecificForceX"]["ForceX"] == 1.0
    assert {got[n]["Valid"] for n in FORCE_AXES} == {"NOT_VALID"}
    # a force that is not finite is not integrated, on any axis
    assert {got[f"SpecificForce{a}"][f"DeltaVelocity{a}"] for a in "XYZ"} == {"INVALID"}


def test_force_beyond_range_saturates_to_names_and_clears_valid(codec: Codec) -> None:
    pub = Publisher(codec)
    est = make_estimate(specific_force=np.array([600.0, -math.inf, 419.4303]))
    got = by_name(codec, pub.frames(est))
    assert got["SpecificForceX"]["ForceX"] == "ABOVE_MAX"
    assert got["SpecificForceY"]["ForceY"] == "BELOW_MIN"
    assert got["SpecificForceZ"]["ForceZ"] == pytest.approx(419.4303)
    assert got["SpecificForceX"]["Valid"] == "NOT_VALID"
    assert pub.out_of_range == 2


def test_invalid_estimate_with_numbers_still_carries_them(codec: Codec) -> None:
    est = make_estimate(valid=False, mode="UNISOLATED")
    got = by_name(codec, Publisher(codec).frames(est))["SpecificForceY"]
    assert got["ForceY"] == pytest.approx(-9.80665, abs=2.5e-5) and got["Valid"] == "NOT_VALID"
    assert got["DeltaVelocityY"] == "INVALID"  # not a valid estimate: not integrated


def test_fewer_sensors_leave_the_rest_not_fitted(codec: Codec) -> None:
    est = make_estimate(n=4, status=("OK", "FAILED", "OK", "OK"), bases=4)
    health = by_name(codec, Publisher(codec).frames(est))["Health"]
    assert [health[f"Status{k}"] for k in range(9)] == ["OK", "FAILED", "OK", "OK"] + [
        "NOT_FITTED"
    ] * 5
    assert health["InEstimate"] == 0b1111


def test_status_and_mode_codes_are_the_dbc_tables(codec: Codec) -> None:
    pub = Publisher(codec)
    for k, mode in enumerate(MODE_NAMES):
        status = tuple(STATUS_NAMES[(k + j) % 6] for j in range(9))
        frames = pub.frames(make_estimate(status=status, mode=mode))
        raw = by_name(codec, frames, names=False)["Health"]
        assert raw["Mode"] == codec.mode_codes[mode]
        assert [raw[f"Status{j}"] for j in range(9)] == [codec.status_codes[s] for s in status]


def test_every_estimate_flag_has_a_health_bit(codec: Codec) -> None:
    assert set(FLAG_SIGNALS) == set(FLAG_NAMES)
    pub = Publisher(codec)
    for name, signal in FLAG_SIGNALS.items():
        health = by_name(codec, pub.frames(make_estimate(flags=(name,))))["Health"]
        assert {s: health[s] for s in FLAG_SIGNALS.values()} == {
            s: int(s == signal) for s in FLAG_SIGNALS.values()
        }


def test_diagnosis_reserved_codes(codec: Codec) -> None:
    pub = Publisher(codec)
    est = make_estimate(statistic=math.nan, threshold=math.nan, evidence=np.zeros(9))
    diag = by_name(codec, pub.frames(est))["Diagnosis"]
    assert math.isnan(diag["Statistic"])
    assert diag["Threshold"] == "NOT_AVAILABLE" and diag["Suspect"] == "NONE"
    assert diag["SuspectEvidence"] == 0.0
    ev = np.zeros(9)
    ev[3] = 7.5
    est = make_estimate(statistic=1e300, threshold=1000.0, evidence=ev)
    diag = by_name(codec, pub.frames(est))["Diagnosis"]
    assert diag["Statistic"] == math.inf  # beyond float32: infinite, not an error
    assert diag["Threshold"] == "ABOVE_MAX"
    assert diag["Suspect"] == 3 and diag["SuspectEvidence"] == "ABOVE_MAX"


# -- delta-velocity -------------------------------------------------------------------------


@pytest.mark.slow
def test_delta_velocity_sums_to_the_integral_over_one_hour() -> None:
    """720,000 samples at 200 Hz of a seeded flight-like force: within one step of the integral."""
    codec = Codec()
    sig = codec.signal("SpecificForceX", "DeltaVelocityX")
    step = sig.scale
    rate = 200.0
    n = 720_000
    rng = np.random.default_rng(20261217)
    t = np.arange(n) / rate
    force = np.stack(
        [
            9.80665 * np.sin(2 * np.pi * t / 300.0) + 1.2e-4 * rng.standard_normal(n),
            0.37 * np.cos(2 * np.pi * t / 47.0) + 1.2e-4 * rng.standard_normal(n),
            -9.80665 + 3.1 * np.sin(2 * np.pi * t / 13.0) + 1.2e-4 * rng.standard_normal(n),
        ],
        axis=1,
    )
    integrator = DeltaVelocityIntegrator(1.0 / rate, step, round(sig.maximum / step))
    total = np.zeros(3, dtype=np.int64)
    for row in force.tolist():
        codes = integrator.step(row)
        total += np.array(codes, dtype=np.int64)
    integral = np.array([math.fsum(force[:, k]) / rate for k in range(3)])
    with pytest.raises(PublishError, match=r"force: nan is not finite"):
        integrator.step([0.0, math.nan, 0.0])
    with pytest.raises(PublishError, match=r"force: 2 values, expected 3"):
        integrator.step([0.0, 0.0])
    error = np.abs(total * step - integral)
    assert error.max() <= step, error  # within one step after an hour (half a step in theory)
    assert np.abs(integrator.carry).max() <= 0.5


def test_published_delta_velocity_is_the_integrator_through_the_dbc(codec: Codec) -> None:
    rng = np.random.default_rng(5)
    pub = Publisher(codec, rate_hz=400.0)
    step = codec.signal("SpecificForceX", "DeltaVelocityX").scale
    total = np.zeros(3)
    integral = np.zeros(3)
    for k in range(600):
        sf = np.array([9.80665, -0.2, 3.0]) + 1e-3 * rng.standard_normal(3)
        valid = k % 50 != 7  # a few rejected samples: not integrated
        got = by_name(codec, pub.frames(make_estimate(specific_force=sf, valid=valid)))
        for i, axis in enumerate("XYZ"):
            dv = got[f"SpecificForce{axis}"][f"DeltaVelocity{axis}"]
            if valid:
                total[i] += dv
                integral[i] += sf[i] / 400.0
            else:
                assert dv == "INVALID"
    assert np.abs(total - integral).max() <= step
    assert pub.not_integrated == 12


def test_delta_velocity_beyond_its_range_saturates(
    codec: Codec, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="gateway.publisher"):
        pub = Publisher(codec, rate_hz=10.0)
    assert pub.full_range_rate_hz == pytest.approx(50.0)
    assert "holds forces up to 83.8861 m/s^2 only" in caplog.text
    got = by_name(codec, pub.frames(make_estimate(specific_force=np.array([100.0, -100.0, 1.0]))))
    assert got["SpecificForceX"]["DeltaVelocityX"] == "ABOVE_MAX"
    assert got["SpecificForceY"]["DeltaVelocityY"] == "BELOW_MIN"
    assert got["SpecificForceZ"]["DeltaVelocityZ"] == pytest.approx(0.1)
    with pytest.raises(PublishError, match=r"rate_hz: 0\.5 Hz outside \[1, 10000\]"):
        Publisher(codec, rate_hz=0.5)
    with pytest.raises(PublishError, match=r"rate_hz: nan Hz outside"):
        Publisher(codec, rate_hz=math.nan)


# -- scale-factor events --------------------------------------------------------------------


def event(kind: str = "recalibrated", **over: Any) -> Event:
    fields: dict[str, Any] = {
        "kind": kind,
        "sensor": 6,
        "t": 1.25,
        "old": 1.0,
        "new": 1.005012345,
        "confidence": 1.0 - 12.3e-6,
        "detail": "eq. 6: 4000 samples",
    }
    fields.update(over)
    return Event(**fields)


def test_one_event_frame_pair_per_recalibration_or_proposal(codec: Codec, plain: Any) -> None:
    events = (
        event(),
        event("mode", sensor=-1, detail="DEGRADED"),
        event("proposed", sensor=2, old=0.998, new=0.99801, confidence=1 - 3.1e-6),
        event("confirmed"),
    )
    frames = Publisher(codec).frames(make_estimate(events=events))
    pair = ["ScaleFactorEvent", "ScaleFactorOld"]
    assert [m.arbitration_id for m in frames] == [codec.frame_id(n) for n in PERIODIC + pair + pair]
    decoded = [values for _, values in decode_all(plain, frames)][5:]
    first, first_old, second, second_old = decoded
    assert first["Sensor"] == 6 and str(first["Reason"]) == "RECALIBRATED"
    assert first["ScaleFactor"] == struct.unpack("<f", struct.pack("<f", 1.005012345))[0]
    assert first_old["OldScaleFactor"] == 1.0 and first_old["Counter"] == first["Counter"] == 0
    assert first["Uncertainty"] == pytest.approx(12.3, abs=0.25)
    assert second["Sensor"] == 2 and str(second["Reason"]) == "PROPOSED"
    assert second_old["OldScaleFactor"] == struct.unpack("<f", struct.pack("<f", 0.998))[0]
    assert second["Counter"] == second_old["Counter"] == 1


def test_event_reason_from_the_detail() -> None:
    assert event_reason(event()) == "RECALIBRATED"
    assert event_reason(event(detail="manual calibration: 2400 samples")) == "MANUAL"
    assert event_reason(event(detail="manual calibration (forced): ...")) == "MANUAL"
    assert event_reason(event(detail="operator: scale 1.002")) == "MANUAL"
    assert event_reason(event(detail="continuous calibration: +12.0 ppm")) == "CONTINUOUS"
    assert event_reason(event("proposed", detail="continuous calibration: +1 ppm")) == "PROPOSED"


def test_event_reserved_codes(codec: Codec) -> None:
    pub = Publisher(codec)
    events = (
        event(old=math.nan, confidence=math.nan),
        event(old=1.0, new=1.2, confidence=0.5),
        event(old=2000.0, new=0.5, confidence=1.5),
    )
    frames = pub.frames(make_estimate(events=events))[5:]
    names = {codec.frame_id(n): n for n in codec.names}
    assert [names[m.arbitration_id] for m in frames] == [
        "ScaleFactorEvent",  # old unknown: no ScaleFactorOld
        "ScaleFactorEvent",
        "ScaleFactorOld",
        "ScaleFactorEvent",  # old beyond the signal's limits: none either
    ]
    got = [codec.decode(m.arbitration_id, bytes(m.data)) for m in frames]
    assert got[0]["Uncertainty"] == "NOT_AVAILABLE"
    assert got[1]["Uncertainty"] == "ABOVE_MAX"
    assert got[3]["Uncertainty"] == "NOT_AVAILABLE"


def test_scale_events_from_estimate_off_keeps_proposals_only(codec: Codec) -> None:
    pub = Publisher(codec, scale_events_from_estimate=False)
    events = (event(), event("proposed", sensor=2))
    frames = pub.frames(make_estimate(events=events))
    got = [codec.decode(m.arbitration_id, bytes(m.data)) for m in frames[5:]]
    assert [g["Reason"] for g in got] == ["PROPOSED", "PROPOSED"]
    assert got[0]["Sensor"] == 2 and pub.event_counter == 1
    with pytest.raises(PublishError, match=r"scale_events_from_estimate: 0 is not a bool"):
        Publisher(codec, scale_events_from_estimate=0)  # type: ignore[arg-type]


def test_send_scale_event_writes_back_reasons(codec: Codec, no_leaks: None) -> None:
    channel = f"publisher-{next(_names)}"
    tx, rx = virtual_bus(channel), virtual_bus(channel)
    try:
        pub = Publisher(codec, tx, scale_events_from_estimate=False)
        checker = E2EChecker(codec)
        assert pub.send_scale_event(4, old=1.002, new=1.0, reason="WRITE_REFUSED") == 2
        assert pub.send_scale_event(4, old=1.0, new=1.002, reason="WRITE_UNKNOWN") == 2
        assert pub.send_scale_event(5, math.nan, 1.003, "HELD", uncertainty=7.5e-6) == 1
        assert pub.sent == 5 and pub.event_counter == 3
        got = []
        for _ in range(5):
            m = rx.recv(timeout=5.0)
            assert m is not None
            result = checker.check(m.arbitration_id, bytes(m.data))
            assert result is not None and result.status is E2EStatus.OK
            got.append(codec.decode(m.arbitration_id, bytes(m.data)))
        assert [(g["Reason"], g["Counter"]) for g in got] == [
            ("WRITE_REFUSED", 0),
            ("WRITE_REFUSED", 0),
            ("WRITE_UNKNOWN", 1),
            ("WRITE_UNKNOWN", 1),
            ("HELD", 2),
        ]
        assert got[0]["ScaleFactor"] == 1.0 and got[0]["Uncertainty"] == "NOT_AVAILABLE"
        assert got[1]["OldScaleFactor"] == struct.unpack("<f", struct.pack("<f", 1.002))[0]
        assert got[4]["Sensor"] == 5 and got[4]["Uncertainty"] == 7.5
    finally:
        tx.shutdown()
        rx.shutdown()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((9, 1.0, 1.0, "MANUAL"), r"sensor: 9 outside 0\.\.8"),
        ((6.5, 1.0, 1.0, "MANUAL"), r"sensor: 6\.5 is not an integer"),
        ((True, 1.0, 1.0, "MANUAL"), r"sensor: True is not an integer"),
        ((1, 1.0, 1.0, "LOST"), r"reason: 'LOST' is not one of RECALIBRATED, .*HELD"),
        ((1, 1.0, 0.0, "MANUAL"), r"new: 0\.0 outside \[0\.001, 1000\]"),
        ((1, 1.0, math.nan, "MANUAL"), r"new: nan outside"),
        ((1, -1.0, 1.0, "MANUAL"), r"old: -1\.0 outside \[0\.001, 1000\] \(NaN: unknown\)"),
        ((1, 1.0, 1.0, "MANUAL", -1e-6), r"uncertainty: -1e-06 is negative"),
        ((1, "1.0", 1.0, "MANUAL"), r"old: '1\.0' is not a real number"),
    ],
)
def test_send_scale_event_refuses_bad_input(
    codec: Codec, args: tuple[Any, ...], message: str
) -> None:
    pub = Publisher(codec)
    with pytest.raises(PublishError, match=message):
        pub.scale_event_frames(*args)
    assert pub.event_counter == 0
    with pytest.raises(PublishError, match="bus: the publisher has none"):
        pub.send_scale_event(1, 1.0, 1.0, "MANUAL")


def test_bad_estimates_raise_naming_the_field(codec: Codec) -> None:
    pub = Publisher(codec)
    with pytest.raises(PublishError, match=r"status: 10 sensors, the Health frame holds 1 to 9"):
        pub.frames(make_estimate(n=10))
    with pytest.raises(PublishError, match=r"Status2: 'BROKEN' is not in its value table"):
        pub.frames(make_estimate(status=("OK", "OK", "BROKEN") + ("OK",) * 6))
    with pytest.raises(PublishError, match=r'"FaultTolerance" value smaller than or equal to 7'):
        pub.frames(make_estimate(fault_tolerance=8))
    with pytest.raises(PublishError, match=r"sensor 9 outside 0\.\.8"):
        pub.frames(make_estimate(events=(event(sensor=9),)))
    with pytest.raises(PublishError, match=r'"ScaleFactor".*0\.001'):
        pub.frames(make_estimate(events=(event(new=-1.0),)))
    with pytest.raises(PublishError, match=r"specific_force: shape \(2,\)"):
        pub.frames(make_estimate(specific_force=np.zeros(2)))
    with pytest.raises(PublishError, match=r"evidence: shape \(8,\), expected \(9,\)"):
        pub.frames(make_estimate(evidence=np.zeros(8)))
    assert pub.counter == 0 and pub.event_counter == 0  # failed cycles do not advance them
    assert pub._integrator.carry == [0.0, 0.0, 0.0]  # nor the delta-velocity
    with pytest.raises(PublishError, match=r"send_timeout: 5 s outside \[0, 1\]"):
        Publisher(codec, send_timeout=5)


def test_a_database_without_the_reserved_names_is_refused(tmp_path: Path) -> None:
    text = resources.files("dbc").joinpath("accelgw.dbc").read_text(encoding="utf-8")
    path = tmp_path / "lacking.dbc"
    path.write_text(text.replace(' 7 "NOT_FITTED"', ""), encoding="utf-8")
    with pytest.raises(PublishError, match=r"Health\.Status0 .* lacks .*NOT_FITTED"):
        Publisher(Codec(path))


def test_a_health_signal_the_publisher_does_not_fill_is_refused_at_start(tmp_path: Path) -> None:
    # a DBC that grew a Health signal: refused once, by name, not an EncodeError every cycle
    text = resources.files("dbc").joinpath("accelgw.dbc").read_text(encoding="utf-8")
    line = ' SG_ FlagCommonMode : 60|1@1+ (1,0) [0|1] "" Vector__XXX\n'
    assert line in text
    grown = text.replace(line, line + ' SG_ FlagNew : 62|1@1+ (1,0) [0|1] "" Vector__XXX\n')
    path = tmp_path / "grown.dbc"
    path.write_text(grown, encoding="utf-8")
    with pytest.raises(PublishError, match=r"Health in .* has signal\(s\) FlagNew that the"):
        Publisher(Codec(path))


def test_frames_of_a_real_pipeline(codec: Codec, plain: Any) -> None:
    array = SensorArray.preset("seed-9")
    flight = Scenario(array, seed=3, duration=1.0)
    pipe = Pipeline(array, flight.scale_factors)
    pub = Publisher(codec)
    for k in range(5):
        frames = pub.frames(pipe.step(flight.t[k], flight.raw[k], flight.present[k]))
        decoded = dict(decode_all(plain, frames))
        assert str(decoded["SpecificForceX"]["Valid"]) == "VALID"
        assert str(decoded["Health"]["Mode"]) == "NOMINAL"
    pipe.set_scale_factor(2, 1.0004, flight.t[5], confidence=1 - 8e-6, detail="manual: bench")
    est = pipe.step(flight.t[6], flight.raw[6], flight.present[6])
    frames = pub.frames(est)
    decoded = decode_all(plain, frames)
    scale = [values for name, values in decoded if name == "ScaleFactorEvent"]
    assert len(scale) == 1
    assert scale[0]["Sensor"] == 2 and str(scale[0]["Reason"]) == "MANUAL"
    assert scale[0]["ScaleFactor"] == pytest.approx(1.0004, rel=1e-7)
    rejected = pipe.step(flight.t[6], flight.raw[6], flight.present[6])  # time did not advance
    got = by_name(codec, pub.frames(rejected))
    assert got["SpecificForceX"]["ForceX"] == "INVALID"
    assert got["SpecificForceX"]["Valid"] == "NOT_VALID"
    assert got["Health"]["FlagTimeOrder"] == 1


# -- sending --------------------------------------------------------------------------------


def virtual_bus(channel: str) -> can.BusABC:
    bus: can.BusABC = can.Bus(
        interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
    )
    return bus


def test_publish_on_a_virtual_bus(codec: Codec, plain: Any, no_leaks: None) -> None:
    channel = f"publisher-{next(_names)}"
    tx, rx = virtual_bus(channel), virtual_bus(channel)
    try:
        pub = Publisher(codec, tx)
        est = make_estimate(events=(event(),))
        assert pub.publish(est) == 7 and pub.sent == 7
        got = [rx.recv(timeout=5.0) for _ in range(7)]
        assert rx.recv(timeout=0.0) is None
        assert all(m is not None for m in got)
        names = [name for name, _ in decode_all(plain, [m for m in got if m is not None])]
        assert names == [*PERIODIC, "ScaleFactorEvent", "ScaleFactorOld"]
    finally:
        tx.shutdown()
        rx.shutdown()


def test_send_errors_are_counted_and_logged_not_raised(
    no_leaks: None, codec: Codec, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    channel = f"publisher-{next(_names)}"
    tx, rx = virtual_bus(channel), virtual_bus(channel)
    try:
        pub = Publisher(codec, tx)

        def refuse(msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("Transmit buffer full")

        monkeypatch.setattr(tx, "send", refuse)
        with caplog.at_level(logging.WARNING, logger="gateway.publisher"):
            for _ in range(4):
                assert pub.publish(make_estimate()) == 0
            assert pub.send_scale_event(1, 1.0, 1.001, "MANUAL") == 0
        assert pub.send_errors == 22 and pub.sent == 0
        warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warnings) == 2  # the 1st and the 10th failure, not all 22
        assert "Transmit buffer full" in warnings[0] and "(1 failures" in warnings[0]
        monkeypatch.undo()
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="gateway.publisher"):
            assert pub.publish(make_estimate()) == 5
        assert any("after 22 failed frames" in r.getMessage() for r in caplog.records)
        assert [rx.recv(timeout=5.0) is not None for _ in range(5)] == [True] * 5
    finally:
        tx.shutdown()
        rx.shutdown()


def test_an_unencodable_estimate_is_logged_and_skipped(
    no_leaks: None, codec: Codec, caplog: pytest.LogCaptureFixture
) -> None:
    channel = f"publisher-{next(_names)}"
    tx = virtual_bus(channel)
    try:
        pub = Publisher(codec, tx)
        with caplog.at_level(logging.ERROR, logger="gateway.publisher"):
            assert pub.publish(make_estimate(n=10)) == 0
        assert pub.encode_errors == 1
        assert "status: 10 sensors" in caplog.records[0].getMessage()
        assert pub.publish(make_estimate()) == 5
    finally:
        tx.shutdown()


def test_publish_without_a_bus(codec: Codec) -> None:
    with pytest.raises(PublishError, match="bus: the publisher has none"):
        Publisher(codec).publish(make_estimate())
