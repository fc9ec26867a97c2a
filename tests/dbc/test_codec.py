"""The gateway's DBC and its codec: round trips, value tables, strictness, frame IDs."""

from __future__ import annotations

import math
import struct
from importlib import resources
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest

from dbc import (
    FORCE_AXES,
    Codec,
    DatabaseError,
    DbcError,
    DecodeError,
    EncodeError,
    UnknownMessageError,
    canopen_conflict,
)
from fdir import estimate

SEED = 20261212


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


def dbc_text() -> str:
    return resources.files("dbc").joinpath("accelgw.dbc").read_text(encoding="utf-8")


# -- round trips ----------------------------------------------------------------------------


def raw_limits(sig: Any) -> tuple[int, int]:
    """The raw integer range of a signal's bit field."""
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def integral(sig: Any) -> bool:
    """A signal counting in whole steps of 1 (encode refuses fractions)."""
    return not sig.is_float and sig.scale == 1 and sig.offset == 0


def value_sets(sig: Any, rng: np.random.Generator) -> list[int | float | str]:
    """Values to try for one signal: both limits, random values inside, every name."""
    out: list[int | float | str] = []
    if sig.is_float:
        low = -1e6 if sig.minimum is None else sig.minimum
        high = 1e6 if sig.maximum is None else sig.maximum
        out += [float(low), float(high)]
        out += [float(v) for v in rng.uniform(low, high, 6)]
        if sig.minimum is None and sig.maximum is None:
            out += [math.nan, math.inf, -math.inf, 0.0]
    else:
        # physical = raw * scale + offset; the limits are the raw codes inside [min, max]
        rlo, rhi = raw_limits(sig)
        lo = max(rlo, math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9))
        hi = min(rhi, math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9))
        raws = [lo, hi, *rng.integers(lo, hi, 6, endpoint=True).tolist()]
        raws = [r for r in raws if r not in (sig.choices or {})]
        out += [r * sig.scale + sig.offset for r in raws]
        # a value a fraction of a step away must come back within half a step
        if not integral(sig):
            out += [
                float(
                    np.clip(r * sig.scale + sig.offset + 0.3 * sig.scale, sig.minimum, sig.maximum)
                )
                for r in raws[:3]
            ]
    out += [str(name) for name in (sig.choices or {}).values()]
    return out


def test_every_message_round_trips_within_resolution(codec: Codec) -> None:
    rng = np.random.default_rng(SEED)
    assert len(codec.database.messages) >= 7
    for message in codec.database.messages:
        assert codec.is_protected(message.name)  # every gateway frame carries CRC and counter
        candidates = {s.name: value_sets(s, rng) for s in message.signals if s.name != "CRC"}
        rounds = max(len(v) for v in candidates.values())
        for k in range(rounds):
            values = {
                name: vals[(k * 7 + i) % len(vals)]
                for i, (name, vals) in enumerate(candidates.items())
            }
            data = codec.encode(message.name, values)
            assert len(data) == message.length
            # cantools' strict path agrees, given the CRC the codec computed
            assert data == message.encode({**values, "CRC": data[0]}, strict=True)
            back = codec.decode(message.frame_id, data)
            assert set(back) == set(values) | {"CRC"}
            for sig in message.signals:
                if sig.name == "CRC":
                    continue
                sent, got = values[sig.name], back[sig.name]
                where = f"{message.name}.{sig.name} sent {sent!r} got {got!r}"
                if isinstance(sent, str):
                    assert got == sent, where
                elif sig.is_float:
                    expect = struct.unpack("<f", struct.pack("<f", sent))[0]
                    assert isinstance(got, float), where
                    assert (math.isnan(expect) and math.isnan(got)) or got == expect, where
                else:
                    assert isinstance(got, int | float), where
                    assert abs(got - sent) <= sig.scale / 2 + 1e-9, where


