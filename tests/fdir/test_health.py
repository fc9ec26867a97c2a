"""The health vocabulary (fdir.health): enum names are the API's names, the old names alias them."""

from __future__ import annotations

import json

import numpy as np

from fdir import estimate, health
from fdir.health import ModuleMode, SampleFlag, SensorStatus, flag_names


def test_status_and_mode_names_are_the_enum_members_in_code_order() -> None:
    assert health.STATUS_NAMES == ("OK", "SUSPECT", "FAILED", "CALIBRATING", "EXCLUDED", "OFFLINE")
    assert health.MODE_NAMES == ("NOMINAL", "DEGRADED", "UNISOLATED", "LOST")
    for code, name in enumerate(health.STATUS_NAMES):
        assert SensorStatus(code).name == name and getattr(health, name) is SensorStatus(code)
    for code, name in enumerate(health.MODE_NAMES):
        assert ModuleMode(code).name == name and getattr(health, name) is ModuleMode(code)


def test_flag_bits_follow_the_flag_names() -> None:
    assert [int(f) for f in SampleFlag] == [1 << k for k in range(len(health.FLAG_NAMES))]
    assert flag_names(health.FLAG_ABSENT | health.FLAG_TIME_NAN) == ("time-not-finite", "absent")
    assert flag_names(0) == ()


def test_codes_behave_as_the_integers_they_replace() -> None:
    # the int8 columns of RunResult and the JSON of the campaign hold plain numbers
    column = np.full(3, health.FAILED, dtype=np.int8)
    assert (column == 2).all() and column.dtype == np.int8
    assert json.dumps({"status": health.CALIBRATING, "mode": health.LOST}) == (
        '{"status": 3, "mode": 3}'
    )
    assert f"{health.EXCLUDED}" == "4" and str(health.FLAG_COMMON_MODE) == "16"


def test_fdir_estimate_still_offers_the_health_names() -> None:
    for name in ("STATUS_NAMES", "MODE_NAMES", "FLAG_NAMES", "Event", "flag_names", "OK", "LOST"):
        assert getattr(estimate, name) is getattr(health, name)


def test_fault_types_name_the_scale_kind_first() -> None:
    assert health.FAULT_TYPES[0] == health.SCALE_KIND == "scale"
    assert len(set(health.FAULT_TYPES)) == len(health.FAULT_TYPES)
