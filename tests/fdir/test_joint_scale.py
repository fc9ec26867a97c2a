"""fdir.joint_scale: the joint fit of every scale error and which fault sets explain it.

The normal equations are built here from their definition (sums over samples of
``diag(x) W diag(x)``), independently of the sequential test's running sums; consistency is
checked against a brute-force search over the free directions.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fdir import parity
from fdir.geometry import SensorArray
from fdir.joint_scale import (
    JointFit,
    certain_culprits,
    consistent,
    culprits,
    error_range,
    explains,
    joint_fit,
)

E0 = 3e-4
SIGMA = 2e-3
Z = 4.0
PRECISION = 8.75e-5


def normal_equations(
    h: np.ndarray, e: np.ndarray, samples: int = 600, seed: int = 1, axes: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """G and g of noise-free samples whose specific force spans ``axes`` directions."""
    rng = np.random.default_rng(seed)
    w = parity.projector(h / SIGMA)
    gram = np.zeros((h.shape[0],) * 2)
    g = np.zeros(h.shape[0])
    basis = np.eye(3)[:axes]
    for _ in range(samples):
        a = (rng.normal(size=axes) * 5.0) @ basis
        x = (h @ a) / SIGMA
        z = w @ (x * e)  # the parity a scale-error vector e makes, projected back
        gram += np.outer(x, x) * w
        g += x * z
    return gram, g


def fit_of(h: np.ndarray, e: np.ndarray, **kw: int) -> JointFit:
    gram, g = normal_equations(h, e, **kw)
    return joint_fit(gram, g, np.ones(h.shape[0]), E0, Z, PRECISION)


def brute_consistent(fit: JointFit, faulty: tuple[int, ...], steps: int = 4001) -> bool:
    """Search the free directions on a grid for a healthy complement.

    Free directions with disjoint supports (the per-axis common errors of the three-per-axis
    layout) are searched one at a time, the rest on a joint grid of at most two.
    """
    rows = fit.active.copy()
    rows[list(faulty)] = False
    e, tol, free = fit.estimate[rows], fit.tolerance[rows], fit.free[rows]
    m = free.shape[1]
    if m == 0:
        return bool(np.all(np.abs(e) <= tol))
    support = np.abs(fit.free) > 1e-9 * np.abs(fit.free).max()
    disjoint = m > 1 and not any(
        (support[:, i] & support[:, j]).any() for i, j in itertools.combinations(range(m), 2)
    )
    span = 4.0 * float(np.abs(fit.estimate).max() + tol.max()) / float(np.abs(free).max())
    if disjoint:
        covered = np.zeros(e.size, dtype=bool)
        for i in range(m):
            rows_i = support[rows, i]
            covered |= rows_i
            grid = np.linspace(-span, span, steps)
            col, ev, tv = free[rows_i, i], e[rows_i], tol[rows_i]
            ok = np.all(
                np.abs(ev[None, :] + grid[:, None] * col[None, :]) <= tv * (1 + 1e-6), axis=1
            )
            if not ok.any():
                return False
        return bool(np.all(np.abs(e[~covered]) <= tol[~covered]))
    assert m <= 2, "the brute force searches at most two joint free directions"
    grid = np.linspace(-span, span, steps if m == 1 else 801)
    for c in itertools.product(grid, repeat=m):
        if np.all(np.abs(e + free @ np.array(c)) <= tol * (1 + 1e-6)):
            return True
    return False


def test_the_joint_fit_recovers_every_scale_error_up_to_the_common_mode() -> None:
    h = SensorArray.preset("seed-9").H
    e = np.array([2e-3, 0, -1e-4, 5e-5, 0, 3e-3, 0, 0, 1e-4])
    fit = fit_of(h, e)
    assert fit.free.shape[1] == 1  # the common scale error
    direction = fit.free[:, 0] / np.linalg.norm(fit.free[:, 0])
    np.testing.assert_allclose(np.abs(direction), 1 / 3, atol=1e-6)
    # the estimate differs from e by the common mode only
    diff = fit.estimate - e
    np.testing.assert_allclose(diff - diff.mean(), 0.0, atol=1e-9)


def test_a_single_fault_is_explained_by_itself_alone() -> None:
    h = SensorArray.preset("seed-9").H
    e = np.zeros(9)
    e[4] = 2e-3
    fit = fit_of(h, e)
    assert consistent(fit, (4,))
    assert not consistent(fit, (2,))
    assert explains(fit, 4)
    assert not explains(fit, 2)


def test_two_faults_name_neither_a_third_sensor_nor_hide_behind_one() -> None:
    h = SensorArray.preset("seed-9").H
    e = np.zeros(9)
    e[[1, 6]] = [2e-3, 3e-3]
    fit = fit_of(h, e)
    assert not any(consistent(fit, (k,)) for k in range(9))
    assert consistent(fit, (1, 6))
    # each of the two may be named (it is in every pair that explains the window); no other
    assert explains(fit, 1) and explains(fit, 6)
    assert not any(explains(fit, k) for k in range(9) if k not in (1, 6))


def test_two_faults_on_one_axis_of_the_three_per_axis_layout_name_nobody() -> None:
    # x, x', x'' see the same axis: errors (2, 3, 0) e-3 are (0, 1, -2) e-3 or (-1, 0, -3) e-3
    # once the axis's common error is moved; every pair of the three explains the window
    h = SensorArray.preset("structural-9").H
    e = np.zeros(9)
    e[[3, 4]] = [2e-3, 3e-3]
    fit = fit_of(h, e)
    assert fit.free.shape[1] == 3  # one common error per axis
    assert all(consistent(fit, p) for p in [(3, 4), (3, 5), (4, 5)])
    assert not any(explains(fit, k) for k in range(9))
    # a single fault there is isolated
    e1 = np.zeros(9)
    e1[5] = -2.5e-3
    fit1 = fit_of(h, e1)
    assert explains(fit1, 5) and not explains(fit1, 3)


def test_an_excitation_along_one_axis_leaves_the_errors_free() -> None:
    h = SensorArray.preset("opt-5").H
    e = np.zeros(5)
    e[[2, 3]] = [2e-3, 3e-3]
    fit = fit_of(h, e, axes=1)
    assert fit.free.shape[1] > 1
    # with that much left free, a healthy sensor's single fault explains it as well
    assert consistent(fit, (0,))
    rich = fit_of(h, e)
    assert not consistent(rich, (0,))


@pytest.mark.parametrize("layout", ["seed-6", "opt-5", "structural-9", "opt-7"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_consistency_agrees_with_a_brute_force_search(layout: str, seed: int) -> None:
    h = SensorArray.preset(layout).H
    n = h.shape[0]
    rng = np.random.default_rng(seed)
    e: np.ndarray = np.asarray(rng.normal(scale=1e-4, size=n))
    pair = rng.choice(n, size=2, replace=False)
    e[pair] += rng.choice([-1, 1], size=2) * rng.uniform(1e-3, 3e-3, size=2)
    gram, g = normal_equations(h, e, samples=200, seed=seed)
    # noisy g: the estimate and its band as a window gives them
    g = g + rng.normal(size=n) * np.sqrt(np.diag(gram))
    fit = joint_fit(gram, g, np.ones(n), E0, Z, PRECISION)
    for faulty in [(), *((k,) for k in range(n)), tuple(int(i) for i in pair)]:
        assert consistent(fit, faulty) == brute_consistent(fit, faulty), faulty


def test_along_one_axis_a_single_fault_is_no_culprit_while_a_pair_without_it_explains() -> None:
    # opt-5 in a burn along x: any pair fits the parity, so the one healthy sensor whose single
    # fault explains the window is a guess that `culprits` makes and `certain_culprits` does not
    h = SensorArray.preset("opt-5").H
    e = np.zeros(5)
    e[[2, 3]] = [2e-3, 3e-3]
    fit = fit_of(h, e, axes=1)
    assert consistent(fit, (2, 3))
    assert culprits(fit) == [0]  # sensor 0 alone explains it too: a guess
    assert consistent(fit, (0,))
    assert certain_culprits(fit) == []
    # with the three axes excited, the pair is found and nobody else
    rich = fit_of(h, e)
    assert set(certain_culprits(rich)) <= {2, 3}


def certain_by_enumeration(fit: JointFit, n: int) -> list[int]:
    """The definition: the sensors common to every consistent fault set of one or two."""
    sets = [
        set(s)
        for size in (1, 2)
        for s in itertools.combinations(range(n), size)
        if fit.active[list(s)].all() and consistent(fit, s)
    ]
    return sorted(set.intersection(*sets)) if sets else []


@pytest.mark.parametrize("layout", ["seed-6", "opt-5", "structural-9", "seed-9"])
@pytest.mark.parametrize("axes", [1, 2, 3])
@pytest.mark.parametrize("seed", [1, 2])
def test_certain_culprits_are_common_to_every_explanation(
    layout: str, axes: int, seed: int
) -> None:
    h = SensorArray.preset(layout).H
    n = h.shape[0]
    rng = np.random.default_rng(seed)
    for faults in (1, 2):
        e: np.ndarray = np.asarray(rng.normal(scale=1e-4, size=n))
        bad = rng.choice(n, size=faults, replace=False)
        e[bad] += rng.choice([-1, 1], size=faults) * rng.uniform(1e-3, 3e-3, size=faults)
        gram, g = normal_equations(h, e, samples=200, seed=seed, axes=axes)
        g = g + rng.normal(size=n) * np.sqrt(np.diag(gram))
        fit = joint_fit(gram, g, np.ones(n), E0, Z, PRECISION)
        found = certain_culprits(fit)
        assert found == certain_by_enumeration(fit, n)
        # never a sensor outside the true fault set
        assert set(found) <= {int(i) for i in bad}


def brute_range(
    fit: JointFit, sensor: int, steps: int = 4001
) -> tuple[tuple[float, float] | None, float]:
    """Sensor's error over a grid of the free directions that keep every other one healthy,
    and how far the grid's coarseness may put it from the exact range."""
    rows = fit.active.copy()
    rows[sensor] = False
    e, tol, free = fit.estimate[rows], fit.tolerance[rows], fit.free[rows]
    m = free.shape[1]
    assert m <= 2, "the brute force searches at most two free directions"
    if m == 0:
        ok = bool(np.all(np.abs(e) <= tol))
        return ((float(fit.estimate[sensor]),) * 2 if ok else None), 0.0
    span = 4.0 * float(np.abs(fit.estimate).max() + tol.max()) / float(np.abs(free).max())
    grid = np.linspace(-span, span, steps if m == 1 else 801)
    # a thin feasible sliver may hold no grid point near its tip: three steps of slack
    slack = 3.0 * float(grid[1] - grid[0]) * float(np.abs(fit.free[sensor]).sum())
    values = [
        float(fit.estimate[sensor] + fit.free[sensor] @ np.array(c))
        for c in itertools.product(grid, repeat=m)
        if np.all(np.abs(e + free @ np.array(c)) <= tol * (1 + 1e-6))
    ]
    return ((min(values), max(values)) if values else None), slack