def test_round_trip_through_plain_cantools_agrees(codec: Codec) -> None:
    plain = cantools.database.load_string(dbc_text(), database_format="dbc")
    values: dict[str, int | float | str] = {
        "ForceX": 9.80665,
        "DeltaVelocityX": "BELOW_MIN",
        "Valid": 1,
        "Counter": 5,
    }
    data = codec.encode("SpecificForceX", values)
    assert data == plain.get_message_by_name("SpecificForceX").encode({**values, "CRC": data[0]})
    decoded = plain.decode_message(0x690, data)
    assert decoded["ForceX"] == pytest.approx(9.80665, abs=2.5e-5)
    assert str(decoded["DeltaVelocityX"]) == "BELOW_MIN"


# -- the file itself ------------------------------------------------------------------------


def test_packaged_file_and_default_codec_hold_the_same_database(codec: Codec) -> None:
    path = Path(str(resources.files("dbc").joinpath("accelgw.dbc")))
    from_path = Codec(path)
    assert from_path.names == codec.names
    for name in codec.names:
        a, b = codec.message(name), from_path.message(name)
        assert (a.frame_id, a.length, [s.name for s in a.signals]) == (
            b.frame_id,
            b.length,
            [s.name for s in b.signals],
        )


def test_every_message_and_signal_has_a_comment(codec: Codec) -> None:
    for message in codec.database.messages:
        assert message.comment and len(message.comment) > 20, message.name
        assert message.senders == ["AccelGw"], message.name
        for sig in message.signals:
            assert sig.comment and len(sig.comment) > 10, f"{message.name}.{sig.name}"


def test_physical_signals_have_units_and_byte_order_is_little_endian(codec: Codec) -> None:
    with_units = {
        **{(f"SpecificForce{a}", f"Force{a}"): "m/s^2" for a in "XYZ"},
        **{(f"SpecificForce{a}", f"DeltaVelocity{a}"): "m/s" for a in "XYZ"},
        ("ScaleFactorEvent", "ScaleFactor"): "raw/(m/s^2)",
        ("ScaleFactorOld", "OldScaleFactor"): "raw/(m/s^2)",
        ("ScaleFactorEvent", "Uncertainty"): "ppm",
    }
    for (msg, sig), unit in with_units.items():
        assert codec.signal(msg, sig).unit == unit
    for message in codec.database.messages:
        for sig in message.signals:
            assert sig.byte_order == "little_endian"  # as CANopen's PDOs


def test_periods_and_classic_frames(codec: Codec) -> None:
    for name in (*FORCE_AXES, "Health", "Diagnosis"):
        assert codec.message(name).cycle_time == 5  # one per sample at the default 200 Hz
    for name in ("ScaleFactorEvent", "ScaleFactorOld"):
        assert codec.message(name).cycle_time is None  # sent on events
    for message in codec.database.messages:
        assert message.length == 8
        assert not message.is_fd


def test_force_resolution_and_range_meet_the_requirement(codec: Codec) -> None:
    """Quantisation adds at most 1 % to the estimate's noise, over at least +-80 m/s^2.

    A navigation-grade sensor (2e-4 m/s^2) in each of nine: the estimate's noise per axis is
    sigma sqrt(trace((H^T H)^-1) / 3); the quantisation noise of a step q is q / sqrt(12).
    """
    from fdir import SensorArray

    for name in ("seed-9", "opt-9"):
        H = SensorArray.preset(name).H
        assert H.shape == (9, 3)
        estimate_noise = 2e-4 * math.sqrt(np.trace(np.linalg.inv(H.T @ H)) / 3)
        for axis in "XYZ":
            sig = codec.signal(f"SpecificForce{axis}", f"Force{axis}")
            quantisation = sig.scale / math.sqrt(12)
            growth = math.sqrt(1 + (quantisation / estimate_noise) ** 2) - 1
            assert growth <= 0.01, (name, axis, growth)
            assert sig.maximum >= 80 and sig.minimum <= -80
    # the values docs/messages.md states
    sig = codec.signal("SpecificForceX", "ForceX")
    assert sig.scale == 5e-5 and sig.maximum == pytest.approx(419.4303)


# -- value tables ---------------------------------------------------------------------------


