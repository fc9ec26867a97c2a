"""The ArduPilot-style consistency check baseline (fdir.methods.ardupilot)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from fdir.errors import ConfigurationError
from fdir.methods import ardupilot as ap
from tests.fdir.helpers import (
    RATE,
    SIGMA,
    gentle_flight,
    method_context,
    parity_block,
    parity_samples,
)


def test_runs_vectorised_equal_the_sample_loop() -> None:
    params = ap.ArduParams(hold_s=0.05, limit=1.2)
    rng = np.random.default_rng(2)
    z = rng.normal(0.0, 1.0, size=(4000, 4))
    z[3000:, 1] += 5.0
    checked = np.array([True, True, True, False])
    loop = ap.ArduConsistency(4, RATE, params)
    history = []
    first = None
    for k, row in enumerate(z):
        alarm, culprit = loop.update(row, checked)
        history.append(loop.run.copy())
        if alarm:
            first = (k, culprit)
            break
    vec = ap.ArduConsistency(4, RATE, params)
    # split inside a run of exceedances to exercise the carried-over runs
    split = 3005
    q1, alarm1, _c, r1 = vec.scan(z[:split], checked)
    assert (q1, alarm1) == (split, False)
    q2, alarm2, culprit2, r2 = vec.scan(z[split:], checked)
    assert first is not None and alarm2
    assert (split + q2, culprit2) == first
    assert first[1] == 1
    np.testing.assert_array_equal(np.vstack([r1, r2[: q2 + 1]]), np.array(history))
    np.testing.assert_allclose(vec.recent, loop.recent, atol=0.0)
    assert np.all(r1[:, 3] == 0)


def test_closed_form_rate_against_simulation() -> None:
    # (1 - q) q^M alarms per sample on white noise, checked by counting runs that reach M.
    hold = 6
    limit = 1.0
    rng = np.random.default_rng(99)
    z = rng.standard_normal(1_000_000)
    runs = ap._runs((np.abs(z) > limit)[:, None], np.zeros(1, dtype=np.int64))[:, 0]
    count = int(np.sum(runs == hold))
    expected = ap.alarm_rate_per_sample(limit, hold) * z.size
    assert abs(count - expected) <= 4.0 * math.sqrt(expected)


def test_limit_for_budget_inverts_the_rate() -> None:
    for budget, n, hold_s in [(0.01, 9, 0.05), (1.0, 4, 0.1), (36.0, 6, 0.02)]:
        limit = ap.limit_for_budget(budget, RATE, n, hold_s)
        hold = ap.ArduParams(hold_s=hold_s).hold_samples(RATE)
        per_hour = n * ap.alarm_rate_per_sample(limit, hold) * 3600.0 * RATE
        assert per_hour == pytest.approx(budget, rel=1e-8)
        # the branch where a larger limit gives fewer alarms
        assert ap.alarm_rate_per_sample(limit * 1.01, hold) < ap.alarm_rate_per_sample(limit, hold)
    with pytest.raises(ConfigurationError, match="budget_per_hour"):
        ap.limit_for_budget(1e9, RATE, 9, 0.05)
    q = 2.0 * float(stats.norm.sf(1.0))
    assert ap.alarm_rate_per_sample(1.0, 3) == pytest.approx((1 - q) * q**3)


def test_detects_and_blames_an_obvious_bias() -> None:
    ctx = method_context("seed-9")
    method = ap.ArduMethod(ctx, {})
    _t, m = gentle_flight(ctx.array, 400, seed=3)
    m[200:, 6] += 30.0 * SIGMA
    first = None
    for k, s in enumerate(parity_samples(ctx, m)):
        v = method.step(s)
        if v.alarm:
            first = (k, v.isolated)
            break
    assert first is not None
    k, isolated = first
    hold = method.check.hold
    # a 30-sigma fault breaks the limit on every sample: at most M samples (a run may have
    # begun in the noise just before the onset)
    assert 200 <= k <= 200 + hold - 1
    assert isolated == (6,)


def test_quiet_on_a_cleangentle_flight() -> None:
    ctx = method_context("seed-9")
    method = ap.ArduMethod(ctx, {})
    _t, m = gentle_flight(ctx.array, 4000, seed=8)
    verdicts = [method.step(s) for s in parity_samples(ctx, m)]
    assert not any(v.alarm for v in verdicts)
    assert max(v.statistic for v in verdicts) < method.check.hold


def test_one_spare_direction_detects_but_never_blames() -> None:
    ctx = method_context("seed-4")
    method = ap.ArduMethod(ctx, {})
    _t, m = gentle_flight(ctx.array, 300, seed=4)
    m[100:, 2] += 40.0 * SIGMA
    alarms = [v for v in (method.step(s) for s in parity_samples(ctx, m)) if v.alarm]
    assert alarms
    assert all(v.isolated == () for v in alarms)


def test_scan_agrees_with_step() -> None:
    ctx = method_context("seed-8")
    _t, m = gentle_flight(ctx.array, 600, seed=21)
    m[350:, 6] += 15.0 * SIGMA
    stepped = ap.ArduMethod(ctx, {})
    first = None
    for k, s in enumerate(parity_samples(ctx, m)):
        v = stepped.step(s)
        if not v.quiet:
            first = (k, v.isolated)
            break
    block = parity_block(ctx, m)
    scanned = ap.ArduMethod(ctx, {})
    q, verdict = scanned.scan(block)
    assert first is not None and verdict is not None
    assert (q, verdict.isolated) == first
    assert first[1] == (6,)


def test_options_are_validated() -> None:
    ctx = method_context("seed-9")
    with pytest.raises(ConfigurationError, match="unknown option"):
        ap.ArduMethod(ctx, {"tau_s": 1.0})
    with pytest.raises(ConfigurationError, match="hold_s"):
        ap.ArduMethod(ctx, {"hold_s": 0.0})
    with pytest.raises(ConfigurationError, match="limit"):
        ap.ArduParams(limit=-1.0)
    assert ap.ArduMethod(ctx, {"limit": 2.5}).params.limit == 2.5


def test_registered_under_its_name() -> None:
    from fdir.methods import METHODS

    assert METHODS["ardupilot"] is ap.ArduMethod
