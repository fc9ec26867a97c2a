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

from dbc import Codec
from drivers.testing import LeakCheck
from fdir import Pipeline, Scenario, SensorArray
from fdir.estimate import FLAG_NAMES, MODE_NAMES, STATUS_NAMES, Estimate, Event
from gateway.publisher import FLAG_SIGNALS, Publisher, PublishError, event_reason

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


def decode_all(db: Any, frames: list[can.Message]) -> list[tuple[str, dict[str, Any]]]:
    out = []
    for m in frames:
        message = db.get_message_by_frame_id(m.arbitration_id)
        out.append((message.name, message.decode(bytes(m.data))))
    return out


# -- frames of one sample -------------------------------------------------------------------


def test_frames_decode_with_plain_cantools(codec: Codec, plain: Any) -> None:
    status = ("OK", "SUSPECT", "FAILED", "CALIBRATING", "EXCLUDED", "OFFLINE", "OK", "OK", "OK")
    used = np.array([1, 0, 0, 0, 0, 0, 1, 1, 1], dtype=bool)
    est = make_estimate(status=status, used=used, mode="DEGRADED", flags=("absent",))
    frames = Publisher(codec).frames(est)
    assert [m.arbitration_id for m in frames] == [0x690, 0x691, 0x692]
    assert all(m.dlc == 8 and not m.is_extended_id and not m.is_fd for m in frames)
    (n1, force), (n2, health), (n3, diag) = decode_all(plain, frames)
    assert (n1, n2, n3) == ("SpecificForce", "Health", "Diagnosis")
    for axis, value in zip("XYZ", est.specific_force, strict=True):
        assert abs(force[f"Force{axis}"] - value) <= 0.5e-3
    assert str(force["Valid"]) == "VALID" and force["Counter"] == 0
    assert [str(health[f"Status{k}"]) for k in range(9)] == list(status)
    assert str(health["Mode"]) == "DEGRADED"
    assert (health["FaultTolerance"], health["Detectable"], health["Bases"]) == (1, 3, 51)
    assert health["InEstimate"] == 0b111000001
    assert health["FlagAbsent"] == 1 and health["FlagBadValue"] == 0
    assert diag["Statistic"] == struct.unpack("<f", struct.pack("<f", 3.75))[0]
    assert diag["Threshold"] == pytest.approx(47.65, abs=0.005)
    assert diag["Suspect"] == 8 and diag["SuspectEvidence"] == pytest.approx(0.4, abs=0.005)
    assert health["Counter"] == diag["Counter"] == force["Counter"]