def test_status_and_mode_tables_are_the_health_model(codec: Codec) -> None:
    status = codec.status_codes
    for k, name in enumerate(estimate.STATUS_NAMES):
        assert status[name] == k
    extra = {n: c for n, c in status.items() if n not in estimate.STATUS_NAMES}
    assert extra == {"NOT_FITTED": 7}  # the gateway's own code for a sensor the layout lacks
    assert codec.mode_codes == {name: k for k, name in enumerate(estimate.MODE_NAMES)}
    for k in range(9):
        assert codec.choices("Health", f"Status{k}") == status


def test_reason_table(codec: Codec) -> None:
    assert codec.reason_codes == {
        "RECALIBRATED": 0,
        "MANUAL": 1,
        "PROPOSED": 2,
        "CONTINUOUS": 3,
        "WRITE_REFUSED": 4,
        "WRITE_UNKNOWN": 5,
        "HELD": 6,
    }
    assert codec.choices("ScaleFactorOld", "Reason") == codec.reason_codes


def test_decoded_names_match_the_tables(codec: Codec) -> None:
    values: dict[str, int | float | str] = {s: 0 for s in codec.signal_names("Health")}
    del values["CRC"]
    values.update({f"Status{k}": estimate.STATUS_NAMES[k % 6] for k in range(9)})
    values["Mode"] = "UNISOLATED"
    data = codec.encode("Health", values)
    back = codec.decode(codec.frame_id("Health"), data)
    assert [back[f"Status{k}"] for k in range(9)] == [
        estimate.STATUS_NAMES[k % 6] for k in range(9)
    ]
    raw = codec.decode(codec.frame_id("Health"), data, names=False)
    assert raw["Mode"] == 2
    assert [raw[f"Status{k}"] for k in range(9)] == [k % 6 for k in range(9)]


# -- strict encoding ------------------------------------------------------------------------


def force(axis: str = "X", **over: int | float | str) -> dict[str, int | float | str]:
    """The values of a SpecificForce<axis> frame."""
    values: dict[str, int | float | str] = {
        f"Force{axis}": 0.0,
        f"DeltaVelocity{axis}": 0.0,
        "Valid": 1,
        "Counter": 0,
    }
    values.update(over)
    return values


def scale_event(**over: int | float | str) -> dict[str, int | float | str]:
    values: dict[str, int | float | str] = {
        "Counter": 0,
        "Sensor": 0,
        "Reason": "RECALIBRATED",
        "ScaleFactor": 1.0,
        "Uncertainty": 0,
    }
    values.update(over)
    return values


def test_out_of_range_names_signal_message_value_and_limit(codec: Codec) -> None:
    with pytest.raises(EncodeError) as caught:
        codec.encode("SpecificForceY", force("Y", ForceY=600.0))
    text = str(caught.value)
    for part in ("ForceY", "SpecificForceY", "600", "419.4303"):
        assert part in text
    assert isinstance(caught.value, ValueError) and isinstance(caught.value, DbcError)
    with pytest.raises(EncodeError, match=r'"Counter".*greater than or equal to 0.*-1'):
        codec.encode("SpecificForceX", force(Counter=-1))
    with pytest.raises(EncodeError, match=r'"Counter".*smaller than or equal to 15.*16'):
        codec.encode("SpecificForceX", force(Counter=16))
    with pytest.raises(EncodeError, match=r'"ScaleFactor".*0\.001.*ScaleFactorEvent'):
        codec.encode("ScaleFactorEvent", scale_event(ScaleFactor=0.0))


def test_just_inside_the_limit_encodes_and_just_outside_does_not(codec: Codec) -> None:
    codec.encode("SpecificForceX", force(ForceX=419.4303))
    codec.encode("SpecificForceX", force(ForceX=-419.4303))
    # numbers that would round onto the codes ABOVE_MAX, BELOW_MIN and INVALID
    for value, name in (
        (419.43035, "ABOVE_MAX"),
        (-419.43035, "BELOW_MIN"),
        (-419.4304, "INVALID"),
    ):
        raw = codec.signal("SpecificForceX", "ForceX").choices
        assert name in map(str, raw.values())
        with pytest.raises(EncodeError, match=rf'"ForceX".*419\.4303.*but got {value}'):
            codec.encode("SpecificForceX", force(ForceX=value))


