"""The registry and the project's methods (glt, sequential, combined, relations) in isolation."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from fdir import Pipeline, SensorArray
from fdir.errors import ConfigurationError
from fdir.methods import METHODS, MODULES, load_methods, method_class, register_method
from fdir.methods.base import Block, DiagnosisMethod, MethodContext, ParitySample, Verdict
from fdir.methods.glt import GLT
from fdir.methods.relations import Relations
from fdir.methods.sequential import Sequential
from fdir.thresholds import gaussian_combined
from tests.fdir.helpers import SIGMA


def context(preset: str = "seed-9") -> MethodContext:
    return Pipeline(SensorArray.preset(preset)).context


def samples(ctx: MethodContext, m: np.ndarray, mask: int | None = None) -> list[ParitySample]:
    geo = ctx.geometry.get(ctx.geometry.full_mask if mask is None else mask)
    return [ParitySample.from_measurements(geo, row, k / ctx.rate_hz) for k, row in enumerate(m)]


def block(ctx: MethodContext, m: np.ndarray) -> Block:
    geo = ctx.geometry.get(ctx.geometry.full_mask)
    count = m.shape[0]
    t = np.arange(count) / ctx.rate_hz
    return Block.from_stack(t, m, np.ones(ctx.n, dtype=bool), geo, m @ geo.stack.T)


def measurements(h: np.ndarray, a: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.asarray(a @ h.T + rng.normal(0.0, SIGMA, (a.shape[0], h.shape[0])))


# -- registry -----------------------------------------------------------------------------------


def test_registry_holds_the_builtin_methods() -> None:
    methods = load_methods()
    assert {"relations", "glt", "sequential", "combined"} <= set(methods)
    assert set(MODULES) >= {"fdir.methods.glt", "fdir.methods.relations"}
    assert method_class("glt") is GLT and GLT.name == "glt"
    with pytest.raises(ConfigurationError, match="'nope' is not a diagnosis method; choose"):
        method_class("nope")


def test_register_method_rejects_duplicates_and_non_methods() -> None:
    with pytest.raises(ConfigurationError, match="already registered"):
        register_method("glt")(Sequential)
    with pytest.raises(ConfigurationError, match="not a DiagnosisMethod"):
        register_method("thing")(dict)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="method name"):
        register_method("two words")


def test_a_custom_method_plugs_into_the_pipeline() -> None:
    @register_method("test-always-blames-0")
    class Blame(DiagnosisMethod):
        def __init__(self, ctx: MethodContext, options: Mapping[str, Any] | None = None) -> None:
            super().__init__(ctx, options)
            self.finish_options()

        def step(self, s: ParitySample) -> Verdict:
            return Verdict(1.0, 0.5, None, True, (0,), (0.1,), "bias")

    try:
        pipe = Pipeline(SensorArray.preset("seed-9"), method="test-always-blames-0")
        h = pipe.array.H
        events = []
        for k in range(10):
            # (a frame identical to the last on every channel would be a common-mode hold)
            est = pipe.step(k / 200.0, h @ np.array([1.0, 2.0, 3.0 + 1e-3 * k]))
            events += [(e.kind, e.sensor, e.fault) for e in est.events]
        assert ("isolated", 0, "bias") in events and ("confirmed", 0, "bias") in events
        assert pipe.status[0] == "EXCLUDED"
    finally:
        METHODS.pop("test-always-blames-0")


def test_options_are_validated() -> None:
    ctx = context()
    with pytest.raises(ConfigurationError, match="unknown option"):
        GLT(ctx, {"max_fault": 2})
    with pytest.raises(ConfigurationError, match="window_s"):
        Sequential(ctx, {"window_s": -1.0})
    with pytest.raises(ConfigurationError, match=r"decimate.*integer"):
        Sequential(ctx, {"decimate": 2.5})
    with pytest.raises(ConfigurationError, match="is not a mapping"):
        method_class("combined")(ctx, {"glt": 3})


# -- glt ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("sensor", range(9))
def test_glt_isolates_a_bias_and_estimates_its_size(sensor: int) -> None:
    ctx = context()
    rng = np.random.default_rng(sensor)
    m = measurements(ctx.array.H, np.tile([5.0, 1.0, -2.0], (20, 1)), rng)
    m[:, sensor] += 0.08
    glt = GLT(ctx)
    for s in samples(ctx, m):
        v = glt.step(s)
        assert v.alarm and v.isolated == (sensor,)
        assert v.sizes[0] == pytest.approx(0.08, abs=6 * SIGMA)


def test_glt_isolates_two_biases_on_an_optimised_layout() -> None:
    ctx = context("opt-9")
    rng = np.random.default_rng(0)
    m = measurements(ctx.array.H, np.tile([0.0, 0.1, 0.0], (10, 1)), rng)
    m[:, 2] += 0.1
    m[:, 6] -= 0.07
    for s in samples(ctx, m):
        v = GLT(ctx).step(s)
        assert set(v.isolated) == {2, 6}
        sizes = dict(zip(v.isolated, v.sizes, strict=True))
        assert sizes[2] == pytest.approx(0.1, abs=0.02) and sizes[6] == pytest.approx(
            -0.07, abs=0.02
        )


def test_glt_cannot_isolate_with_one_parity_dimension() -> None:
    ctx = context("seed-4")
    m = measurements(ctx.array.H, np.tile([1.0, 1.0, 1.0], (5, 1)), np.random.default_rng(1))
    m[:, 0] += 0.1
    for s in samples(ctx, m):
        v = GLT(ctx).step(s)
        assert v.alarm and v.isolated == ()


def test_glt_false_alarm_rate_on_healthy_noise() -> None:
    ctx = context()
    rng = np.random.default_rng(2)
    m = measurements(ctx.array.H, np.zeros((50_000, 3)), rng)
    blk = block(ctx, m)
    q, v = GLT(ctx).scan(blk)
    # P_I per sample is 1.4e-8: none expected in 50 000 samples
    assert q == 50_000 and v is None
    np.testing.assert_allclose(blk.statistic, blk.D)


# -- sequential ---------------------------------------------------------------------------------


def test_sequential_estimates_a_small_scale_error_only_on_the_excited_axis() -> None:
    ctx = context()
    rng = np.random.default_rng(3)
    a = np.tile([20.0, 0.5, 0.2], (4000, 1))
    m = measurements(ctx.array.H, a, rng)
    m[:, 1] *= 1.0 + 1.2e-3  # x' scale error above the admissible 1e-3
    seq = Sequential(ctx)
    verdicts = [seq.step(s) for s in samples(ctx, m)]
    e, _se, glr = seq.estimates()
    assert e[1] == pytest.approx(1.2e-3, abs=5e-5)
    assert int(np.argmax(glr)) == 1
    fired = [k for k, v in enumerate(verdicts) if v.isolated == (1,)]
    assert fired and all(v.kind == "scale" for v in verdicts if v.isolated)
    assert all(v.isolated in ((), (1,)) for v in verdicts)


def test_sequential_stays_quiet_with_healthy_errors_and_lateral_axes() -> None:
    # 3 g along x, every sensor within the healthy band (3e-4): nothing fires, and the
    # y/z sensors, whose own reading is 0.5 m/s^2, gather no evidence at all (the leak of the
    # x sensors' errors could hide a failure there)
    ctx = context()
    rng = np.random.default_rng(4)
    a = np.tile([29.4, 0.5, 0.3], (20_000, 1))
    m = measurements(ctx.array.H, a, rng)
    m *= 1.0 + rng.uniform(-2.5e-4, 2.5e-4, 9)
    blk = block(ctx, m)
    q, v = Sequential(ctx).scan(blk)
    assert q == 20_000 and v is None
    assert blk.evidence[:, [2, 3, 4, 5]].max() == 0.0


@pytest.mark.parametrize("decimate", [1, 4, 7])
def test_sequential_scan_equals_step(decimate: int) -> None:
    ctx = context()
    rng = np.random.default_rng(5)
    a = np.tile([15.0, 2.0, 1.0], (3000, 1))
    a[:, 1] += np.sin(np.arange(3000) / 50.0)
    m = measurements(ctx.array.H, a, rng)
    m[1500:, 6] *= 1.004
    one, two = Sequential(ctx, {"decimate": decimate}), Sequential(ctx, {"decimate": decimate})
    # bring both to a state with a partial batch pending
    pre = samples(ctx, m[:5])
    for s in pre:
        one.step(s)
        two.step(s)
    steps = [one.step(s) for s in samples(ctx, m[5:])]
    first = next(k for k, v in enumerate(steps) if not v.quiet)
    blk = block(ctx, m[5:])
    q, v = two.scan(blk)
    assert q == first and v is not None
    assert v.isolated == steps[q].isolated and v.alarm == steps[q].alarm
    np.testing.assert_allclose(
        blk.statistic[: q + 1], [s.statistic for s in steps[: q + 1]], rtol=1e-9, atol=1e-9
    )
    # the state after sample q, by steps alone
    three = Sequential(ctx, {"decimate": decimate})
    for s in pre + samples(ctx, m[5 : 5 + q + 1]):
        three.step(s)
    np.testing.assert_allclose(two.state, three.state, rtol=1e-9, atol=1e-9)


def test_cusum_lindley_form_equals_the_recursion() -> None:
    rng = np.random.default_rng(6)
    x = rng.normal(-0.3, 1.0, 5000)
    g0 = 2.5
    g, rec = g0, []
    for xi in x:
        g = max(0.0, g + xi)
        rec.append(g)
    s = g0 + np.cumsum(x)
    lindley = s - np.minimum(np.minimum.accumulate(s), 0.0)
    np.testing.assert_allclose(lindley, rec, atol=1e-9)


# -- combined -----------------------------------------------------------------------------------


def test_combined_scan_equals_step_through_a_gross_fault() -> None:
    ctx = context()
    rng = np.random.default_rng(7)
    m = measurements(ctx.array.H, np.tile([10.0, 1.0, 1.0], (800, 1)), rng)
    m[400:, 3] += 0.2
    cls = method_class("combined")
    one, two = cls(ctx), cls(ctx)
    steps = [one.step(s) for s in samples(ctx, m)]
    blk = block(ctx, m)
    q, v = two.scan(blk)
    assert q == 400 and v is not None and v.isolated == (3,) == steps[400].isolated
    np.testing.assert_allclose(
        blk.evidence[:q], [s.evidence for s in steps[:q]], rtol=1e-9, atol=1e-12
    )


# -- relations ----------------------------------------------------------------------------------


def test_relation_tolerances_follow_the_threshold_rule() -> None:
    ctx = context()
    rel = Relations(ctx)
    test = rel.test_for(ctx.geometry.full_mask)
    assert test is not None
    th = ctx.thresholds
    relations = test.C.shape[0]
    for k, c in enumerate(test.C):
        sig = float(np.sqrt(np.sum(c**2)) * SIGMA)
        shift = th.admissible_error * float(np.abs(c[c != 0]).min())
        # the per-sample budget is shared out over the relations tested together
        expected = gaussian_combined(sig, shift, th.p_sample / relations)
        assert 1.0 / test.inv_eps[k] == pytest.approx(expected.value, rel=1e-9)
        assert test.thresholds[k].p_false_alarm == pytest.approx(expected.p_false_alarm)


@pytest.mark.parametrize("preset", ["seed-5", "seed-9", "opt-9"])
def test_relations_spend_at_most_the_per_sample_budget_on_white_noise(preset: str) -> None:
    # at 80 alarms per hour of budget (P_I = 1.1e-4 per sample at 200 Hz) the Neyman-Pearson
    # tolerances dominate, and the union of the K relation tests must stay within P_I
    array = SensorArray.preset(preset)
    pipe = Pipeline(array, noise_sigma=SIGMA, method="relations", false_alarm_budget=80.0)
    rel = pipe.method
    assert isinstance(rel, Relations)
    test = rel.test_for(pipe.geometry.full_mask)
    assert test is not None and test.C.shape[0] > 1
    p_sample = pipe.thresholds.p_sample
    rng = np.random.default_rng(5)
    samples = 400_000
    noise = rng.normal(0.0, SIGMA, (samples, array.n))
    alarms = int(((np.abs(noise @ test.C.T) * test.inv_eps).max(axis=1) > 1.0).sum())
    # binomial upper bound: mean + 4 standard deviations
    bound = samples * p_sample + 4.0 * math.sqrt(samples * p_sample)
    assert alarms <= bound
    # and it spends a real part of it (more than a single relation's share)
    assert alarms > samples * p_sample / test.C.shape[0]


def test_relations_doubtful_bits_prevent_a_wrong_culprit() -> None:
    ctx = context("seed-6")
    rel = Relations(ctx)
    test = rel.test_for(ctx.geometry.full_mask)
    assert test is not None
    # a syndrome with one relation far beyond its tolerance and one just at it
    ratio = np.zeros(test.C.shape[0])
    col = test.member[:, 0]
    ratio[col] = 10.0
    assert rel._decode(test, ratio) is not None and rel._decode(test, ratio).faults == (0,)
    other = np.flatnonzero(~col)[0]
    ratio[other] = 1.2  # doubtful: with it on, sensor 0 alone no longer explains the syndrome
    assert rel._decode(test, ratio) is None


def test_relations_scan_equals_step() -> None:
    ctx = context("seed-7")
    rng = np.random.default_rng(8)
    m = measurements(ctx.array.H, np.tile([3.0, 2.0, 1.0], (600, 1)), rng)
    m[300:, 5] += 0.3
    one, two = Relations(ctx), Relations(ctx)
    steps = [one.step(s) for s in samples(ctx, m)]
    blk = block(ctx, m)
    q, v = two.scan(blk)
    assert q == 300 and v is not None and v.isolated == (5,) == steps[300].isolated
    np.testing.assert_allclose(blk.statistic[:q], [s.statistic for s in steps[:q]], rtol=1e-12)
    np.testing.assert_allclose(blk.evidence[:q], [s.evidence for s in steps[:q]], rtol=1e-9)


def test_block_fields_are_all_documented() -> None:
    names = {f.name for f in dataclasses.fields(Block)}
    assert names == {
        "t",
        "m",
        "healthy",
        "geo",
        "y",
        "a_hat",
        "u",
        "p",
        "z",
        "D",
        "statistic",
        "threshold",
        "evidence",
    }
