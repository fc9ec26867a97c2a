"""Scenario generator: a seeded flight through a sensor array, with errors and faults.

Everything is deterministic from the seed and comes out as plain arrays (for tests, the demo,
the simulator and the benchmarks). The raw output of sensor i (as in docs/fdir-runtime.md,
"Scenario generator") is

    f_i(t) = Kh_i [ (1 + e_i + d_i t) h_i . a(t) + b_i + n_i(t) ]

with the document's error model: scale-factor error ``e_i ~ N(m_p, s_p)``, a drift ``d_i``
uniform in ``+-drift_max`` per hour, a random component ``b_i ~ N(m_dy, s_dy)`` and white
noise ``n_i ~ N(0, sigma)`` (all in acceleration units; ``Kh_i`` is the believed scale factor).
Then the faults (`Fault`) are applied on top, each on one sensor from ``start`` to ``end``.

Independent random streams (spawned from the seed) drive the profile, the sensor errors, the
noise and the faults, so adding a fault does not change the noise of a scenario.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from fdir.errors import ConfigurationError
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.geometry import FloatArray, SensorArray

BoolArray = npt.NDArray[np.bool_]

__all__ = ["FAULT_TYPES", "GRAVITY", "ErrorModel", "Fault", "FlightProfile", "Scenario", "Segment"]

#: Fault types the generator injects.
FAULT_TYPES: tuple[str, ...] = (
    "scale_step",
    "scale_ramp",
    "bias_step",
    "stuck",
    "dead",
    "noise_burst",
    "spikes",
    "sign_flip",
)

#: Whether a fault type is a scale-factor fault (recalibration can repair it).
SCALE_FAULTS = frozenset({"scale_step", "scale_ramp"})


@dataclass(frozen=True)
class ErrorModel:
    """The document's sensor error model (stated with these defaults in docs/fdir-runtime.md).

    Attributes
    ----------
    noise_sigma : float
        White noise per sample, m/s^2 (2e-3 at 200 Hz).
    scale_mean, scale_sigma : float
        ``m_p``, ``s_p`` of the relative scale-factor error at the start (0, 50 ppm).
    drift_max : float
        Largest scale-factor drift, relative per hour (100 ppm/h); each sensor draws its drift
        uniformly in ``[-drift_max, drift_max]``.
    bias_mean, bias_sigma : float
        ``m_dy``, ``s_dy`` of the random component (a constant offset per sensor), m/s^2.
    """

    noise_sigma: float = 2e-3
    scale_mean: float = 0.0
    scale_sigma: float = 50e-6
    drift_max: float = 100e-6
    bias_mean: float = 0.0
    bias_sigma: float = 1e-4

    def __post_init__(self) -> None:
        for name in ("noise_sigma", "scale_mean", "scale_sigma", "drift_max"):
            v = getattr(self, name)
            if not math.isfinite(v) or (name != "scale_mean" and v < 0.0):
                raise ConfigurationError(f"error model {name}: {v!r} must be finite and >= 0")
        for name in ("bias_mean", "bias_sigma"):
            v = getattr(self, name)
            if not math.isfinite(v) or (name == "bias_sigma" and v < 0.0):
                raise ConfigurationError(f"error model {name}: {v!r} must be finite (sigma >= 0)")

    @classmethod
    def ideal(cls, noise_sigma: float = 2e-3) -> ErrorModel:
        """Only white noise: no scale-factor error, drift or offset."""
        return cls(noise_sigma, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Fault:
    """One injected fault: a ground-truth record as well as the injection order.

    Build with the class methods (`scale_step`, `scale_ramp`, `bias_step`, `stuck`, `dead`,
    `noise_burst`, `spikes`, `sign_flip`). ``sensor`` is an index or a label (resolved by the
    Scenario); ``end`` is exclusive and infinite by default.

    Attributes
    ----------
    kind : str
        One of FAULT_TYPES.
    sensor : int or str
    start, end : float
        Active for ``start <= t < end``, s.
    size : float
        scale_step: relative error e (K = Kh (1 + e)); scale_ramp: slope, relative per second;
        bias_step: m/s^2; noise_burst: added noise sigma, m/s^2; spikes: spike amplitude,
        m/s^2; stuck: the held value in raw units (NaN = hold the last output before start);
        dead and sign_flip: unused.
    rate_hz : float
        spikes: mean number of spikes per second.
    mode : str
        dead: "absent" (no data, present = False) or "nan" (present, value NaN).
    """

    kind: str
    sensor: int | str
    start: float
    end: float = math.inf
    size: float = 0.0
    rate_hz: float = 0.0
    mode: str = ""

    def __post_init__(self) -> None:
        if self.kind not in FAULT_TYPES:
            raise ConfigurationError(
                f"fault kind: {self.kind!r} is not one of {', '.join(FAULT_TYPES)}"
            )
        if not math.isfinite(self.start) or self.start < 0.0:
            raise ConfigurationError(f"fault {self.kind} start: {self.start!r} must be >= 0 s")
        if math.isnan(self.end) or self.end <= self.start:
            raise ConfigurationError(
                f"fault {self.kind} end: {self.end!r} must be after start {self.start!r}"
            )
        if self.kind != "stuck" and not math.isfinite(self.size):
            raise ConfigurationError(f"fault {self.kind} size: {self.size!r} is not finite")
        if self.kind in ("noise_burst", "spikes") and self.size <= 0.0:
            raise ConfigurationError(f"fault {self.kind} size: {self.size!r} must be > 0")
        if self.kind == "spikes" and not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ConfigurationError(f"fault spikes rate_hz: {self.rate_hz!r} must be > 0")
        if self.kind == "dead" and self.mode not in ("absent", "nan"):
            raise ConfigurationError(f"fault dead mode: {self.mode!r} must be 'absent' or 'nan'")

    @property
    def is_scale_factor(self) -> bool:
        """True for the faults a recalibration can repair (scale_step, scale_ramp)."""
        return self.kind in SCALE_FAULTS

    # -- builders ---------------------------------------------------------------------------

    @classmethod
    def scale_step(
        cls, sensor: int | str, start: float, size: float, end: float = math.inf
    ) -> Fault:
        """``K = Kh (1 + size)`` from start."""
        return cls("scale_step", sensor, start, end, size)

    @classmethod
    def scale_ramp(
        cls,
        sensor: int | str,
        start: float,
        reach: float,
        over: float,
        end: float = math.inf,
    ) -> Fault:
        """Scale-factor error growing linearly: ``reach`` after ``over`` seconds, and on."""
        if not math.isfinite(over) or over <= 0.0:
            raise ConfigurationError(f"fault scale_ramp over: {over!r} must be > 0 s")
        return cls("scale_ramp", sensor, start, end, reach / over)

    @classmethod
    def bias_step(
        cls, sensor: int | str, start: float, size: float, end: float = math.inf
    ) -> Fault:
        """An offset of ``size`` m/s^2 from start."""
        return cls("bias_step", sensor, start, end, size)

    @classmethod
    def stuck(
        cls, sensor: int | str, start: float, value: float = math.nan, end: float = math.inf
    ) -> Fault:
        """The output freezes (at ``value`` in raw units, or the last output before start)."""
        return cls("stuck", sensor, start, end, value)

    @classmethod
    def dead(
        cls, sensor: int | str, start: float, mode: str = "absent", end: float = math.inf
    ) -> Fault:
        """No data ("absent") or NaN values ("nan") from start."""
        return cls("dead", sensor, start, end, 0.0, 0.0, mode)

    @classmethod
    def noise_burst(cls, sensor: int | str, start: float, end: float, sigma: float) -> Fault:
        """Extra white noise of ``sigma`` m/s^2 between start and end."""
        return cls("noise_burst", sensor, start, end, sigma)

    @classmethod
    def spikes(
        cls, sensor: int | str, start: float, end: float, size: float, rate_hz: float
    ) -> Fault:
        """Single-sample spikes of +-size m/s^2 at random samples, ``rate_hz`` per second."""
        return cls("spikes", sensor, start, end, size, rate_hz)

    @classmethod
    def sign_flip(cls, sensor: int | str, start: float, end: float = math.inf) -> Fault:
        """The output changes sign (a reversed connection)."""
        return cls("sign_flip", sensor, start, end)


class Scenario:
    """A seeded flight through an array: true specific force, raw outputs, faults.

    Parameters
    ----------
    array : SensorArray
        Layout; ``array.scale_factors`` are the believed scale factors Kh unless
        ``scale_factors`` is given.
    seed : int
        Seed of every random draw.
    duration : float, optional
        Seconds; default drawn from the seed between 40 and 60 minutes (ignored when a
        profile is given).
    rate_hz : float
        Sample rate (200 Hz).
    profile : FlightProfile, optional
        Default `FlightProfile.standard` from the seed.
    errors : ErrorModel, optional
        Default `ErrorModel()` (the numbers of docs/fdir-runtime.md).
    faults : sequence of Fault
        Injected faults (sensor given by index or label).
    scale_factors : array_like, shape (n,), optional
        Believed scale factors Kh (raw units per m/s^2).

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times, s (``k / rate_hz``).
    specific_force : ndarray, shape (N, 3)
        True specific force, m/s^2.
    raw : ndarray, shape (N, n)
        Raw outputs (NaN where a "nan" dead fault is active).
    present : ndarray of bool, shape (N, n)
        False where a sensor delivered no data.
    faults : tuple of Fault
        The ground-truth fault log (sensors resolved to indices).
    scale_factors : ndarray, shape (n,)
        Believed Kh.
    scale_error, drift, offset : ndarray, shape (n,)
        The healthy error model's draws: e_i, d_i (relative per second), b_i (m/s^2).
    """

    def __init__(
        self,
        array: SensorArray,
        seed: int = 0,
        duration: float | None = None,
        rate_hz: float = 200.0,
        profile: FlightProfile | None = None,
        errors: ErrorModel | None = None,
        faults: Sequence[Fault] = (),
        scale_factors: npt.ArrayLike | None = None,
    ) -> None:
        if not isinstance(array, SensorArray):
            raise ConfigurationError(f"array: expected a SensorArray, got {type(array).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigurationError(f"seed: {seed!r} must be an integer >= 0")
        if not math.isfinite(rate_hz) or not 1.0 <= rate_hz <= 100_000.0:
            raise ConfigurationError(f"rate_hz: {rate_hz!r} must lie in [1, 100000] Hz")
        n = array.n
        kh = array.scale_factors if scale_factors is None else np.asarray(scale_factors, float)
        kh = np.array(kh, dtype=np.float64).reshape(-1)
        if kh.shape != (n,) or not np.all(np.isfinite(kh)) or np.any(kh <= 0.0):
            raise ConfigurationError(f"scale_factors: expected {n} finite values > 0, got {kh!r}")
        streams = np.random.SeedSequence(int(seed)).spawn(4)
        rng_profile, rng_errors, rng_noise, rng_faults = (np.random.default_rng(s) for s in streams)
        if profile is None:
            if duration is None:
                duration = float(rng_profile.uniform(2400.0, 3600.0))
            if not math.isfinite(duration) or not 0.0 < duration <= 86_400.0:
                raise ConfigurationError(f"duration: {duration!r} must lie in (0, 86400] s")
            profile = FlightProfile.standard(duration, rng_profile)
        elif not isinstance(profile, FlightProfile):
            raise ConfigurationError(f"profile: expected a FlightProfile, got {profile!r}")
        model = ErrorModel() if errors is None else errors
        if not isinstance(model, ErrorModel):
            raise ConfigurationError(f"errors: expected an ErrorModel, got {model!r}")

        self.array = array
        self.seed = int(seed)
        self.rate_hz = float(rate_hz)
        self.profile = profile
        self.errors = model
        self.scale_factors: FloatArray = kh
        count = math.floor(profile.duration * rate_hz + 1e-9)
        self.t: FloatArray = np.arange(count, dtype=np.float64) / rate_hz
        self.specific_force: FloatArray = profile.specific_force(self.t)

        # healthy error model
        self.scale_error: FloatArray = rng_errors.normal(model.scale_mean, model.scale_sigma, n)
        self.drift: FloatArray = rng_errors.uniform(-model.drift_max, model.drift_max, n) / 3600.0
        self.offset: FloatArray = rng_errors.normal(model.bias_mean, model.bias_sigma, n)
        proj = self.specific_force @ array.H.T  # h_i . a, (N, n)
        gain = 1.0 + self.scale_error[None, :] + self.t[:, None] * self.drift[None, :]
        m = gain * proj
        m += self.offset[None, :]
        m += rng_noise.normal(0.0, model.noise_sigma, (count, n))
        self.present: BoolArray = np.ones((count, n), dtype=bool)

        resolved = tuple(self._resolve(f) for f in faults)
        # scale faults act on the true part, additive ones on the output, then the output
        # corruptions (sign flip, stuck, dead) in that order.
        order = {k: i for i, k in enumerate(FAULT_TYPES)}
        order.update(sign_flip=5, stuck=6, dead=7, noise_burst=3, spikes=4)
        for f in sorted(resolved, key=lambda f: order[f.kind]):
            lo, hi = np.searchsorted(self.t, [f.start, f.end])
            if hi <= lo:
                continue
            j = int(f.sensor)
            if f.kind == "scale_step":
                m[lo:hi, j] += f.size * proj[lo:hi, j]
            elif f.kind == "scale_ramp":
                m[lo:hi, j] += f.size * (self.t[lo:hi] - f.start) * proj[lo:hi, j]
            elif f.kind == "bias_step":
                m[lo:hi, j] += f.size
            elif f.kind == "noise_burst":
                m[lo:hi, j] += rng_faults.normal(0.0, f.size, hi - lo)
            elif f.kind == "spikes":
                hits = rng_faults.random(hi - lo) < f.rate_hz / rate_hz
                signs = rng_faults.choice([-1.0, 1.0], size=hi - lo)
                m[lo:hi, j] += np.where(hits, f.size * signs, 0.0)
            elif f.kind == "sign_flip":
                m[lo:hi, j] *= -1.0
            elif f.kind == "stuck":
                if math.isnan(f.size):
                    held = m[lo - 1, j] if lo > 0 else m[lo, j]
                else:
                    held = f.size / kh[j]
                m[lo:hi, j] = held
            elif f.kind == "dead":
                if f.mode == "absent":
                    self.present[lo:hi, j] = False
                    m[lo:hi, j] = 0.0
                else:
                    m[lo:hi, j] = np.nan
        self.raw: FloatArray = m * kh[None, :]
        self.faults: tuple[Fault, ...] = resolved

    def _resolve(self, fault: Fault) -> Fault:
        if not isinstance(fault, Fault):
            raise ConfigurationError(f"faults: {fault!r} is not a Fault")
        s = fault.sensor
        if isinstance(s, str):
            index = self.array.index(s)
        elif isinstance(s, (int, np.integer)) and not isinstance(s, bool):
            index = int(s)
            if not 0 <= index < self.array.n:
                raise ConfigurationError(
                    f"fault {fault.kind} sensor: {s!r} outside 0..{self.array.n - 1}"
                )
        else:
            raise ConfigurationError(f"fault {fault.kind} sensor: {s!r} is not an index or label")
        return replace(fault, sensor=index)

    # -- views ------------------------------------------------------------------------------

    @property
    def n(self) -> int:
        """Number of sensors."""
        return self.array.n

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def fault_mask(self) -> BoolArray:
        """(N, n) bool: True where a fault is active on a sensor."""
        mask = np.zeros(self.raw.shape, dtype=bool)
        for f in self.faults:
            lo, hi = np.searchsorted(self.t, [f.start, f.end])
            mask[lo:hi, int(f.sensor)] = True
        return mask

    def ideal_raw(self) -> FloatArray:
        """(N, n): what error-free sensors with scale factors Kh would output, ``Kh H a``."""
        out: FloatArray = (self.specific_force @ self.array.H.T) * self.scale_factors[None, :]
        return out

    def index_at(self, t: float) -> int:
        """Index of the first sample at or after time t."""
        return int(np.searchsorted(self.t, t))

    def __repr__(self) -> str:
        return (
            f"Scenario(array={self.array.name!r}, seed={self.seed}, samples={len(self)}, "
            f"faults={len(self.faults)})"
        )
