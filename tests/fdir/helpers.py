"""Constants and synthetic flights shared by the fdir tests.

Import them as ``from tests.fdir.helpers import RATE, SIGMA`` (pytest runs with
``--import-mode=importlib`` from the repository root). The flights are pure functions of their
arguments and seed, so every test that uses one sees the same numbers it saw when it had its own
copy.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.geometry import SensorArray
from fdir.methods.base import Block, MethodContext, ParitySample
from fdir.reconstruction import GeometryTable
from fdir.thresholds import ThresholdSet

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


def method_context(name: str, budget: float = 0.01) -> MethodContext:
    array = SensorArray.preset(name)
    sigma = np.full(array.n, SIGMA)
    return MethodContext(
        array=array,
        sigma=sigma,
        rate_hz=RATE,
        geometry=GeometryTable(array, sigma),
        thresholds=ThresholdSet.build(max_dof=array.n - 3, rate_hz=RATE, false_alarm_budget=budget),
    )


def parity_samples(ctx: MethodContext, m: np.ndarray, t0: float = 0.0) -> list[ParitySample]:
    """Samples of the full set as the Pipeline would fill them (one product with the stack)."""
    geo = ctx.geometry.get(ctx.geometry.full_mask)
    n = ctx.n
    out = []
    for k, row in enumerate(m):
        s = ParitySample(n, geo)
        y = geo.stack @ row
        s.t = t0 + k / RATE
        s.m = row.copy()
        s.a_hat = y[:3]
        s.u = y[3 : 3 + n]
        s.p = y[3 + n : 3 + n + geo.dof]
        s.z = y[3 + n + geo.dof :]
        s.D = float(s.p @ s.p)
        if "y" in ParitySample.__slots__:
            s.y = y
        out.append(s)
    return out


def parity_block(ctx: MethodContext, m: np.ndarray) -> Block:
    """A Block of the full set as the Pipeline's fast path builds it."""
    geo = ctx.geometry.get(ctx.geometry.full_mask)
    y = m @ geo.stack.T
    n, r = ctx.n, geo.dof
    b = m.shape[0]
    p = y[:, 3 + n : 3 + n + r]
    values = {
        "t": np.arange(b) / RATE,
        "m": m,
        "healthy": np.ones(n, dtype=bool),
        "geo": geo,
        "y": y,
        "a_hat": y[:, :3],
        "u": y[:, 3 : 3 + n],
        "p": p,
        "z": y[:, 3 + n + r :],
        "D": np.einsum("ij,ij->i", p, p),
        "statistic": np.zeros(b),
        "threshold": np.zeros(b),
        "evidence": np.zeros((b, n)),
    }
    return Block(**{f.name: values[f.name] for f in dataclasses.fields(Block)})


def pulsed_burn_profile(seconds: float = 60.0) -> FlightProfile:
    """A 2 g burn along +x from 5 s, with lateral and axial translation pulses every 5 s."""
    segs = [Segment("burn", 5.0, seconds - 15.0, (1.0, 0.0, 0.0), 2 * GRAVITY, lateral=0.05)]
    for k in range(int((seconds - 15.0) // 5.0)):
        sgn = 1.0 if k % 2 == 0 else -1.0
        segs.append(Segment("translation", 5.0 + 5.0 * k, 4.0, (0.0, sgn, 0.0), 1.5, ramp=0.2))
        segs.append(Segment("translation", 7.5 + 5.0 * k, 4.0, (0.0, 0.0, sgn), 1.5, ramp=0.2))
        segs.append(Segment("translation", 6.0 + 5.0 * k, 3.0, (sgn, 0.0, 0.0), 3.0, ramp=0.2))
    return FlightProfile(segs, seconds)
