"""The PX4-style consistency voting baseline (fdir.methods.px4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, stats

from fdir.errors import ConfigurationError
from fdir.methods import px4
from tests.fdir.helpers import (
    RATE,
    SIGMA,
    gentle_flight,
    method_context,
    parity_block,
    parity_samples,
)


def test_normalised_residual_is_the_leave_one_out_prediction_error() -> None:
    # Brute force: predict sensor j from the others by least squares, divide by the
    # prediction error's standard deviation sigma sqrt(1 + h_j^T (H_-j^T H_-j)^-1 h_j).
    ctx = method_context("seed-7")
    h = ctx.array.H
    rng = np.random.default_rng(5)
    m = rng.normal(0.0, 1.0, size=(1, ctx.n))
    s = parity_samples(ctx, m)[0]
    zn = s.z * np.sqrt(s.geo.inv_w)
    for j in range(ctx.n):
        others = [i for i in range(ctx.n) if i != j]
        ho = h[others]
        a_j = np.linalg.lstsq(ho, m[0, others], rcond=None)[0]
        r = m[0, j] - h[j] @ a_j
        sd = SIGMA * math.sqrt(1.0 + h[j] @ np.linalg.solve(ho.T @ ho, h[j]))
        assert zn[j] == pytest.approx(r / sd, rel=1e-9)


def test_vectorised_run_equals_the_sample_loop() -> None:
    params = px4.Px4Params(tau_s=0.05, allowance=1.0, limit=0.05)
    rng = np.random.default_rng(11)
    z = rng.normal(0.0, 1.0, size=(3000, 5))
    z[2000:, 3] += 4.0  # a fault on stream 3 late in the record
    checked = np.array([True, True, False, True, True])
    loop = px4.Px4Voter(5, RATE, params)
    first = None
    history = []
    for k, row in enumerate(z):
        alarm, culprit = loop.update(row, checked)
        history.append(loop.s.copy())
        if alarm and first is None:
            first = (k, culprit)
            break
    vec = px4.Px4Voter(5, RATE, params)
    # in two pieces, to exercise the carried-over filter and accumulators
    q1, alarm1, _c1, s1 = vec.run(z[:1200], checked)
    assert (q1, alarm1) == (1200, False)
    q2, alarm2, culprit2, s2 = vec.run(z[1200:], checked)
    assert first is not None
    assert (1200 + q2, culprit2) == first
    assert first[1] == 3 and alarm2
    both = np.vstack([s1, s2[: q2 + 1]])
    np.testing.assert_allclose(both, np.array(history), atol=1e-12)
    np.testing.assert_allclose(vec.s, loop.s, atol=1e-12)
    assert np.all(both[:, 2] == 0.0)


def test_decay_rate_solves_the_moment_equation() -> None:
    theta = px4.decay_rate(1.0, RATE)
    c = theta / RATE

    # E exp(c |z|) by quadrature must equal exp(c * allowance)
    def integrand(x: float) -> float:
        return 2.0 * math.exp(c * x) * float(stats.norm.pdf(x))

    moment, _err = integrate.quad(integrand, 0.0, 40.0)
    assert moment == pytest.approx(math.exp(c * 1.0), rel=1e-9)
    with pytest.raises(ConfigurationError, match="allowance"):
        px4.decay_rate(0.7, RATE)


def test_limit_spends_the_budget_on_white_noise() -> None:
    # Independent check on a fresh stream (another seed than the table): at a budget high
    # enough to count, the alarms per hour of one stream match the target within Poisson noise.
    params0 = px4.Px4Params()
    per_stream = 150.0  # alarms per hour
    limit = px4.limit_for_budget(per_stream, RATE, 1)
    params = px4.Px4Params(params0.tau_s, params0.allowance, limit)
    rng = np.random.default_rng(424242)
    hours = 1.0
    z = rng.standard_normal(int(hours * 3600 * RATE))
    s, _y = px4.accumulators_offline(z, RATE, params)
    maxima = px4._excursion_maxima(s)
    count = int(np.sum(maxima > limit))
    expected = per_stream * hours
    assert abs(count - expected) <= 4.0 * math.sqrt(expected)
    # More sensors share the budget: a higher limit; a smaller budget: higher still.
    assert px4.limit_for_budget(150.0, RATE, 9) > limit
    assert px4.limit_for_budget(0.01, RATE, 9) > px4.limit_for_budget(1.0, RATE, 9)


def test_detects_and_blames_an_obvious_bias() -> None:
    ctx = method_context("seed-9")
    method = px4.Px4Method(ctx, {})
    _t, m = gentle_flight(ctx.array, 400, seed=3)
    m[200:, 4] += 30.0 * SIGMA
    first = None
    for k, s in enumerate(parity_samples(ctx, m)):
        v = method.step(s)
        if v.alarm:
            first = (k, v.isolated)
            break
    assert first is not None
    k, isolated = first
    assert 200 <= k < 240  # within 0.2 s
    assert isolated == (4,)


def test_quiet_on_a_cleangentle_flight() -> None:
    ctx = method_context("seed-9")
    method = px4.Px4Method(ctx, {})
    _t, m = gentle_flight(ctx.array, 4000, seed=8)
    verdicts = [method.step(s) for s in parity_samples(ctx, m)]
    assert not any(v.alarm for v in verdicts)
    assert max(v.statistic for v in verdicts) < method.params.limit


def test_one_spare_direction_detects_but_never_blames() -> None:
    # seed-4 has one parity dimension: every sensor's residual is the same up to sign.
    ctx = method_context("seed-4")
    method = px4.Px4Method(ctx, {})
    _t, m = gentle_flight(ctx.array, 300, seed=4)
    m[100:, 1] += 40.0 * SIGMA
    alarms = [v for v in (method.step(s) for s in parity_samples(ctx, m)) if v.alarm]
    assert alarms
    assert all(v.isolated == () for v in alarms)


def test_scan_agrees_with_step() -> None:
    ctx = method_context("seed-7")
    _t, m = gentle_flight(ctx.array, 600, seed=21)
    m[350:, 2] += 12.0 * SIGMA
    stepped = px4.Px4Method(ctx, {})
    first = None
    for k, s in enumerate(parity_samples(ctx, m)):
        v = stepped.step(s)
        if not v.quiet:
            first = (k, v.isolated)
            break
    block = parity_block(ctx, m)
    scanned = px4.Px4Method(ctx, {})
    q, verdict = scanned.scan(block)
    assert first is not None and verdict is not None
    assert (q, verdict.isolated) == first
    assert first[1] == (2,)


def test_options_are_validated() -> None:
    ctx = method_context("seed-9")
    with pytest.raises(ConfigurationError, match="unknown option"):
        px4.Px4Method(ctx, {"threshold": 1.0})
    with pytest.raises(ConfigurationError, match="tau_s"):
        px4.Px4Method(ctx, {"tau_s": -1.0})
    with pytest.raises(ConfigurationError, match="limit"):
        px4.Px4Method(ctx, {"limit": 0.0})
    with pytest.raises(ConfigurationError, match="limit"):
        px4.Px4Params(limit=math.inf)
    assert px4.Px4Method(ctx, {"limit": 0.5}).params.limit == 0.5


def test_registered_under_its_name() -> None:
    from fdir.methods import METHODS

    assert METHODS["px4"] is px4.Px4Method
