"""What a campaign trial is: fault kinds, seeds, the configuration, the flight and its faults.

A *trial* is one seeded flight of one layout with one injected fault (or none), diagnosed by
one method; everything here is deterministic from the trial's key and seed.

Seeds. The scenario of a trial depends on ``(seed, layout, fault, size, trial)`` and *not* on
the method: every method diagnoses exactly the same flights (common random numbers), so the
comparison between methods is paired and its noise is far smaller than with independent
flights. The key is turned into a ``numpy.random.SeedSequence`` spawn key with CRC-32 of the
names (Python's ``hash`` differs between processes), so one cell's flights do not depend on
which other cells run.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from fdir.errors import ConfigurationError
from fdir.flight_profile import GRAVITY, FlightProfile, Segment
from fdir.geometry import FloatArray
from fdir.scenario import Fault, Scenario

#: Fault kinds the campaign injects; ``none`` is the fault-free flight.
FAULT_KINDS: tuple[str, ...] = (
    "none",
    "bias",
    "scale",
    "ramp",
    "stuck",
    "dead",
    "noise",
    "spike",
    "sign",
    "bias2",
    "scale2",
)

#: Faults the pipeline sees in the data itself; their trials fly ``short_flight_s``.
SHORT_FAULTS = frozenset({"stuck", "dead"})

#: What a fault's ``size`` means, per kind (for the report).
SIZE_UNITS: dict[str, str] = {
    "none": "-",
    "bias": "noise sigma",
    "scale": "admissible scale-factor error",
    "ramp": "admissible scale-factor error (reached at the end of the ramp)",
    "stuck": "-",
    "dead": "-",
    "noise": "noise sigma (extra standard deviation)",
    "spike": "noise sigma (spike amplitude)",
    "sign": "-",
    "bias2": "noise sigma (two sensors, the second 1.5 times the first)",
    "scale2": "admissible scale-factor error (two sensors, the second 1.5 times the first)",
}


def _crc(text: str) -> int:
    return zlib.crc32(text.encode("utf-8")) & 0xFFFFFFFF


def size_key(size: float) -> int:
    """A stable integer for a fault size (its shortest float repr, CRC-32)."""
    return _crc(repr(float(size)))


def scenario_seed(seed: int, layout: str, fault: str, size: float, trial: int) -> int:
    """The 64-bit scenario seed of one trial, the same for every method.

    ``SeedSequence(seed, spawn_key=(crc(layout), crc(fault), crc(repr(size)), trial))``.
    """
    if int(seed) != seed or seed < 0:
        raise ConfigurationError(f"seed: {seed!r} must be an integer >= 0")
    if int(trial) != trial or trial < 0:
        raise ConfigurationError(f"trial: {trial!r} must be an integer >= 0")
    ss = np.random.SeedSequence(
        int(seed), spawn_key=(_crc(layout), _crc(fault), size_key(size), int(trial))
    )
    return int(ss.generate_state(1, dtype=np.uint64)[0])


def method_seed(seed: int, layout: str, fault: str, size: float, method: str, trial: int) -> int:
    """Seed of anything random inside a method (the full key, method included)."""
    if int(seed) != seed or seed < 0:
        raise ConfigurationError(f"seed: {seed!r} must be an integer >= 0")
    ss = np.random.SeedSequence(
        int(seed),
        spawn_key=(_crc(layout), _crc(fault), size_key(size), int(trial), _crc(method)),
    )
    return int(ss.generate_state(1, dtype=np.uint64)[0])


@dataclass(frozen=True, order=True)
class TrialKey:
    """Identity of one trial; the campaign sorts results by ``order`` of this key."""

    layout: str
    fault: str
    size: float
    method: str
    trial: int


@dataclass(frozen=True)
class FaultRecord:
    """One injected fault of the ground truth.

    Attributes
    ----------
    sensor : int
        Index of the faulty sensor.
    kind : str
        One of FAULT_KINDS other than ``none``.
    t_start : float
        Onset, seconds.
    t_end : float
        End (``inf`` when it lasts to the end of the flight).
    """

    sensor: int
    kind: str
    t_start: float
    t_end: float = math.inf


# -- methods, configuration -------------------------------------------------------------

#: Methods the campaign compares by default: the document's, ours, the default, the peers.
DEFAULT_METHODS: tuple[str, ...] = (
    "relations",
    "glt",
    "sequential",
    "combined",
    "px4",
    "ardupilot",
)
#: The project's default method (the one the acceptance compares with the peers).
PROJECT_METHOD = "combined"
PEER_METHODS: tuple[str, ...] = ("px4", "ardupilot")


@dataclass(frozen=True)
class CampaignConfig:
    """Everything a trial depends on besides its key and seed (recorded in the JSON).

    Attributes
    ----------
    rate_hz, noise_sigma : float
        Sample rate and white noise per sample (m/s^2), the error model's defaults
        (docs/fdir-runtime.md ("Scenario generator")).
    budget : float
        False alarms per hour every method's thresholds are set for in the fault trials.
    admissible_scale_error : float
        The unit of scale-factor fault sizes.
    flight_s : float
        Length of a fault trial's flight (the exercise profile needs at least 80 s).
    onset_min_s, onset_max_s : float
        The fault's onset is drawn uniformly in this interval.
    ramp_over_s : float
        A ramp reaches its size after this long.
    burst_s : float
        Noise bursts and spike trains last this long.
    spike_rate_hz : float
        Mean spikes per second of a spike train.
    fa_budget : float
        Budget of the false-alarm experiment (high enough to count alarms in a few hours).
    fa_flight_s : float
        Length of one fault-free flight of the false-alarm experiment.
    limit_spikes, limit_spacing_s : int, float
        Single-sample biases per flight of the statistical-limit experiment and their spacing.
    short_flight_s : float
        Flight length for the faults the pipeline sees in the data itself (stuck, dead): they
        need no manoeuvre, and the first 20 s of the exercise profile hold a coast and the
        start of the burn.
    """

    rate_hz: float = 200.0
    noise_sigma: float = 2e-3
    budget: float = 0.01
    admissible_scale_error: float = 1e-3
    flight_s: float = 80.0
    onset_min_s: float = 3.0
    onset_max_s: float = 8.0
    ramp_over_s: float = 60.0
    burst_s: float = 60.0
    spike_rate_hz: float = 2.0
    fa_budget: float = 36.0
    fa_flight_s: float = 600.0
    limit_spikes: int = 3000
    limit_spacing_s: float = 0.1
    short_flight_s: float = 20.0

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "noise_sigma",
            "budget",
            "admissible_scale_error",
            "ramp_over_s",
            "burst_s",
            "spike_rate_hz",
            "fa_budget",
            "fa_flight_s",
            "limit_spacing_s",
            "short_flight_s",
        ):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0.0:
                raise ConfigurationError(f"campaign {name}: {v!r} must be finite and > 0")
        if not 80.0 <= self.flight_s <= 86_400.0:
            raise ConfigurationError(
                f"campaign flight_s: {self.flight_s!r} outside [80, 86400] s (the exercise "
                "profile's manoeuvres end at 78 s)"
            )
        if (
            not 0.0
            <= self.onset_min_s
            <= self.onset_max_s
            < min(self.flight_s, self.short_flight_s)
        ):
            raise ConfigurationError(
                f"campaign onset: [{self.onset_min_s!r}, {self.onset_max_s!r}] must lie in "
                f"[0, min(flight_s, short_flight_s) = "
                f"{min(self.flight_s, self.short_flight_s)!r})"
            )
        if self.limit_spacing_s * self.rate_hz < 2.0:
            raise ConfigurationError(
                f"campaign limit_spacing_s: {self.limit_spacing_s!r} must hold at least 2 samples"
            )
        if int(self.limit_spikes) != self.limit_spikes or not 1 <= self.limit_spikes <= 10**7:
            raise ConfigurationError(
                f"campaign limit_spikes: {self.limit_spikes!r} must be an integer in [1, 1e7]"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# -- the flight and its faults -------------------------------------------------------------


def exercise_profile(rng: np.random.Generator, duration: float) -> FlightProfile:
    """The fault trials' flight: every axis excited once, all from the trial's seed.

    A coast (drag only) until 10 s; a main-engine burn along +x from 10 s to 30 s at 1-3 g
    with a 1-5 % gimbal lateral component; lateral translation burns of 1-2 m/s^2 along +-y
    (33-43 s) and +-z (46-56 s); an attitude manoeuvre of 1-5 deg/s about a random axis
    (58-78 s, lever-arm accelerations); then a coast to the end.

    A scale-factor fault shows only through its axis's own signal, so every axis gets one
    strong excitation here; the lateral burns are stronger than the standard profile's
    translation pulses (0.05-0.5 m/s^2, docs/fdir-runtime.md "Scenario generator"; the
    false-alarm flights), under which a lateral sensor's scale fault of a few 1e-3 stays far
    below the noise.
    """
    sign_y = float(rng.choice([-1.0, 1.0]))
    sign_z = float(rng.choice([-1.0, 1.0]))
    axis = rng.normal(size=3)
    segs = [
        Segment(
            "burn",
            10.0,
            20.0,
            (1.0, 0.0, 0.0),
            float(rng.uniform(1.0, 3.0)) * GRAVITY,
            lateral=float(rng.uniform(0.01, 0.05)),
            ramp=float(rng.uniform(0.3, 1.5)),
            phase=float(rng.uniform(0.0, 2.0 * math.pi)),
        ),
        Segment("translation", 33.0, 10.0, (0.0, sign_y, 0.0), float(rng.uniform(1.0, 2.0))),
        Segment("translation", 46.0, 10.0, (0.0, 0.0, sign_z), float(rng.uniform(1.0, 2.0))),
        Segment(
            "attitude",
            58.0,
            20.0,
            (float(axis[0]), float(axis[1]), float(axis[2]) + 1e-3),
            math.radians(float(rng.uniform(1.0, 5.0))),
            ramp=0.0,
        ),
    ]
    return FlightProfile(segs, duration)


def first_sensor(layout: str, fault: str, size: float, trial: int, n: int) -> int:
    """The faulty sensor of a trial: ``(trial + offset) mod n``, the offset from the cell.

    Consecutive trials of a cell take consecutive sensors (n trials cover every sensor once);
    the offset (CRC-32 of the cell's name) makes cells with fewer than n trials start at
    different sensors, so that a campaign covers them all.
    """
    offset = _crc(f"{layout}/{fault}/{float(size)!r}") % n
    return (int(trial) + offset) % n


def second_sensor(sensor: int, trial: int, n: int) -> int:
    """The partner of a double fault: every other sensor in turn as the trials go on."""
    return (sensor + 1 + (trial // n) % (n - 1)) % n


def make_faults(
    kind: str, size: float, sensor: int, onset: float, trial: int, cfg: CampaignConfig, n: int = 0
) -> tuple[list[Fault], list[FaultRecord]]:
    """The scenario faults and the ground-truth records of one campaign fault.

    Sizes: ``bias``, ``noise``, ``spike`` in noise sigmas; ``scale`` and ``ramp`` in
    admissible scale-factor errors (a ramp reaches its size after ``ramp_over_s``); ``stuck``,
    ``dead`` (absent data on even trials, NaN on odd ones) and ``sign`` take no size.
    ``bias2`` and ``scale2`` are two simultaneous faults of different sizes (``size`` and
    1.5 ``size``) on ``sensor`` and `second_sensor` (``n`` sensors in the layout).
    """
    if kind not in FAULT_KINDS:
        raise ConfigurationError(f"fault: {kind!r} is not one of {', '.join(FAULT_KINDS)}")
    s = float(size)
    if not math.isfinite(s) or s < 0.0:
        raise ConfigurationError(f"size: {size!r} must be finite and >= 0")
    sigma, e_adm = cfg.noise_sigma, cfg.admissible_scale_error
    end = math.inf
    if kind == "none":
        return [], []
    if kind == "bias":
        faults = [Fault.bias_step(sensor, onset, s * sigma)]
    elif kind == "scale":
        faults = [Fault.scale_step(sensor, onset, s * e_adm)]
    elif kind == "ramp":
        faults = [Fault.scale_ramp(sensor, onset, s * e_adm, cfg.ramp_over_s)]
    elif kind == "stuck":
        faults = [Fault.stuck(sensor, onset)]
    elif kind == "dead":
        faults = [Fault.dead(sensor, onset, "absent" if trial % 2 == 0 else "nan")]
    elif kind == "noise":
        end = onset + cfg.burst_s
        faults = [Fault.noise_burst(sensor, onset, end, max(s, 1e-9) * sigma)]
    elif kind == "spike":
        end = onset + cfg.burst_s
        faults = [Fault.spikes(sensor, onset, end, max(s, 1e-9) * sigma, cfg.spike_rate_hz)]
    elif kind == "sign":
        faults = [Fault.sign_flip(sensor, onset)]
    else:  # bias2, scale2
        if n < 2:
            raise ConfigurationError(f"n: {n!r} sensors, a double fault needs at least 2")
        other = second_sensor(sensor, trial, n)
        if kind == "bias2":
            faults = [
                Fault.bias_step(sensor, onset, s * sigma),
                Fault.bias_step(other, onset, 1.5 * s * sigma),
            ]
        else:
            faults = [
                Fault.scale_step(sensor, onset, s * e_adm),
                Fault.scale_step(other, onset, 1.5 * s * e_adm),
            ]
        return faults, [FaultRecord(sensor, kind, onset), FaultRecord(other, kind, onset)]
    return faults, [FaultRecord(sensor, kind, onset, end)]


def true_scale_factors(sc: Scenario) -> FloatArray:
    """True scale factors over the flight, shape (N, n): ``Kh (1 + e + d t + fault)``."""
    gain = 1.0 + sc.scale_error[None, :] + sc.t[:, None] * sc.drift[None, :]
    for f in sc.faults:
        j = int(f.sensor)
        on = (sc.t >= f.start) & (sc.t < f.end)
        if f.kind == "scale_step":
            gain[on, j] += f.size
        elif f.kind == "scale_ramp":
            gain[on, j] += f.size * (sc.t[on] - f.start)
    out: FloatArray = gain * sc.scale_factors[None, :]
    return out
