"""Flight profiles: the true specific force in body axes over a flight, as plain arrays.

A profile is a list of `Segment` pieces over a base of small aerodynamic drag:

- ``burn``: the main engine along +x (0.5-3 g in the standard profile) with raised-cosine
  ignition and cut-off ramps and gimbal lateral components of a few percent, slowly rotating;
- ``translation``: a small-thruster pulse along +-y or +-z;
- ``attitude``: a rotation about an axis with rate ``w(tau) = w_max sin(pi tau / T)``; the
  sensors sit at the lever arm r from the centre of mass and feel
  ``a_lever = dw/dt x r + w x (w x r)``;
- ``coast``: nothing but the drag (coasts are the gaps between the other segments).

`FlightProfile.standard` draws a 40-60 minute flight from a seed; `FlightProfile.constant`
and `FlightProfile(segments, ...)` build short custom profiles for tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray
from fdir.validation import non_negative_float, positive_float

#: Standard gravity, m/s^2 (burn levels are quoted in g).
GRAVITY = 9.80665

SEGMENT_KINDS: tuple[str, ...] = ("burn", "coast", "translation", "attitude")


def _unit(name: str, v: Sequence[float] | npt.ArrayLike) -> FloatArray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ConfigurationError(f"{name}: expected 3 finite numbers, got {v!r}")
    norm = float(np.linalg.norm(a))
    if norm < 1e-12:
        raise ConfigurationError(f"{name}: {v!r} has zero length")
    out: FloatArray = a / norm
    return out


@dataclass(frozen=True)
class Segment:
    """One piece of a flight profile.

    Attributes
    ----------
    kind : str
        "burn", "translation", "attitude" or "coast".
    start, duration : float
        Seconds from the start of the flight.
    direction : tuple of 3 float
        Thrust axis (burn, translation) or rotation axis (attitude), body axes; normalised.
    magnitude : float
        Specific force, m/s^2 (burn, translation), or peak rate, rad/s (attitude).
    lateral : float
        Gimbal lateral component as a fraction of the burn level (burns only).
    ramp : float
        Rise and fall time of burns and pulses, s.
    phase : float
        Phase of the gimbal motion, rad.
    """

    kind: str
    start: float
    duration: float
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    magnitude: float = GRAVITY
    lateral: float = 0.0
    ramp: float = 0.5
    phase: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in SEGMENT_KINDS:
            raise ConfigurationError(
                f"segment kind: {self.kind!r} is not one of {', '.join(SEGMENT_KINDS)}"
            )
        for name in ("start", "duration", "magnitude", "lateral", "ramp", "phase"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ConfigurationError(f"segment {name}: {value!r} is not finite")
        if self.start < 0.0 or self.duration <= 0.0:
            raise ConfigurationError(
                f"segment {self.kind}: start {self.start!r} must be >= 0 and duration "
                f"{self.duration!r} > 0"
            )
        if self.magnitude < 0.0 or self.lateral < 0.0 or self.ramp < 0.0:
            raise ConfigurationError(
                f"segment {self.kind}: magnitude, lateral and ramp must be >= 0"
            )
        object.__setattr__(self, "direction", tuple(_unit("segment direction", self.direction)))


def _envelope(tau: FloatArray, duration: float, ramp: float) -> FloatArray:
    # Raised-cosine rise over `ramp` seconds, flat top, raised-cosine fall.
    if ramp <= 0.0:
        return np.ones_like(tau)
    r = min(ramp, duration / 2.0)
    rise = np.clip(tau / r, 0.0, 1.0)
    fall = np.clip((duration - tau) / r, 0.0, 1.0)
    out: FloatArray = 0.5 - 0.5 * np.cos(np.pi * np.minimum(rise, fall))
    return out


def _perpendicular(d: FloatArray) -> tuple[FloatArray, FloatArray]:
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    return e1, e2


class FlightProfile:
    """A flight: segments over a drag base, sampled into specific force by `specific_force`.

    Parameters
    ----------
    segments : sequence of Segment
        The pieces; overlapping segments add.
    duration : float
        Length of the flight, s.
    lever_arm : array_like, shape (3,)
        Position of the sensor block relative to the centre of mass, m.
    drag : float
        Aerodynamic drag along -x, m/s^2 (always present).
    gimbal_hz : float
        Frequency of the gimbal's lateral motion during burns.
    """

    def __init__(
        self,
        segments: Sequence[Segment],
        duration: float,
        lever_arm: npt.ArrayLike = (0.4, 0.1, -0.15),
        drag: float = 2e-3,
        gimbal_hz: float = 0.05,
    ) -> None:
        duration = positive_float("duration", duration, "s")
        arm = np.asarray(lever_arm, dtype=np.float64).reshape(-1)
        if arm.shape != (3,) or not np.all(np.isfinite(arm)):
            raise ConfigurationError(f"lever_arm: expected 3 finite numbers, got {lever_arm!r}")
        drag = non_negative_float("drag", drag, "m/s^2")
        gimbal_hz = non_negative_float("gimbal_hz", gimbal_hz, "Hz")
        for seg in segments:
            if not isinstance(seg, Segment):
                raise ConfigurationError(f"segments: {seg!r} is not a Segment")
        self.segments: tuple[Segment, ...] = tuple(segments)
        self.duration = float(duration)
        self.lever_arm: FloatArray = arm
        self.drag = float(drag)
        self.gimbal_hz = float(gimbal_hz)

    # -- construction -----------------------------------------------------------------------

    @classmethod
    def constant(
        cls,
        duration: float,
        magnitude: float = GRAVITY,
        direction: Sequence[float] = (1.0, 0.0, 0.0),
        ramp: float = 0.0,
    ) -> FlightProfile:
        """One burn along one direction for the whole flight, no drag, no lateral motion."""
        seg = Segment("burn", 0.0, duration, tuple(direction), magnitude, 0.0, ramp)  # type: ignore[arg-type]
        return cls([seg], duration, drag=0.0)

    @classmethod
    def standard(
        cls, duration: float, rng: np.random.Generator, lever_arm: npt.ArrayLike | None = None
    ) -> FlightProfile:
        """A seeded flight of burns, coasts, translation pulses and attitude manoeuvres.

        Burns along +x of 0.5-3 g for 20-240 s with 1-5 % gimbal lateral components; coasts of
        60-400 s between them, each with 1-4 translation pulses (0.05-0.5 m/s^2 along +-y or
        +-z, 2-20 s) and 0-2 attitude manoeuvres (1-5 deg/s, 20-60 s).
        """
        duration = positive_float("duration", duration, "s")
        segs: list[Segment] = []
        t = float(rng.uniform(20.0, 90.0))
        while t < duration:
            burn_len = float(rng.uniform(20.0, 240.0))
            level = float(rng.uniform(0.5, 3.0)) * GRAVITY
            segs.append(
                Segment(
                    "burn",
                    t,
                    min(burn_len, duration - t),
                    (1.0, 0.0, 0.0),
                    level,
                    lateral=float(rng.uniform(0.01, 0.05)),
                    ramp=float(rng.uniform(0.3, 1.5)),
                    phase=float(rng.uniform(0.0, 2.0 * math.pi)),
                )
            )
            t += burn_len
            coast = float(rng.uniform(60.0, 400.0))
            c0, c1 = t + 5.0, min(t + coast, duration) - 5.0
            for _ in range(int(rng.integers(1, 5))):
                length = float(rng.uniform(2.0, 20.0))
                if c1 - c0 <= length:
                    break
                s0 = float(rng.uniform(c0, c1 - length))
                axis = np.zeros(3)
                axis[int(rng.integers(1, 3))] = float(rng.choice([-1.0, 1.0]))
                mag = float(rng.uniform(0.05, 0.5))
                segs.append(Segment("translation", s0, length, tuple(axis), mag, ramp=0.2))  # type: ignore[arg-type]
            for _ in range(int(rng.integers(0, 3))):
                length = float(rng.uniform(20.0, 60.0))
                if c1 - c0 <= length:
                    break
                s0 = float(rng.uniform(c0, c1 - length))
                axis = rng.normal(size=3)
                rate = math.radians(float(rng.uniform(1.0, 5.0)))
                segs.append(Segment("attitude", s0, length, tuple(axis), rate, ramp=0.0))  # type: ignore[arg-type]
            t += coast
        arm = (0.4, 0.1, -0.15) if lever_arm is None else lever_arm
        return cls(segs, duration, lever_arm=arm)

    # -- sampling ---------------------------------------------------------------------------

    def specific_force(self, t: npt.ArrayLike) -> FloatArray:
        """True specific force at times t (s, ascending), shape (N, 3), m/s^2."""
        tt = np.asarray(t, dtype=np.float64).reshape(-1)
        a = np.zeros((tt.shape[0], 3))
        a[:, 0] -= self.drag
        for seg in self.segments:
            lo, hi = np.searchsorted(tt, [seg.start, seg.start + seg.duration])
            if hi <= lo:
                continue
            tau = tt[lo:hi] - seg.start
            d = np.asarray(seg.direction)
            if seg.kind == "burn":
                env = seg.magnitude * _envelope(tau, seg.duration, seg.ramp)
                a[lo:hi] += env[:, None] * d[None, :]
                if seg.lateral > 0.0:
                    e1, e2 = _perpendicular(d)
                    ph = 2.0 * math.pi * self.gimbal_hz * tau + seg.phase
                    lat = seg.lateral * env
                    a[lo:hi] += (lat * np.cos(ph))[:, None] * e1 + (lat * np.sin(ph))[:, None] * e2
            elif seg.kind == "translation":
                env = seg.magnitude * _envelope(tau, seg.duration, seg.ramp)
                a[lo:hi] += env[:, None] * d[None, :]
            elif seg.kind == "attitude":
                # w = w_max sin(pi tau / T) about d; dw/dt = w_max (pi / T) cos(pi tau / T)
                arg = np.pi * tau / seg.duration
                w = seg.magnitude * np.sin(arg)
                wdot = seg.magnitude * (np.pi / seg.duration) * np.cos(arg)
                r = self.lever_arm
                dxr = np.cross(d, r)
                dxdxr = np.cross(d, dxr)
                # a_lever = wdot (d x r) + w^2 d x (d x r)
                a[lo:hi] += wdot[:, None] * dxr[None, :] + (w * w)[:, None] * dxdxr[None, :]
        return a

    def __repr__(self) -> str:
        kinds = {k: sum(1 for s in self.segments if s.kind == k) for k in SEGMENT_KINDS}
        return f"FlightProfile(duration={self.duration:g} s, segments={kinds})"
