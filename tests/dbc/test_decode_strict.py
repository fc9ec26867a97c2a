"""Decoding is as strict as encoding (issue 12 item 9), property-tested over whole ranges."""

from __future__ import annotations

import contextlib
import math
import struct
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc import Codec, DbcError, DecodeError, DecodeValueError, EncodeError

# at least 400 examples; more when a longer hypothesis profile is loaded (a fuzz run)
SETTINGS = settings(
    max_examples=max(400, settings.default.max_examples),
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

CODEC = Codec()


def forge(name: str, **raw: int | float) -> bytes:
    """A payload with the given raw values (others 0, ScaleFactor 1.0), past every check."""
    message = CODEC.message(name)
    values: dict[str, int | float] = {s.name: 0 for s in message.signals}
    values["ScaleFactor"] = 1.0
    values.update(raw)
    return bytes(message.encode(values, scaling=False, strict=False, padding=False))


@pytest.mark.parametrize(
    ("raw", "pattern"),
    [
        ({"ScaleFactor": math.nan}, r"ScaleFactorEvent .*ScaleFactor: nan is not finite.*0\.001"),
        ({"ScaleFactor": math.inf}, r"ScaleFactorEvent .*ScaleFactor: inf is not finite.*1000"),
        ({"ScaleFactor": -5.0}, r"ScaleFactorEvent .*ScaleFactor: -5\.0 is outside .*0\.001, 1000"),
        ({"Reason": 15}, r"ScaleFactorEvent .*Reason: 15 is outside its limits \[0, \d\].*table"),
    ],
)
def test_decode_refuses_what_encode_refuses(raw: dict[str, float], pattern: str) -> None:
    fid = CODEC.frame_id("ScaleFactorEvent")
    data = forge("ScaleFactorEvent", **raw)
    with pytest.raises(DecodeValueError, match=pattern) as caught:
        CODEC.decode(fid, data)
    assert isinstance(caught.value, DecodeError) and isinstance(caught.value, DbcError)
    # strict=False shows the frame as it is
    assert set(CODEC.decode(fid, data, strict=False)) >= set(raw)


def test_decode_refuses_codes_outside_limits_and_tables() -> None:
    health = CODEC.frame_id("Health")
    with pytest.raises(DecodeValueError, match=r"Health .*Status4: 6 is outside .*\[0, 5\]"):
        CODEC.decode(health, forge("Health", Status4=6))
    assert CODEC.decode(health, forge("Health", Status4=7))["Status4"] == "NOT_FITTED"
    diagnosis = CODEC.frame_id("Diagnosis")
    with pytest.raises(DecodeValueError, match=r"Suspect: 9 is outside"):
        CODEC.decode(diagnosis, forge("Diagnosis", Suspect=9))
    assert CODEC.decode(diagnosis, forge("Diagnosis", Suspect=15))["Suspect"] == "NONE"
    # the unbounded float32 statistic may be anything, NaN included
    nan = forge("Diagnosis", Statistic=math.nan)
    assert math.isnan(float(CODEC.decode(diagnosis, nan)["Statistic"]))


def test_integer_signals_take_integers_only() -> None:
    values: dict[str, int | float | str] = {
        "Counter": 0,
        "Sensor": 6.5,
        "Reason": "MANUAL",
        "ScaleFactor": 1.0,
        "Uncertainty": 0,
    }
    with pytest.raises(EncodeError, match=r"ScaleFactorEvent\.Sensor: 6\.5 is not an integer"):
        CODEC.encode("ScaleFactorEvent", values)
    data = CODEC.encode("ScaleFactorEvent", {**values, "Sensor": 6.0})
    assert CODEC.decode(CODEC.frame_id("ScaleFactorEvent"), data)["Sensor"] == 6
    # a scaled signal rounds to its step, as always
    assert CODEC.decode(CODEC.frame_id("ScaleFactorEvent"), data)["Uncertainty"] == 0


# -- properties -----------------------------------------------------------------------------

IDS = [m.frame_id for m in CODEC.database.messages]


def same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@SETTINGS
@given(st.sampled_from(IDS), st.binary(min_size=0, max_size=10))
def test_random_payloads_decode_or_raise_inside_the_tree(frame_id: int, data: bytes) -> None:
    try:
        decoded = CODEC.decode(frame_id, data)
    except DecodeError:
        return
    # whatever decode accepts, encode accepts, and it means the same
    name = CODEC.database.get_message_by_frame_id(frame_id).name
    again = CODEC.encode(name, {k: v for k, v in decoded.items() if k != "CRC"})
    back = CODEC.decode(frame_id, again)
    for key, value in decoded.items():
        if key != "CRC":
            assert same(back[key], value), (name, key, value, back[key])


def signal_values(sig: Any) -> st.SearchStrategy[int | float | str]:
    """Any value a signal may carry: a number within its limits, or a name of its table."""
    names = [str(n) for n in (sig.choices or {}).values()]
    if sig.is_float:
        if sig.minimum is None and sig.maximum is None:
            numbers: st.SearchStrategy[Any] = st.floats(width=32)
        else:
            numbers = st.floats(float(sig.minimum), float(sig.maximum))
    else:
        low = math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9)
        high = math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9)
        codes = set((sig.choices or {}).keys())
        raws = st.integers(low, high).filter(lambda r: r not in codes)
        if sig.scale == 1 and sig.offset == 0:
            numbers = raws
        else:
            numbers = st.floats(float(sig.minimum), float(sig.maximum))
    return st.one_of(numbers, st.sampled_from(names)) if names else numbers


@pytest.mark.slow
@SETTINGS
@given(st.data())
def test_every_value_within_range_round_trips(data: st.DataObject) -> None:
    message = data.draw(st.sampled_from(CODEC.database.messages))
    values = {
        sig.name: data.draw(signal_values(sig), label=sig.name)
        for sig in message.signals
        if sig.name != "CRC"
    }
    back = CODEC.decode(message.frame_id, CODEC.encode(message.name, values))
    for sig in message.signals:
        if sig.name == "CRC":
            continue
        sent, got = values[sig.name], back[sig.name]
        if isinstance(sent, str):
            assert got == sent
        elif sig.is_float:
            expect = struct.unpack("<f", struct.pack("<f", sent))[0]
            assert same(float(got), expect)
        else:
            assert isinstance(got, int | float) and not isinstance(got, str)
            assert abs(got - sent) <= sig.scale / 2 + 1e-9, (message.name, sig.name, sent, got)


@pytest.mark.slow
@SETTINGS
@given(
    st.sampled_from([m.name for m in CODEC.database.messages]),
    st.dictionaries(
        st.text(max_size=12),
        st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=12)),
        max_size=8,
    ),
)
def test_random_values_encode_or_raise_inside_the_tree(name: str, values: dict[str, Any]) -> None:
    with contextlib.suppress(EncodeError):
        CODEC.encode(name, values)


@pytest.mark.slow
@SETTINGS
@given(st.data())
def test_encode_is_bit_exact_with_cantools(data: st.DataObject) -> None:
    """The codec packs the gateway's messages itself; the bytes are cantools' own."""
    message = data.draw(st.sampled_from(CODEC.database.messages))
    assert message.name in CODEC._packed  # the precomputed path is the one under test
    values = {
        sig.name: data.draw(signal_values(sig), label=sig.name)
        for sig in message.signals
        if sig.name != "CRC"
    }
    ours = CODEC.encode(message.name, values)
    theirs = message.encode({**values, "CRC": ours[0]}, strict=True)
    assert ours == bytes(theirs)
