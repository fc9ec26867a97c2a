"""The SDO scale-factor store against simulated nodes: write, verify, store, refuse, time out."""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers import device_profile as P
from drivers.calibration import Calibration
from drivers.errors import (
    DeviceError,
    DeviceTimeoutError,
    DriverConfigError,
    SdoAbortError,
    VerificationError,
)
from drivers.sdo_store import SdoScaleStore, abort_meaning
from drivers.simulated_node import SimulatedRig


@pytest.fixture
def rig(channel: str, tmp_path: Path) -> Iterator[SimulatedRig]:
    with SimulatedRig.on_virtual_bus(
        channel, lambda c, k: 0.0, node_ids=[3, 4, 5], store_dir=tmp_path
    ) as simulated:
        yield simulated


#: SDO answer timeout of the tests' store: short for the timeout test, long enough that a busy
#: machine's scheduling stall is rarely taken for a lost answer
SDO_TIMEOUT_S = 0.25


@pytest.fixture
def store(client: Any, rig: SimulatedRig) -> Iterator[SdoScaleStore]:
    sdo = SdoScaleStore(client.network, [3, 4, 5], timeout_s=SDO_TIMEOUT_S, attempts=3)
    yield sdo
    sdo.close()


def test_read_all_at_start(store: SdoScaleStore) -> None:
    assert store.read_all() == (Calibration(1.0, 0.0),) * 3
    assert store.n_channels == 3 and store.node_ids == (3, 4, 5)


def test_write_lands_reads_back_and_is_stored(store: SdoScaleStore, rig: SimulatedRig) -> None:
    node = rig[1]
    result = store.write(1, scale=1.0012345, bias=-0.0625)
    expected = Calibration(P.float32(1.0012345), -0.0625)
    assert result == expected  # what the node holds, read back over SDO
    assert node.value(P.IDX_SCALE_FACTOR) == expected.scale  # in its object dictionary
    assert node.stores == 1  # and stored
    assert node.stored_values()["2100:00"] == struct.pack("<f", 1.0012345).hex()
    node.reboot()
    assert store.read(1) == expected  # survives a power cycle
    assert store.read(0) == Calibration(1.0, 0.0)  # the others untouched


def test_refused_write_raises_with_code_and_leaves_value(
    store: SdoScaleStore, rig: SimulatedRig
) -> None:
    node = rig[0]
    store.write(0, scale=2.0)
    # usually 1; a store whose answer came after the SDO timeout was retried and stored twice
    stores_before = node.stores
    assert stores_before >= 1
    node.refuse(P.IDX_SCALE_FACTOR, 0, 0x08000022)
    with pytest.raises(SdoAbortError) as caught:
        store.write(0, scale=3.0)
    error = caught.value
    assert (error.node_id, error.index, error.subindex, error.code) == (3, 0x2100, 0, 0x08000022)
    assert error.meaning == abort_meaning(0x08000022)
    assert "because of the present device state" in str(error)
    assert "node 3: SDO write scale of 0x2100:00 aborted with code 0x08000022" in str(error)
    assert isinstance(error, DeviceError) and isinstance(error.__cause__, Exception)
    assert node.value(P.IDX_SCALE_FACTOR) == 2.0  # unchanged in the dictionary ...
    assert node.stores == stores_before  # ... no store was requested ...
    assert store.read(0).scale == 2.0  # ... and a read says so
    # the node's own range check refuses too (the store's check bypassed with a raw write)
    node.refuse(P.IDX_SCALE_FACTOR, 0, None)
    with pytest.raises(SdoAbortError, match=r"0x06090031 \(Value of parameter written too high"):
        store.download(0, P.IDX_SCALE_FACTOR, 0, struct.pack("<f", 5000.0))
    assert store.read(0).scale == 2.0


def test_refused_store_is_not_reported_done(store: SdoScaleStore, rig: SimulatedRig) -> None:
    node = rig[2]
    node.refuse(P.IDX_STORE, 1, 0x08000020)
    with pytest.raises(SdoAbortError, match=r"scale 4\.0 written and verified but NOT stored"):
        store.write(2, scale=4.0)
    assert node.stores == 0 and node.stored_values() == {}
    node.reboot()  # RAM value lost, as the error warned
    assert store.read(2).scale == 1.0