def test_names_not_numbers_and_bad_signals_are_refused(codec: Codec) -> None:
    health: dict[str, int | float | str] = {
        s: 0 for s in codec.signal_names("Health") if s != "CRC"
    }
    with pytest.raises(EncodeError, match=r"Health\.Status3: 'BROKEN' is not in its value table"):
        codec.encode("Health", {**health, "Status3": "BROKEN"})
    with pytest.raises(EncodeError, match=r"Health\.InEstimate: 'many' .*no value table"):
        codec.encode("Health", {**health, "InEstimate": "many"})
    with pytest.raises(EncodeError, match=r"SpecificForceX\.ForceX: nan is not finite.*INVALID"):
        codec.encode("SpecificForceX", force(ForceX=math.nan))
    with pytest.raises(EncodeError, match=r"Health\.Counter: inf is not finite"):
        codec.encode("Health", {**health, "Counter": math.inf})
    with pytest.raises(EncodeError, match=r"SpecificForceX: missing signal\(s\) Counter"):
        codec.encode("SpecificForceX", {k: v for k, v in force().items() if k != "Counter"})
    with pytest.raises(EncodeError, match=r"no signal\(s\) 'Speed'"):
        codec.encode("SpecificForceX", {**force(), "Speed": 1.0})
    with pytest.raises(EncodeError, match=r"Diagnosis\.Statistic: 1e\+39 exceeds the float32"):
        codec.encode(
            "Diagnosis",
            {"Statistic": 1e39, "Threshold": 1, "Suspect": 0, "SuspectEvidence": 0, "Counter": 0},
        )
    with pytest.raises(EncodeError, match=r"ScaleFactorEvent\.ScaleFactor: nan is not finite"):
        codec.encode("ScaleFactorEvent", scale_event(ScaleFactor=math.nan))
    with pytest.raises(EncodeError, match=r"Health: CRC is computed by the codec"):
        codec.encode("Health", {**health, "CRC": 0})


def test_numpy_scalars_encode_like_python_numbers(codec: Codec) -> None:
    a = codec.encode("SpecificForceX", force(ForceX=np.float64(1.5), Counter=np.int64(3)))
    b = codec.encode("SpecificForceX", force(ForceX=1.5, Counter=3))
    assert a == b


# -- decoding -------------------------------------------------------------------------------


def test_unknown_frame_id_and_bad_length(codec: Codec) -> None:
    with pytest.raises(UnknownMessageError, match=r"frame ID 0x123 is not in .*0x690"):
        codec.decode(0x123, bytes(8))
    with pytest.raises(DecodeError, match=r"Health \(0x693\): 7 data bytes, expected 8"):
        codec.decode(0x693, bytes(7))
    with pytest.raises(DecodeError, match=r"9 data bytes"):
        codec.decode(0x693, bytes(9))


def test_unknown_message_name(codec: Codec) -> None:
    with pytest.raises(UnknownMessageError, match=r"message: 'Speed' is not in .*Health"):
        codec.frame_id("Speed")
    with pytest.raises(UnknownMessageError, match=r"Health has no signal 'Speed'"):
        codec.signal("Health", "Speed")


# -- frame IDs against CANopen --------------------------------------------------------------


def canopen_ids() -> set[int]:
    """Every COB-ID of CANopen's pre-defined connection set and CiA 301's restricted ranges."""
    ids = {0x000, 0x080, 0x100}  # NMT, SYNC, TIME
    for base in (
        0x080,
        0x180,
        0x200,
        0x280,
        0x300,
        0x380,
        0x400,
        0x480,
        0x500,
        0x580,
        0x600,
        0x700,
    ):
        ids.update(base + node for node in range(1, 128))
    for low, high in ((0x001, 0x07F), (0x101, 0x180), (0x6E0, 0x6FF), (0x780, 0x7FF)):
        ids.update(range(low, high + 1))
    return ids


