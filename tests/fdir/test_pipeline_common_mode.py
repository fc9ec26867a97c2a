"""A fault common to every channel (issue 10.4): all NaN, all absent or all frozen at once is a
bus or acquisition fault, not n sensor faults. The module flags it ("common-mode"), holds, and
returns to service by itself when fresh data return."""

from __future__ import annotations

import numpy as np
import pytest

from fdir import Pipeline, Scenario, SensorArray
from fdir.estimate import FLAG_COMMON_MODE, FLAG_NAMES, MODE_NAMES, STATUS_NAMES
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from tests.fdir.helpers import RATE, SIGMA

ARRAY = SensorArray.preset("seed-9")
START = 5.0  # the glitch begins here, in a 2 g burn
PROFILE = FlightProfile(
    [Segment("burn", 1.0, 8.0, (1.0, 0.0, 0.0), 2.0 * GRAVITY, lateral=0.03)], 12.0
)


def _glitch(kind: str, samples: int) -> tuple[Scenario, np.ndarray, np.ndarray, slice]:
    sc = Scenario(ARRAY, seed=31, profile=PROFILE)
    raw = sc.raw.copy()
    present = sc.present.copy()
    k0 = sc.index_at(START)
    span = slice(k0, k0 + samples)
    if kind == "nan":
        raw[span] = np.nan
    elif kind == "absent":
        present[span] = False
        raw[span] = 0.0
    else:  # every channel repeats the frame before the glitch
        raw[span] = raw[k0 - 1]
    return sc, raw, present, span


@pytest.mark.parametrize(("kind", "samples"), [("nan", 25), ("absent", 25), ("frozen", 60)])
@pytest.mark.parametrize("how", ["step", "run"])
def test_a_glitch_of_every_channel_is_flagged_held_and_left_behind(
    kind: str, samples: int, how: str
) -> None:
    sc, raw, present, span = _glitch(kind, samples)
    pipe = Pipeline(ARRAY, sc.scale_factors, SIGMA, RATE)
    if how == "run":
        res = pipe.run(sc.t, raw, present)
        flags, mode, status, valid = res.flags, res.mode, res.status, res.valid
        events = res.events
    else:
        ests = [pipe.step(float(sc.t[k]), raw[k], present[k]) for k in range(len(sc))]
        flags = np.array([sum(1 << FLAG_NAMES.index(f) for f in e.flags) for e in ests])
        mode = np.array([MODE_NAMES.index(e.mode) for e in ests])
        status = np.array([[STATUS_NAMES.index(s) for s in e.status] for e in ests])
        valid = np.array([e.valid for e in ests])
        events = [ev for e in ests for ev in e.events]
    held = (flags & FLAG_COMMON_MODE) != 0
    # (the frozen glitch's first sample is the first one that repeats: all of the span)
    np.testing.assert_array_equal(np.flatnonzero(held), np.arange(span.start, span.stop))
    assert not valid[span].any()
    # no sensor ever leaves OK: nothing is confirmed, excluded or taken offline
    assert (status == STATUS_NAMES.index("OK")).all()
    assert not [e for e in events if e.sensor >= 0]
    # back to NOMINAL and valid within 1 s of clean data, and for good
    back = slice(span.stop + int(RATE), len(sc))
    assert (mode[back] == MODE_NAMES.index("NOMINAL")).all() and valid[back].all()
    assert mode[span.stop] == MODE_NAMES.index("NOMINAL") and valid[span.stop]
    assert pipe.mode == "NOMINAL" and pipe.status == ("OK",) * ARRAY.n
    common = [e for e in events if e.kind == "common-mode"]
    assert [(e.t, e.detail) for e in common] == [
        (float(sc.t[span.start]), "began: every channel absent, rejected or repeating"),
        (float(sc.t[span.stop]), f"ended after {samples} samples"),
    ]


def test_a_long_freeze_of_every_channel_still_holds() -> None:
    # 10 s of identical frames (2,000 samples, far beyond stuck_after = 50): still no sensor
    # blamed, and service resumes at once afterwards
    sc, raw, present, span = _glitch("frozen", 2000)
    pipe = Pipeline(ARRAY, sc.scale_factors, SIGMA, RATE)
    res = pipe.run(sc.t, raw, present)
    assert (res.status == 0).all()
    assert res.mode_is("NOMINAL")[span.stop :].all()
    assert np.isnan(res.specific_force[span]).all()


def test_a_glitch_of_every_sensor_but_one_is_not_common_mode() -> None:
    # eight channels NaN and one fresh: that is eight sensor faults (no hold), as before
    sc = Scenario(ARRAY, seed=32, profile=PROFILE)
    raw = sc.raw.copy()
    k0 = sc.index_at(START)
    raw[k0 : k0 + 25, 1:] = np.nan
    res = Pipeline(ARRAY, sc.scale_factors, SIGMA, RATE).run(sc.t, raw, sc.present)
    assert not (res.flags & FLAG_COMMON_MODE).any()
    assert len(res.events_of("confirmed")) == ARRAY.n - 1