def test_cantools_decode_command_shows_the_names(codec: Codec) -> None:
    # what a bench engineer runs: candump -L can0 | python -m cantools decode dbc/accelgw.dbc
    est = make_estimate(
        status=("OK", "FAILED") + ("OK",) * 7,
        mode="DEGRADED",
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
    assert len(out) == 4
    assert "SpecificForce(ForceX: INVALID, ForceY: 1.0 m/s^2" in out[0]
    assert "Valid: NOT_VALID" in out[0]
    assert "Status1: FAILED" in out[1] and "Mode: DEGRADED" in out[1]
    assert "Diagnosis(" in out[2]
    assert "ScaleFactorEvent(Sensor: 6, Reason: PROPOSED" in out[3]


def test_codec_decodes_what_plain_cantools_decodes(codec: Codec, plain: Any) -> None:
    frames = Publisher(codec).frames(make_estimate())
    for (name, values), m in zip(decode_all(plain, frames), frames, strict=True):
        ours = codec.decode(m.arbitration_id, bytes(m.data))
        assert ours == {k: v if isinstance(v, int | float) else str(v) for k, v in values.items()}
        assert codec.frame_id(name) == m.arbitration_id


def test_counter_advances_per_cycle_modulo_8(codec: Codec) -> None:
    pub = Publisher(codec)
    seen = []
    for _ in range(11):
        frames = pub.frames(make_estimate())
        counters = {codec.decode(m.arbitration_id, bytes(m.data))["Counter"] for m in frames}
        assert len(counters) == 1  # one value in every periodic frame of the sample
        seen.append(counters.pop())
    assert seen == [k % 8 for k in range(11)]
    assert pub.counter == 11 % 8


def test_nan_force_is_the_invalid_pattern_with_valid_clear(codec: Codec) -> None:
    est = make_estimate(specific_force=np.full(3, np.nan), valid=False, mode="LOST")
    frames = Publisher(codec).frames(est)
    raw = codec.message("SpecificForce").decode(
        bytes(frames[0].data), decode_choices=False, scaling=False
    )
    assert (raw["ForceX"], raw["ForceY"], raw["ForceZ"]) == (-524288,) * 3  # 0x80000
    assert raw["Valid"] == 0
    names = codec.decode(0x690, bytes(frames[0].data))
    assert names["ForceX"] == "INVALID" and names["Valid"] == "NOT_VALID"
    assert codec.decode(0x691, bytes(frames[1].data))["Valid"] == "NOT_VALID"


def test_one_nan_axis_invalidates_a_valid_estimate(codec: Codec) -> None:
    est = make_estimate(specific_force=np.array([1.0, np.nan, 2.0]), valid=True)
    force = codec.decode(0x690, bytes(Publisher(codec).frames(est)[0].data))
    assert force["ForceY"] == "INVALID" and force["ForceX"] == 1.0
    assert force["Valid"] == "NOT_VALID"


def test_force_beyond_range_saturates_to_names_and_clears_valid(codec: Codec) -> None:
    pub = Publisher(codec)
    est = make_estimate(specific_force=np.array([600.0, -math.inf, 524.286]))
    force = codec.decode(0x690, bytes(pub.frames(est)[0].data))
    assert (force["ForceX"], force["ForceY"]) == ("ABOVE_MAX", "BELOW_MIN")
    assert force["ForceZ"] == pytest.approx(524.286)
    assert force["Valid"] == "NOT_VALID"
    assert pub.out_of_range == 2


def test_invalid_estimate_with_numbers_still_carries_them(codec: Codec) -> None:
    est = make_estimate(valid=False, mode="UNISOLATED")
    force = codec.decode(0x690, bytes(Publisher(codec).frames(est)[0].data))
    assert force["ForceY"] == pytest.approx(-9.807) and force["Valid"] == "NOT_VALID"


def test_fewer_sensors_leave_the_rest_not_fitted(codec: Codec) -> None:
    est = make_estimate(n=4, status=("OK", "FAILED", "OK", "OK"), bases=4)
    health = codec.decode(0x691, bytes(Publisher(codec).frames(est)[1].data))
    assert [health[f"Status{k}"] for k in range(9)] == ["OK", "FAILED", "OK", "OK"] + [
        "NOT_FITTED"
    ] * 5
    assert health["InEstimate"] == 0b1111


def test_status_and_mode_codes_are_the_dbc_tables(codec: Codec) -> None:
    pub = Publisher(codec)
    for k, mode in enumerate(MODE_NAMES):
        status = tuple(STATUS_NAMES[(k + j) % 6] for j in range(9))
        raw = codec.decode(
            0x691, bytes(pub.frames(make_estimate(status=status, mode=mode))[1].data), names=False
        )
        assert raw["Mode"] == codec.mode_codes[mode]
        assert [raw[f"Status{j}"] for j in range(9)] == [codec.status_codes[s] for s in status]


def test_every_estimate_flag_has_a_health_bit(codec: Codec) -> None:
    assert set(FLAG_SIGNALS) == set(FLAG_NAMES)
    pub = Publisher(codec)
    for name, signal in FLAG_SIGNALS.items():
        health = codec.decode(0x691, bytes(pub.frames(make_estimate(flags=(name,)))[1].data))
        assert {s: health[s] for s in FLAG_SIGNALS.values()} == {
            s: int(s == signal) for s in FLAG_SIGNALS.values()
        }


def test_diagnosis_reserved_codes(codec: Codec) -> None:
    pub = Publisher(codec)
    est = make_estimate(statistic=math.nan, threshold=math.nan, evidence=np.zeros(9))
    diag = codec.decode(0x692, bytes(pub.frames(est)[2].data))
    assert math.isnan(diag["Statistic"])
    assert diag["Threshold"] == "NOT_AVAILABLE" and diag["Suspect"] == "NONE"
    assert diag["SuspectEvidence"] == 0.0
    ev = np.zeros(9)
    ev[3] = 7.5
    est = make_estimate(statistic=1e300, threshold=1000.0, evidence=ev)
    diag = codec.decode(0x692, bytes(pub.frames(est)[2].data))
    assert diag["Statistic"] == math.inf  # beyond float32: infinite, not an error
    assert diag["Threshold"] == "ABOVE_MAX"
    assert diag["Suspect"] == 3 and diag["SuspectEvidence"] == "ABOVE_MAX"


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


def test_one_event_frame_per_recalibration_or_proposal(codec: Codec, plain: Any) -> None:
    events = (
        event(),
        event("mode", sensor=-1, detail="DEGRADED"),
        event("proposed", sensor=2, old=0.998, new=0.99801, confidence=1 - 3.1e-6),
        event("confirmed"),
    )
    frames = Publisher(codec).frames(make_estimate(events=events))
    assert [m.arbitration_id for m in frames] == [0x690, 0x691, 0x692, 0x693, 0x693]
    decoded = decode_all(plain, frames)
    first, second = decoded[3][1], decoded[4][1]
    assert first["Sensor"] == 6 and str(first["Reason"]) == "RECALIBRATED"
    assert first["ScaleFactor"] == struct.unpack("<f", struct.pack("<f", 1.005012345))[0]
    assert first["Change"] == pytest.approx((1.005012345 - 1.0) * 1e6, abs=1.0)
    assert first["Uncertainty"] == pytest.approx(12.3, abs=0.25)
    assert second["Sensor"] == 2 and str(second["Reason"]) == "PROPOSED"
    old = second["ScaleFactor"] / (1 + second["Change"] / 1e6)
    assert old == pytest.approx(0.998, rel=1.5e-6)  # the old value back to the Change's step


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
        event(old=1.0, new=0.5, confidence=1.5),
    )
    frames = pub.frames(make_estimate(events=events))[3:]
    got = [codec.decode(0x693, bytes(m.data)) for m in frames]
    assert (got[0]["Change"], got[0]["Uncertainty"]) == ("NOT_AVAILABLE", "NOT_AVAILABLE")
    assert (got[1]["Change"], got[1]["Uncertainty"]) == ("ABOVE_MAX", "ABOVE_MAX")
    assert (got[2]["Change"], got[2]["Uncertainty"]) == ("BELOW_MIN", "NOT_AVAILABLE")


