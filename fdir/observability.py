"""Which sensors' scale factors can be calibrated now, how well, and why not.

Two things decide it (see `fdir.arraycal` for the maths):

- **excitation**: the specific force along the sensor's axis must vary (its RMS about the mean
  over the monitor's memory): a scale factor multiplies the input, so with no input, or a
  constant one that a bias explains as well, nothing is learnt;
- **separability**: the array's relations must tell the sensor's error apart from the others'.
  The common mode of all sensors never is. Observability is therefore judged *relative to the
  reference set E*, the healthy sensors whose axes are excited: sensor i is observable when
  the recent data alone (the calibration's information matrix over its memory, no prior)
  give ``e_i - mean_E(e)`` with a small standard deviation. A sensor whose error can move
  together with others' without changing the data (a group that only ever sees one
  direction, apart from the rest) is *confounded*; the report names the group.

This is the "could a recalibration succeed now" question; the filter's own posterior standard
deviation (prior included, anchored over the whole healthy set) is what the estimate reports.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray
from fdir.validation import positive_float

__all__ = [
    "ObservabilityConfig",
    "ObservabilityReport",
    "SensorObservability",
    "assess",
]


@dataclass(frozen=True)
class ObservabilityConfig:
    """Thresholds of the observability monitor.

    Parameters
    ----------
    max_std : float
        A sensor is observable when the recent data give its relative error with at most this
        standard deviation.
    min_excitation_rms : float
        Smallest RMS specific force along the axis (about its mean) counted as excitation, m/s^2.
    min_information : float
        Eigenvalues of the information matrix below this (per unit of the state squared) count
        as zero: directions no data have seen.
    """

    max_std: float = 50e-6
    min_excitation_rms: float = 0.05
    min_information: float = 1e-10

    def __post_init__(self) -> None:
        for name, value, hi in (
            ("max_std", self.max_std, 0.5),
            ("min_excitation_rms", self.min_excitation_rms, 1e4),
            ("min_information", self.min_information, 1e6),
        ):
            if not (math.isfinite(value) and 0.0 < value <= hi):
                raise ConfigurationError(f"{name}: {value!r} outside (0, {hi:g}]")


@dataclass(frozen=True)
class SensorObservability:
    """Observability of one sensor's scale factor.

    Attributes
    ----------
    sensor : int
    label : str
    observable : bool
        True when the recent data determine its relative error well.
    recent_std : float
        Standard deviation of ``e_i - mean_E(e)`` from the recent data alone (inf when the
        data cannot determine it).
    excitation_rms : float
        RMS specific force along its axis about the mean, m/s^2.
    reason : str
        Why it is not observable (empty when it is).
    """

    sensor: int
    label: str
    observable: bool
    recent_std: float
    excitation_rms: float
    reason: str


@dataclass(frozen=True)
class ObservabilityReport:
    """Per-sensor observability at one time, relative to the reference set."""

    t: float
    sensors: tuple[SensorObservability, ...]
    reference: tuple[int, ...]

    @property
    def observable(self) -> npt.NDArray[np.bool_]:
        """Observable flags, shape (n,)."""
        return np.array([s.observable for s in self.sensors], dtype=bool)

    @property
    def recent_std(self) -> FloatArray:
        """Recent-data standard deviations, shape (n,)."""
        return np.array([s.recent_std for s in self.sensors])

    def summary(self) -> str:
        """One line per sensor, for logs and the CLI."""
        lines = []
        for s in self.sensors:
            state = "observable" if s.observable else "not observable"
            tail = f": {s.reason}" if s.reason else ""
            std = f"{s.recent_std * 1e6:.1f} ppm" if math.isfinite(s.recent_std) else "unknown"
            lines.append(
                f"{s.label}: {state}, std {std}, excitation {s.excitation_rms:.3g} m/s^2{tail}"
            )
        return "\n".join(lines)


def assess(
    labels: Sequence[str],
    information: npt.ArrayLike,
    excitation_rms: npt.ArrayLike,
    in_set: npt.ArrayLike | None = None,
    status: Sequence[str] | None = None,
    t: float = math.nan,
    config: ObservabilityConfig | None = None,
    unit: float = 1e-6,
) -> ObservabilityReport:
    """Decide, per sensor, whether its scale factor is observable now and why not.

    Parameters
    ----------
    labels : sequence of str, length n
    information : array_like, shape (k, k) with k >= n
        Information matrix of the state whose first n entries are the relative scale-factor
        errors in units of ``unit`` (the rest are nuisance states, e.g. biases, marginalised
        here). Data only, no prior.
    excitation_rms : array_like, shape (n,)
        RMS specific force along each axis about its mean, m/s^2.
    in_set : array_like of bool, shape (n,), optional
        Sensors in the healthy set (all when omitted).
    status : sequence of str, optional
        Health status per sensor, quoted when a sensor is out of the set.
    t : float
        Time of the report.
    config : ObservabilityConfig, optional
    unit : float
        Unit of the scale-factor errors in ``information`` (1e-6: ppm).
    """
    cfg = config if config is not None else ObservabilityConfig()
    n = len(labels)
    info = np.asarray(information, dtype=np.float64)
    exc = np.asarray(excitation_rms, dtype=np.float64).reshape(-1)
    if info.ndim != 2 or info.shape[0] != info.shape[1] or info.shape[0] < n:
        raise ConfigurationError(
            f"information: expected a square matrix of size >= {n}, got shape {info.shape}"
        )
    if not np.all(np.isfinite(info)):
        raise ConfigurationError("information: contains non-finite values")
    if exc.shape != (n,):
        raise ConfigurationError(f"excitation_rms: expected {n} values, got {exc.shape[0]}")
    member = np.ones(n, dtype=bool) if in_set is None else np.asarray(in_set, dtype=bool)
    if member.shape != (n,):
        raise ConfigurationError(f"in_set: expected {n} flags, got shape {member.shape}")
    if status is not None and len(status) != n:
        raise ConfigurationError(f"status: expected {n} values, got {len(status)}")
    unit = positive_float("unit", unit)
    excited = member & (exc >= cfg.min_excitation_rms)
    ref = np.flatnonzero(excited)
    std, confounded = _relative_std(info, n, ref, cfg.min_information)
    out = []
    for i in range(n):
        x_i = float(exc[i])
        s_i = float(std[i]) * unit
        reason = ""
        if not member[i]:
            why = f" ({status[i]})" if status is not None else ""
            reason = f"not in the healthy set{why}"
        elif not excited[i]:
            reason = (
                f"axis not excited: rms {x_i:.3g} m/s^2 about the mean along the axis "
                f"< {cfg.min_excitation_rms:g}"
            )
        elif ref.size < 2:
            reason = "no other excited sensor to compare with"
        elif i in confounded:
            group = [labels[k] for k in confounded[i]]
            reason = (
                f"confounded with {', '.join(group)}: their common error is unseen "
                "(excite another axis)"
            )
        elif not (s_i <= cfg.max_std):
            reason = (
                f"std {s_i * 1e6:.1f} ppm > {cfg.max_std * 1e6:.1f} ppm: more excitation needed"
            )
        out.append(
            SensorObservability(
                i, labels[i], not reason, s_i if excited[i] else math.inf, x_i, reason
            )
        )
    return ObservabilityReport(t, tuple(out), tuple(int(i) for i in ref))


def _relative_std(
    info: FloatArray, n: int, ref: npt.NDArray[np.intp], floor: float
) -> tuple[FloatArray, dict[int, list[int]]]:
    """Data-only std of ``e_i - mean_ref(e)`` for i in ref, and the confounded groups.

    The e-states outside ref are pinned (not estimated: an unexcited sensor's rows carry no
    information anyway); the nuisance states are free. Eigen-directions of the information
    below ``floor`` are unseen. ``g_i = delta_i - 1/|ref|`` is orthogonal to the common mode
    over ref, so that direction (unseen when only relations inform it) never counts; when g_i
    has a part along another unseen direction, sensor i is confounded with the sensors that
    share it. Otherwise ``var = sum over seen directions of (v.g)^2 / lambda``: the
    pseudo-inverse variance, the same in any basis of the unseen space.
    """
    std = np.full(n, np.inf)
    groups: dict[int, list[int]] = {}
    if ref.size < 2:
        return std, groups
    k = info.shape[0]
    rows = np.concatenate([ref, np.arange(n, k)]).astype(np.intp)
    j = info[np.ix_(rows, rows)]
    r = ref.size
    lam, vec = np.linalg.eigh(0.5 * (j + j.T))
    seen = lam >= floor
    for a, i in enumerate(ref.tolist()):
        g = np.zeros(rows.size)
        g[:r] = -1.0 / r
        g[a] += 1.0
        c = vec.T @ g
        unseen = ~seen & (np.abs(c) > 1e-6 * np.linalg.norm(g))
        if np.any(unseen):
            part = vec[:r, unseen] @ c[unseen]
            mine = part[a]
            groups[i] = [
                int(ref[b])
                for b in range(r)
                if b != a and part[b] * mine > 0.0 and abs(part[b]) >= 0.5 * abs(mine)
            ]
            if not groups[i]:
                groups[i] = [int(x) for x in ref.tolist() if x != i]
            continue
        std[i] = math.sqrt(float(np.sum(c[seen] ** 2 / lam[seen])))
    return std, groups
