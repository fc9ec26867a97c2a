"""E2E protection: CRC-8H2F against its check values, the counter, the receiver's verdicts."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import Codec, DatabaseError, E2EChecker, E2EStatus, crc8h2f, frame_crc
from dbc.crc import CRC8H2F_CHECK, crc8

CODEC = Codec()

# AUTOSAR's CRC library specification lists these results for both polynomials
CHECK_VECTORS = [
    ("00000000", 0x12, 0x59),
    ("F20183", 0xC2, 0x37),
    ("0FAA0055", 0xC6, 0x79),
    ("00FF5511", 0x77, 0xB8),
    ("332255AABBCCDDEEFF", 0x11, 0xCB),
    ("926B55", 0x33, 0x8C),
    ("FFFFFFFF", 0x6C, 0x74),
]


def test_crc8h2f_and_sae_j1850_check_values() -> None:
    assert crc8h2f(b"123456789") == CRC8H2F_CHECK == 0xDF
    assert crc8(b"123456789", 0x2F, 0xFF, 0xFF) == 0xDF
    assert crc8(b"123456789", 0x1D, 0xFF, 0xFF) == 0x4B  # CRC-8/SAE-J1850
    for text, h2f, j1850 in CHECK_VECTORS:
        data = bytes.fromhex(text)
        assert crc8h2f(data) == h2f, text
        assert crc8(data, 0x1D, 0xFF, 0xFF) == j1850, text


@settings(max_examples=max(200, settings.default.max_examples), derandomize=True, deadline=None)
@given(st.binary(max_size=16))
def test_the_table_agrees_with_the_bitwise_reference(data: bytes) -> None:
    assert crc8h2f(data) == crc8(data, 0x2F, 0xFF, 0xFF)


def health(counter: int, status: str = "OK") -> bytes:
    values: dict[str, int | float | str] = {
        s: 0 for s in CODEC.signal_names("Health") if s != "CRC"
    }
    values.update({"Counter": counter, "Status0": status})
    return CODEC.encode("Health", values)


def test_every_encoded_frame_carries_its_crc() -> None:
    fid = CODEC.frame_id("Health")
    for counter in range(16):
        data = health(counter)
        assert data[0] == frame_crc(fid, data)
        assert data[1] & 0x0F == counter
    # the data ID is part of the CRC: the same payload under another ID is not valid there
    data = health(3)
    assert frame_crc(CODEC.frame_id("Diagnosis"), data) != data[0]


def test_checker_classifies_ok_repeated_lost_and_corrupted() -> None:
    checker = E2EChecker(CODEC)
    fid = CODEC.frame_id("Health")
    verdicts = []
    for counter in (14, 15, 0, 0, 3):  # wraps 15 -> 0, repeats 0, loses 1 and 2
        result = checker.check(fid, health(counter))
        assert result is not None
        verdicts.append((result.status, result.lost))
    assert verdicts == [
        (E2EStatus.OK, 0),
        (E2EStatus.OK, 0),
        (E2EStatus.OK, 0),
        (E2EStatus.REPEATED, 0),
        (E2EStatus.LOST, 2),
    ]
    bad = bytearray(health(4))
    bad[5] ^= 0x10
    result = checker.check(fid, bytes(bad))
    assert result is not None and result.status is E2EStatus.CORRUPTED and not result.usable
    # a corrupted frame does not move the counter: 4 is still the next one
    good = checker.check(fid, health(4))
    assert good is not None and good.status is E2EStatus.OK and good.usable
    short = checker.check(fid, health(5)[:7])
    assert short is not None and short.status is E2EStatus.CORRUPTED
    assert checker.counts["Health"] == {
        E2EStatus.OK: 4,
        E2EStatus.REPEATED: 1,
        E2EStatus.LOST: 1,
        E2EStatus.CORRUPTED: 2,
    }
    assert checker.lost_frames["Health"] == 2
    # another message keeps its own counter; a foreign frame is not judged
    first = checker.check(CODEC.frame_id("Diagnosis"), bytes(8))
    assert first is not None and first.status is E2EStatus.CORRUPTED
    assert checker.check(0x181, bytes(6)) is None
    checker.reset()
    again = checker.check(fid, health(11))
    assert again is not None and again.status is E2EStatus.OK


def test_every_single_and_double_bit_error_is_detected() -> None:
    checker = E2EChecker(CODEC)
    fid = CODEC.frame_id("Health")
    data = health(7, "FAILED")
    for i in range(64):
        for j in range(i, 64):
            bad = bytearray(data)
            bad[i // 8] ^= 1 << (i % 8)
            if j != i:
                bad[j // 8] ^= 1 << (j % 8)
            result = checker.check(fid, bytes(bad))
            assert result is not None and result.status is E2EStatus.CORRUPTED, (i, j)


def test_a_crc_out_of_place_is_refused(tmp_path: Path) -> None:
    text = (Path(__file__).parents[2] / "dbc" / "accelgw.dbc").read_text(encoding="utf-8")
    old = ' SG_ CRC : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n SG_ Counter : 8|4@1+'
    assert old in text
    moved = text.replace(
        old, ' SG_ CRC : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n SG_ Counter : 8|3@1+', 1
    )
    path = tmp_path / "moved.dbc"
    path.write_text(moved, encoding="utf-8")
    with pytest.raises(DatabaseError, match=r"'SpecificForceX'.*Counter at bits 8\|4"):
        Codec(path)


@settings(max_examples=max(200, settings.default.max_examples), derandomize=True, deadline=None)
@given(st.lists(st.one_of(st.integers(1, 15), st.just(0), st.just(-1)), max_size=60))
def test_checker_against_a_model_of_the_channel(steps: list[int]) -> None:
    """Each step: n > 0 frames on (n - 1 lost), 0 the same frame again, -1 a corrupted one."""
    checker = E2EChecker(CODEC)
    fid = CODEC.frame_id("Health")
    counter = 0
    first = checker.check(fid, health(counter))
    assert first is not None and first.status is E2EStatus.OK
    lost = 0
    for step in steps:
        if step < 0:
            bad = bytearray(health((counter + 1) % 16))
            bad[7] ^= 0x80
            expect, frame = (E2EStatus.CORRUPTED, 0), bytes(bad)
        else:
            counter = (counter + step) % 16
            frame = health(counter)
            if step == 0:
                expect = (E2EStatus.REPEATED, 0)
            elif step == 1:
                expect = (E2EStatus.OK, 0)
            else:
                expect = (E2EStatus.LOST, step - 1)
                lost += step - 1
        result = checker.check(fid, frame)
        assert result is not None and (result.status, result.lost) == expect
    summary = checker.summary()["Health"]
    assert summary["lost_frames"] == lost
    assert summary["ok"] == 1 + steps.count(1)
    assert summary["corrupted"] == steps.count(-1)
    assert summary["repeated"] == steps.count(0)
    assert sum(summary[s.value] for s in E2EStatus) == len(steps) + 1