def test_bad_estimates_raise_naming_the_field(codec: Codec) -> None:
    pub = Publisher(codec)
    with pytest.raises(PublishError, match=r"status: 10 sensors, the Health frame holds 1 to 9"):
        pub.frames(make_estimate(n=10))
    with pytest.raises(PublishError, match=r"Status2: 'BROKEN' is not in its value table"):
        pub.frames(make_estimate(status=("OK", "OK", "BROKEN") + ("OK",) * 6))
    with pytest.raises(PublishError, match=r'"Bases" value smaller than or equal to 127.*200'):
        pub.frames(make_estimate(bases=200))
    with pytest.raises(PublishError, match=r"sensor 9 outside 0\.\.8"):
        pub.frames(make_estimate(events=(event(sensor=9),)))
    with pytest.raises(PublishError, match=r'"ScaleFactor".*0\.001'):
        pub.frames(make_estimate(events=(event(new=-1.0),)))
    with pytest.raises(PublishError, match=r"specific_force: shape \(2,\)"):
        pub.frames(make_estimate(specific_force=np.zeros(2)))
    with pytest.raises(PublishError, match=r"evidence: shape \(8,\), expected \(9,\)"):
        pub.frames(make_estimate(evidence=np.zeros(8)))
    assert pub.counter == 0  # failed cycles do not advance it
    with pytest.raises(PublishError, match=r"send_timeout: 5 s outside \[0, 1\]"):
        Publisher(codec, send_timeout=5)


def test_a_database_without_the_reserved_names_is_refused(tmp_path: Path) -> None:
    text = resources.files("dbc").joinpath("accelgw.dbc").read_text(encoding="utf-8")
    path = tmp_path / "lacking.dbc"
    path.write_text(text.replace(' 7 "NOT_FITTED"', ""), encoding="utf-8")
    with pytest.raises(PublishError, match=r"Health\.Status0 .* lacks .*NOT_FITTED"):
        Publisher(Codec(path))


def test_frames_of_a_real_pipeline(codec: Codec, plain: Any) -> None:
    array = SensorArray.preset("seed-9")
    flight = Scenario(array, seed=3, duration=1.0)
    pipe = Pipeline(array, flight.scale_factors)
    pub = Publisher(codec)
    for k in range(5):
        frames = pub.frames(pipe.step(flight.t[k], flight.raw[k], flight.present[k]))
        decoded = dict(decode_all(plain, frames))
        assert str(decoded["SpecificForce"]["Valid"]) == "VALID"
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
    frames = pub.frames(rejected)
    force = codec.decode(0x690, bytes(frames[0].data))
    health = codec.decode(0x691, bytes(frames[1].data))
    assert force["ForceX"] == "INVALID" and force["Valid"] == "NOT_VALID"
    assert health["FlagTimeOrder"] == 1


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
        assert pub.publish(est) == 4 and pub.sent == 4
        got = [rx.recv(timeout=1.0) for _ in range(4)]
        assert rx.recv(timeout=0.0) is None
        assert all(m is not None for m in got)
        names = [name for name, _ in decode_all(plain, [m for m in got if m is not None])]
        assert names == ["SpecificForce", "Health", "Diagnosis", "ScaleFactorEvent"]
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
        assert pub.send_errors == 12 and pub.sent == 0
        warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warnings) == 2  # the 1st and the 10th failure, not all 12
        assert "Transmit buffer full" in warnings[0] and "(1 failures" in warnings[0]
        monkeypatch.undo()
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="gateway.publisher"):
            assert pub.publish(make_estimate()) == 3
        assert any("after 12 failed frames" in r.getMessage() for r in caplog.records)
        assert [rx.recv(timeout=1.0) is not None for _ in range(3)] == [True] * 3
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
        assert pub.publish(make_estimate()) == 3
    finally:
        tx.shutdown()


def test_publish_without_a_bus(codec: Codec) -> None:
    with pytest.raises(PublishError, match="bus: the publisher has none"):
        Publisher(codec).publish(make_estimate())
