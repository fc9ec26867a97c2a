"""`Codec.packer`: a message's payload from a sequence of values, without a dictionary.

Its per-signal short paths must give what the general path (`checked`, then `bits`) gives,
and refuse what it refuses, for any value of any type.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc import Codec, DbcError, EncodeError
from dbc.crc import FrameCrc, frame_crc

CODEC = Codec()
SETTINGS = settings(
    max_examples=max(400, settings.default.max_examples),
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
NAMES = sorted(m.name for m in CODEC.database.messages)


def _reference(name: str, values: list[Any]) -> bytes:
    """The general path, signal by signal, and the CRC from `frame_crc`."""
    message = CODEC.message(name)
    specs = [sp for sp in CODEC._spec(name)[1] if sp.name in CODEC.packer(name).signals]
    word = 0
    for sp, value in zip(specs, values, strict=True):
        word |= sp.bits(sp.checked(value))
    payload = bytearray(word.to_bytes(message.length, "little"))
    if CODEC.is_protected(name):
        payload[0] = frame_crc(message.frame_id, payload, message.is_extended_frame)
    return bytes(payload)


def _any_value(sig: Any) -> st.SearchStrategy[Any]:
    """Values a caller might give: in range, at and beyond the limits, table names, odd types."""
    low, high = float(sig.minimum or -1e6), float(sig.maximum or 1e6)
    names = [str(v) for v in (sig.choices or {}).values()]
    scale = float(sig.scale)
    return st.one_of(
        st.floats(low, high),
        st.integers(int(low) - 2, int(high) + 2),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([low, high, low - scale, high + scale, -0.0]),
        st.sampled_from(names or ["NO_SUCH_NAME"]),
        st.sampled_from([True, False, None, np.float64(0.5), np.int64(1), "x"]),
    )


@pytest.mark.slow
@SETTINGS
@given(st.data())
def test_the_packer_equals_the_general_path_refusals_included(data: st.DataObject) -> None:
    name = data.draw(st.sampled_from(NAMES))
    packer = CODEC.packer(name)
    sigs = {s.name: s for s in CODEC.message(name).signals}
    values = [data.draw(_any_value(sigs[s]), label=s) for s in packer.signals]
    try:
        expected: bytes | str = _reference(name, values)
    except EncodeError as error:
        expected = str(error)
    try:
        got: bytes | str = packer(values)
    except EncodeError as error:
        got = str(error)
    assert got == expected


def test_the_packer_refuses_a_wrong_count_and_names_the_signals() -> None:
    packer = CODEC.packer("Health")
    with pytest.raises(EncodeError, match=r"^Health: 2 values, expected \d+ \(Counter, "):
        packer([0, 1])


def test_a_message_the_codec_does_not_pack_is_named() -> None:
    with pytest.raises(DbcError, match="NoSuchMessage"):
        CODEC.packer("NoSuchMessage")


@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
@settings(max_examples=300, derandomize=True, deadline=None)
def test_frame_crc_with_its_id_precomputed_is_frame_crc(frame_id: int, payload: bytes) -> None:
    assert FrameCrc(frame_id)(payload) == frame_crc(frame_id, payload)
    assert FrameCrc(frame_id << 18, True)(payload) == frame_crc(frame_id << 18, payload, True)
