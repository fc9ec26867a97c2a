"""Constants and synthetic flights shared by the fdir tests.

Import them as ``from tests.fdir.helpers import RATE, SIGMA`` (pytest runs with
``--import-mode=importlib`` from the repository root). The flights are pure functions of their
arguments and seed, so every test that uses one sees the same numbers it saw when it had its own
copy.
"""

from __future__ import annotations

import numpy as np

from fdir.geometry import SensorArray

#: Sample rate of the tests' flights (Hz).
RATE = 200.0
#: White-noise standard deviation of every sensor in the tests' flights (m/s^2).
SIGMA = 2e-3


def gentle_flight(array: SensorArray, samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A fault-free flight near 1 g along x with slow motion on every axis.

    Parameters
    ----------
    array
        The sensor array that measures it.
    samples
        Number of samples at :data:`RATE`.
    seed
        Seed of the measurement noise (``SIGMA`` on each sensor).

    Returns
    -------
    tuple of numpy.ndarray
        The times (samples,) and the measurements (samples, array.n).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(samples) / RATE
    a = np.column_stack([9.8 + np.sin(t), 0.3 * np.cos(0.5 * t), 0.1 * np.ones_like(t)])
    m = a @ array.H.T + rng.normal(0.0, SIGMA, size=(samples, array.n))
    return t, m


def burn_flight(
    seconds: float,
    seed: int,
    burn: float = 20.0,
    lateral: float = 1.0,
    *,
    period_s: float = 40.0,
    burn_s: float = 20.0,
    gates: tuple[tuple[float, float], tuple[float, float]] = ((3.0, 0.5), (3.0, 0.5)),
) -> np.ndarray:
    """Specific force of repeated main-engine burns along x with lateral pulses.

    Each ``period_s`` a burn of ``burn`` m/s^2 ramps up over 2 s, holds, and ramps down over
    the 2 s that end ``burn_s + 2`` s after its start; y and z carry square pulses of
    ``lateral`` m/s^2 (periods 7 s and 11 s) let through only while ``|sin(2 pi t / gate)|``
    exceeds the gate's level; the burn leaks 2 % into y and z with a 13-s gimbal wobble.
    The seed sets the burns' phase and the pulses' phases (drawn in that order).

    Parameters
    ----------
    seconds
        Length of the flight; samples at :data:`RATE`.
    seed
        Seed of the phases.
    burn
        Thrust of a burn (m/s^2).
    lateral
        Height of the lateral pulses (m/s^2); 0 for none.
    period_s
        Time from one burn's start to the next.
    burn_s
        Time from a burn's start to the start of its ramp down.
    gates
        For y and z: the period of the gating sine (s) and the level it must exceed.

    Returns
    -------
    numpy.ndarray
        Specific force, shape (samples, 3).
    """
    ramp_s = 2.0
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * RATE)) / RATE
    a = np.zeros((t.size, 3))
    phase = (t + rng.uniform(0, period_s)) % period_s
    a[:, 0] = burn * np.clip(np.minimum(phase, burn_s + ramp_s - phase) / ramp_s, 0.0, 1.0)
    for axis, (square_period, (gate_period, level)) in enumerate(
        zip((7.0, 11.0), gates, strict=True), 1
    ):
        square = np.sign(np.sin(2 * np.pi * t / square_period + rng.uniform(0, 6)))
        a[:, axis] = lateral * square * (np.abs(np.sin(2 * np.pi * t / gate_period)) > level)
    a[:, 1:] += 0.02 * a[:, :1] * np.sin(2 * np.pi * t / 13.0)[:, None]
    return a
