"""The GLT's rival of a single offset on five sensors: two scale faults on other sensors.

With two parity dimensions any two independent parity columns span the parity space, so two
scale faults on sensors a and b explain every parity exactly; under an input along one axis
they look like one offset of a third sensor (`fdir.methods.glt.GLT.scale_pair_rivals`).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fdir import Pipeline, SensorArray
from fdir.errors import ConfigurationError
from fdir.methods.base import MethodContext, ParitySample
from fdir.methods.glt import GLT
from tests.fdir.helpers import SIGMA


def context(preset: str) -> MethodContext:
    return Pipeline(SensorArray.preset(preset)).context


def rivals_by_enumeration(s: ParitySample, j: int, limit: float) -> bool:
    """Every pair without j: solve ``p = V_a u_a k_a + V_b u_b k_b`` for the two relative scale
    errors and keep the pair when it explains p exactly and both are within the limit."""
    vs = s.geo.Vs
    for a, b in itertools.combinations(s.geo.members, 2):
        if j in (a, b):
            continue
        cols = np.column_stack([vs[:, a] * s.u[a], vs[:, b] * s.u[b]])
        if np.linalg.matrix_rank(cols) < 2:
            continue
        k = np.linalg.solve(cols, s.p)
        if np.all(np.abs(k) <= limit):
            return True
    return False


@pytest.mark.parametrize("preset", ["opt-5", "seed-5"])
def test_rivals_match_an_enumeration_of_the_pairs(preset: str) -> None:
    ctx = context(preset)
    glt = GLT(ctx)
    geo = ctx.geometry.get(ctx.geometry.full_mask)
    assert geo.dof == 2
    rng = np.random.default_rng(3)
    found = {True: 0, False: 0}
    for _ in range(400):
        a = rng.normal(0.0, 10.0, 3)
        m = ctx.array.H @ a + rng.normal(0.0, 1.0, ctx.n) * rng.choice([SIGMA, 0.05])
        s = ParitySample.from_measurements(geo, m, 0.0)
        j = int(rng.integers(ctx.n))
        expected = rivals_by_enumeration(s, j, glt.pair_scale_limit)
        assert glt.scale_pair_rivals(s.z, s.u, geo, j) == expected
        found[expected] += 1
    assert min(found.values()) >= 40  # both answers occur often


def test_no_rival_with_three_parity_dimensions() -> None:
    ctx = context("seed-6")
    geo = ctx.geometry.get(ctx.geometry.full_mask)
    m = ctx.array.H @ np.array([0.0, 0.0, 29.4])
    m[0] += 0.05
    s = ParitySample.from_measurements(geo, m, 0.0)
    assert not GLT(ctx).scale_pair_rivals(s.z, s.u, geo, 0)


def glt_names(
    ctx: MethodContext, a: np.ndarray, sensor: int, options: dict[str, float]
) -> set[int]:
    rng = np.random.default_rng(sensor)
    geo = ctx.geometry.get(ctx.geometry.full_mask)
    glt = GLT(ctx, options)
    named: set[int] = set()
    for k in range(300):
        m = ctx.array.H @ a + rng.normal(0.0, SIGMA, ctx.n)
        m[sensor] += 0.05
        named.update(glt.step(ParitySample.from_measurements(geo, m, k / ctx.rate_hz)).isolated)
    return named


@pytest.mark.parametrize("sensor", range(5))
def test_an_offset_under_a_burn_is_unisolated_and_in_a_coast_named(sensor: int) -> None:
    ctx = context("opt-5")
    burn, coast = np.array([29.4, 0.0, 0.0]), np.zeros(3)
    # under the burn two other sensors' scale errors of a few 1e-3 give the same parity
    assert glt_names(ctx, burn, sensor, {}) == set()
    # the single-fault preference (no rival pairs) names the sensor: the old guess
    assert glt_names(ctx, burn, sensor, {"pair_scale_limit": 0.0}) == {sensor}
    # in a coast scale faults have no parity: only the offset explains it
    assert glt_names(ctx, coast, sensor, {}) == {sensor}


def test_the_limit_is_validated() -> None:
    ctx = context("opt-5")
    with pytest.raises(ConfigurationError, match="pair_scale_limit"):
        GLT(ctx, {"pair_scale_limit": -1e-3})
    with pytest.raises(ConfigurationError, match="pair_scale_limit"):
        GLT(ctx, {"pair_scale_limit": 2.0})