@pytest.mark.parametrize(
    ("layout", "axes"), [("opt-4", 3), ("opt-4", 2), ("opt-5", 3), ("seed-6", 2)]
)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_error_range_agrees_with_a_brute_force_search(layout: str, axes: int, seed: int) -> None:
    h = SensorArray.preset(layout).H
    n = h.shape[0]
    rng = np.random.default_rng(seed)
    e: np.ndarray = np.asarray(rng.normal(scale=1e-4, size=n))
    bad = int(rng.integers(n))
    e[bad] += float(rng.choice([-1, 1])) * rng.uniform(1e-3, 3e-3)
    gram, g = normal_equations(h, e, samples=200, seed=seed, axes=axes)
    g = g + rng.normal(size=n) * np.sqrt(np.diag(gram))
    fit = joint_fit(gram, g, np.ones(n), E0, Z, PRECISION)
    assert fit.free.shape[1] >= 1  # the common error at least: the case the range is for
    for sensor in range(n):
        got = error_range(fit, sensor)
        want, slack = brute_range(fit, sensor)
        assert (got is None) == (want is None), sensor
        if got is not None and want is not None:
            # the exact range holds the grid's, by at most the grid's slack beyond it
            assert got[0] <= want[0] + 1e-12 and got[1] >= want[1] - 1e-12
            assert got[0] >= want[0] - slack and got[1] <= want[1] + slack


def test_on_four_sensors_the_range_not_the_minimum_norm_estimate_measures_the_culprit() -> None:
    # the common error of the four sensors is free: the minimum-norm estimate spreads a 2e-3
    # fault of sensor 0 over all four (sensor 0 then looks smaller than its band allows), while
    # the explanations that keep sensors 1-3 healthy put it at 2e-3 within their bands
    h = SensorArray.preset("opt-4").H
    e = np.zeros(4)
    e[0] = 2e-3
    fit = fit_of(h, e)
    assert fit.free.shape[1] == 1
    assert culprits(fit) == [0]
    assert fit.estimate[0] < 2e-3 - fit.tolerance[0]
    bounds = error_range(fit, 0)
    assert bounds is not None
    lo, hi = bounds
    assert lo <= 2e-3 <= hi
    assert lo > 2e-3 - 2 * fit.tolerance[1:].max()
    # no explanation with a healthy sensor 0 and one other sensor faulty alone
    assert all(error_range(fit, j) is None for j in (1, 2, 3))
