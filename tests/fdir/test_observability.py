"""Observability monitor (fdir.observability) against brute force and on flights."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir.arraycal import ArrayCalibrator
from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.observability import ObservabilityConfig, assess
from tests.fdir.helpers import RATE, SIGMA

LABELS = [f"s{i}" for i in range(6)]


def _info_without_common_mode(rng: np.random.Generator, n: int, rows: int) -> np.ndarray:
    """A random information matrix whose only null direction is (1, ..., 1)."""
    a = rng.normal(size=(rows, n))
    a -= a.mean(axis=1, keepdims=True)  # every row orthogonal to the common mode
    out: np.ndarray = a.T @ a
    return out


def test_relative_std_is_the_pseudo_inverse_variance() -> None:
    rng = np.random.default_rng(1)
    n = 6
    info = _info_without_common_mode(rng, n, 40) * 1e-2
    rep = assess(LABELS, info, np.ones(n))
    pinv = np.linalg.pinv(info)
    for i in range(n):
        g = -np.ones(n) / n
        g[i] += 1.0
        assert rep.sensors[i].recent_std == pytest.approx(math.sqrt(g @ pinv @ g) * 1e-6, rel=1e-8)
    assert rep.reference == tuple(range(n))


def test_nuisance_states_are_marginalised() -> None:
    # With a nuisance block, the e-part variance is that of the Schur complement.
    rng = np.random.default_rng(2)
    n, k = 6, 3
    a = rng.normal(size=(60, n + k))
    a[:, :n] -= a[:, :n].mean(axis=1, keepdims=True)
    info = a.T @ a
    rep = assess(LABELS, info, np.ones(n))
    schur = info[:n, :n] - info[:n, n:] @ np.linalg.solve(info[n:, n:], info[n:, :n])
    pinv = np.linalg.pinv(schur)
    for i in range(n):
        g = -np.ones(n) / n
        g[i] += 1.0
        assert rep.sensors[i].recent_std == pytest.approx(math.sqrt(g @ pinv @ g) * 1e-6, rel=1e-6)


def test_unexcited_and_excluded_sensors_and_the_reference_set() -> None:
    rng = np.random.default_rng(3)
    n = 6
    info = _info_without_common_mode(rng, n, 40)
    exc = np.array([1.0, 1.0, 0.01, 1.0, 1.0, 1.0])
    in_set = np.array([True, True, True, True, False, True])
    status = ["OK", "OK", "OK", "OK", "FAILED", "OK"]
    rep = assess(LABELS, info, exc, in_set=in_set, status=status, t=12.5)
    assert rep.t == 12.5
    assert rep.reference == (0, 1, 3, 5)
    assert rep.observable.tolist() == [True, True, False, True, False, True]
    assert rep.sensors[2].reason.startswith("axis not excited: rms 0.01 m/s^2")
    assert rep.sensors[4].reason == "not in the healthy set (FAILED)"
    assert math.isinf(rep.sensors[2].recent_std)
    # Relative to the reference set only: pin e_2 and e_4, then the pseudo-inverse.
    ref = [0, 1, 3, 5]
    pinv = np.linalg.pinv(info[np.ix_(ref, ref)])
    for a, i in enumerate(ref):
        g = -np.ones(len(ref)) / len(ref)
        g[a] += 1.0
        assert rep.sensors[i].recent_std == pytest.approx(math.sqrt(g @ pinv @ g) * 1e-6, rel=1e-8)
    assert "s2: not observable" in rep.summary()


def test_weak_information_needs_more_excitation() -> None:
    rng = np.random.default_rng(4)
    info = _info_without_common_mode(rng, 6, 40) * 1e-6  # std of the order of 1000 ppm
    rep = assess(LABELS, info, np.ones(6))
    assert not rep.observable.any()
    assert all("more excitation needed" in s.reason for s in rep.sensors)


def test_disconnected_groups_are_confounded() -> None:
    # structural-9 (three sensors per axis) flown with x burns and y pulses: the x triad and
    # the y triad never meet in a relation, so their common levels are unseen.
    array = SensorArray.preset("structural-9")
    rng = np.random.default_rng(5)
    t = np.arange(int(300 * RATE)) / RATE
    a = np.zeros((t.size, 3))
    a[:, 0] = 15.0 * (np.sin(2 * np.pi * t / 60.0) > 0)
    a[:, 1] = 1.0 * np.sign(np.sin(2 * np.pi * t / 7.0))
    m = a @ array.H.T + rng.normal(0.0, SIGMA, (t.size, 9))
    cal = ArrayCalibrator(array, np.ones(9), SIGMA)
    cal.update_many(t, m)
    rep = cal.observability()
    assert rep.reference == (0, 1, 2, 3, 4, 5)
    assert not rep.observable.any()
    assert "confounded with x', x''" in rep.sensors[0].reason
    assert "confounded with y, y''" in rep.sensors[4].reason
    for s in rep.sensors[6:]:
        assert s.reason.startswith("axis not excited")


def test_seed9_with_every_axis_excited_is_observable() -> None:
    array = SensorArray.preset("seed-9")
    rng = np.random.default_rng(6)
    t = np.arange(int(120 * RATE)) / RATE
    a = np.column_stack(
        [
            15.0 * (np.sin(2 * np.pi * t / 40.0) > 0),
            np.sign(np.sin(2 * np.pi * t / 7.0)),
            np.sign(np.sin(2 * np.pi * t / 11.0)),
        ]
    )
    m = a @ array.H.T + rng.normal(0.0, SIGMA, (t.size, 9))
    cal = ArrayCalibrator(array, np.ones(9), SIGMA)
    cal.update_many(t, m)
    rep = cal.observability()
    assert rep.observable.all(), rep.summary()
    assert np.all(rep.recent_std < 50e-6)
    # x sees 15 m/s^2 burns, y only 1 m/s^2 pulses: x is better known (relative to the mean
    # of all nine, which holds the lateral sensors too).
    assert rep.sensors[0].recent_std < rep.sensors[2].recent_std


def test_bad_input_is_rejected() -> None:
    info = np.eye(6)
    with pytest.raises(ConfigurationError, match="information: expected a square"):
        assess(LABELS, np.eye(5), np.ones(6))
    with pytest.raises(ConfigurationError, match="information: contains non-finite"):
        assess(LABELS, info * np.nan, np.ones(6))
    with pytest.raises(ConfigurationError, match="excitation_rms: expected 6"):
        assess(LABELS, info, np.ones(5))
    with pytest.raises(ConfigurationError, match="in_set: expected 6"):
        assess(LABELS, info, np.ones(6), in_set=[True])
    with pytest.raises(ConfigurationError, match="status: expected 6"):
        assess(LABELS, info, np.ones(6), status=["OK"])
    with pytest.raises(ConfigurationError, match="unit"):
        assess(LABELS, info, np.ones(6), unit=0.0)
    with pytest.raises(ConfigurationError, match="max_std"):
        ObservabilityConfig(max_std=0.0)
    with pytest.raises(ConfigurationError, match="min_excitation_rms"):
        ObservabilityConfig(min_excitation_rms=math.inf)