def test_frame_ids_never_collide_with_canopen(codec: Codec) -> None:
    taken = canopen_ids()
    for message in codec.database.messages:
        assert not message.is_extended_frame
        assert message.frame_id not in taken, message.name
    # the accelerometer nodes' own IDs in particular
    own = {0x080} | {b + n for b in (0x180, 0x580, 0x600, 0x700) for n in range(1, 10)}
    assert not own & {m.frame_id for m in codec.database.messages}


def test_canopen_conflict_agrees_with_the_enumeration() -> None:
    taken = canopen_ids()
    for frame_id in range(0x800):
        assert (canopen_conflict(frame_id) is not None) == (frame_id in taken), hex(frame_id)
    assert canopen_conflict(0x185) == "TPDO1 of node 5 (0x185)"
    assert canopen_conflict(0x080) == "SYNC (0x080)"
    assert canopen_conflict(0x185, is_extended=True) is None


def write_variant(tmp_path: Path, old: str, new: str) -> Path:
    text = dbc_text()
    assert old in text
    path = tmp_path / "variant.dbc"
    path.write_text(text.replace(old, new), encoding="utf-8")
    return path


def test_a_database_with_a_canopen_id_is_refused(tmp_path: Path) -> None:
    path = write_variant(tmp_path, " 1683 ", " 389 ")  # Health at 0x185
    with pytest.raises(DatabaseError, match=r"'Health'.*0x185.*TPDO1 of node 5"):
        Codec(path)
    assert Codec(path, check_ids=False).frame_id("Health") == 0x185


def test_unreadable_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(DatabaseError, match="cannot load"):
        Codec(tmp_path / "missing.dbc")
    broken = tmp_path / "broken.dbc"
    broken.write_text('BO_ 1680 F: 8 AccelGw\n SG_ X : 0|80@1+ (1,0) [0|1] "" Vector__XXX\n')
    with pytest.raises(DatabaseError, match=r"cannot load.*does not fit"):
        Codec(broken)
    garbage = tmp_path / "garbage.dbc"
    garbage.write_text("not a dbc {")
    with pytest.raises(DatabaseError, match=r"cannot load.*syntax"):
        Codec(garbage)


def test_a_frame_longer_than_classic_can_is_refused(tmp_path: Path) -> None:
    path = write_variant(tmp_path, "BO_ 1684 Diagnosis: 8", "BO_ 1684 Diagnosis: 12")
    with pytest.raises(DatabaseError, match=r"'Diagnosis'.*12 bytes"):
        Codec(path)


def test_force_quantisation_is_small_against_the_estimate_noise(codec: Codec) -> None:
    # seed-9 with 2e-4 m/s^2 per sensor: WLS noise per axis sigma sqrt(diag((H^T H)^-1))
    from fdir import SensorArray

    H = SensorArray.preset("seed-9").H
    sigma = float(np.sqrt(np.diag(2e-4**2 * np.linalg.inv(H.T @ H))).max())
    rng = np.random.default_rng(SEED)
    q = codec.signal("SpecificForceX", "ForceX").scale
    truth = 9.80665 + 0.37 * q  # between two codes
    samples = truth + sigma * rng.standard_normal(5000)
    fid = codec.frame_id("SpecificForceX")
    back = np.array(
        [
            codec.decode(fid, codec.encode("SpecificForceX", force(ForceX=float(v))))["ForceX"]
            for v in samples
        ]
    )
    assert np.abs(back - samples).max() <= q / 2 + 1e-12
    # the noise grows as sqrt(sigma^2 + q^2/12): under 1 % (0.74 % computed)
    assert np.std(back - truth) / np.std(samples - truth) < 1.015
    # dithered by that noise, the quantisation leaves the mean unbiased (q/sqrt(12 N) ~ 2e-7)
    assert abs(back.mean() - samples.mean()) < 2e-6