def test_verification_failure_stops_before_store(
    store: SdoScaleStore, rig: SimulatedRig, monkeypatch: pytest.MonkeyPatch
) -> None:
    node = rig[0]
    original = node._on_read

    def lying_read(index: int, subindex: int, od: Any) -> Any:
        if index == P.IDX_SCALE_FACTOR:
            return 1.5  # the device quietly holds something else
        return original(index, subindex, od)

    node._local._read_callbacks[:] = [lying_read]
    with pytest.raises(VerificationError, match=r"wrote scale 2\.0 to 0x2100, read back 1\.5; NOT"):
        store.write(0, scale=2.0)
    assert node.stores == 0


def test_silent_node_times_out_within_bound(store: SdoScaleStore, rig: SimulatedRig) -> None:
    rig[1].silence()
    start = time.monotonic()
    with pytest.raises(DeviceTimeoutError, match=r"node 4: SDO read scale .* after 3 attempts"):
        store.read(1)
    elapsed = time.monotonic() - start
    assert 3 * SDO_TIMEOUT_S <= elapsed < 3 * SDO_TIMEOUT_S + 0.5
    with pytest.raises(TimeoutError):  # also a built-in TimeoutError
        store.write(1, scale=2.0)


def test_bad_arguments_sent_nothing(store: SdoScaleStore, rig: SimulatedRig) -> None:
    for kwargs, message in [
        ({"scale": float("nan")}, "scale: value nan is not finite"),
        ({"scale": 0.0}, r"scale: value 0\.0 outside the device range \[0\.001, 1000\.0\]"),
        ({"bias": 1e40}, "bias: value 1e.40 outside the device range"),
        ({"scale": "1"}, "scale: expected a real number, got '1'"),
        ({}, "write: give scale, bias or both"),
    ]:
        with pytest.raises(DriverConfigError, match=message):
            store.write(0, **kwargs)
    with pytest.raises(DriverConfigError, match=r"channel: value 3 outside 0\.\.2"):
        store.read(3)
    assert rig[0].stores == 0
    with pytest.raises(DriverConfigError, match="timeout_s: value 0 outside"):
        SdoScaleStore(None, [1], timeout_s=0)
    with pytest.raises(DriverConfigError, match=r"attempts: value 0 outside 1\.\.10"):
        SdoScaleStore(None, [1], attempts=0)


def test_unknown_abort_code_meaning() -> None:
    assert abort_meaning(0x06090030) == "Value range of parameter exceeded"
    assert abort_meaning(0x12345678) == "unknown abort code"


@pytest.mark.parametrize(
    ("scale", "bias"),
    [
        (np.float32(1.5), np.float32(-0.25)),
        (np.float64(1.25), np.int64(0)),
        (np.int64(2), np.int8(-1)),
        (Fraction(3, 2), Fraction(1, 4)),
    ],
    ids=["float32", "float64", "int64", "Fraction"],
)
def test_any_real_number_type_is_written(
    store: SdoScaleStore, rig: SimulatedRig, scale: Any, bias: Any
) -> None:
    result = store.write(2, scale=scale, bias=bias)
    assert result == Calibration(float(scale), float(bias))
    assert rig[2].stores == 1


@pytest.mark.parametrize("scale", [True, np.bool_(True), complex(1, 0), "1.0"])
def test_bool_and_non_real_scale_refused(
    store: SdoScaleStore, rig: SimulatedRig, scale: Any
) -> None:
    with pytest.raises(DriverConfigError, match="scale: expected a real number, got"):
        store.write(0, scale=scale)
    assert rig[0].stores == 0


def test_huge_integer_scale_refused_in_one_line(store: SdoScaleStore) -> None:
    with pytest.raises(DriverConfigError, match=r"scale: value 10{36}\.\.\. outside the device"):
        store.write(0, scale=10**400)
