"""The interface every diagnosis method implements, driven by `fdir.Pipeline` each sample.

Division of labour
------------------
The Pipeline owns the per-sensor health state machine (OK, SUSPECT, FAILED, ...), persistence
(confirmation and clearing), the estimate, reconstruction and events. A method owns only its
test: each sample it gets the measurements in acceleration units and the quantities already
computed from them for the set of sensors in use, and it answers with a `Verdict`: the test
statistic and threshold, per-sensor evidence, whether a fault is detected, and which sensors
(if any) it blames for this sample. Methods keep whatever running state they need (windows,
CUSUMs) and forget it on `reset`, which the Pipeline calls whenever the set of healthy sensors
changes.

Writing a method
----------------
::

    from fdir.methods import register_method
    from fdir.methods.base import DiagnosisMethod, ParitySample, Verdict

    @register_method("mine")
    class Mine(DiagnosisMethod):
        def __init__(self, context, options):
            super().__init__(context, options)
            self.k = self.take_option("k", 3.0)      # validated, unknown names rejected
            self.finish_options()

        def step(self, s: ParitySample) -> Verdict:
            stat = s.D                                # chi-square of the parity vector
            ...
            return Verdict(stat, thr, evidence, alarm, isolated=(j,))

then list the module in `fdir.methods.METHOD_MODULES` under its name so
``Pipeline(..., method="mine")`` finds it (only that module is imported for it).

Rules: `step` must not keep references to the arrays of a `ParitySample` (they are reused every
sample), must not raise on finite input, and must be deterministic. `scan` is an optional fast
path for `Pipeline.run` (vectorised over a block of samples with one fixed set of sensors); the
default loops over `step`, so a method is correct without it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from fdir.errors import ConfigurationError
from fdir.geometry import FloatArray, SensorArray
from fdir.reconstruction import GeometryTable, SubsetGeometry
from fdir.thresholds import ThresholdSet

BoolArray = npt.NDArray[np.bool_]

#: Fault types a method may attach to an isolation (``Verdict.kind``); the Pipeline adds
#: "sign" (gain reversed), "stuck", "dead", "noisy" and "intermittent" from its own evidence.
FAULT_KINDS: tuple[str, ...] = (
    "scale",
    "sign",
    "bias",
    "stuck",
    "dead",
    "noisy",
    "intermittent",
    "unknown",
)


@dataclass(frozen=True, eq=False)
class MethodContext:
    """What a method may precompute from; fixed for the Pipeline's life.

    Attributes
    ----------
    array : SensorArray
        The layout (``array.H`` is H, n x 3).
    sigma : ndarray, shape (n,)
        Noise standard deviation of each sensor's measurement m (m/s^2).
    rate_hz : float
        Sample rate.
    geometry : GeometryTable
        Precomputed matrices of every sensor subset (`fdir.reconstruction.SubsetGeometry`).
    thresholds : ThresholdSet
        The thresholds derived from the false-alarm budget and the admissible errors.
    """

    array: SensorArray
    sigma: FloatArray
    rate_hz: float
    geometry: GeometryTable
    thresholds: ThresholdSet

    @property
    def n(self) -> int:
        """Number of sensors."""
        return self.array.n


class ParitySample:
    """One sample as a method sees it. The Pipeline reuses this object: copy what you keep.

    Attributes (n sensors, r = dof)
    ----------
    t : float
        Time, s (strictly increasing).
    m : ndarray, shape (n,)
        Measurements in acceleration units ``m = f / Kh``; zero where not usable.
    usable : ndarray of bool, shape (n,)
        The sensor delivered a finite, plausible value this sample.
    healthy : ndarray of bool, shape (n,)
        The sensor is in service (OK or SUSPECT).
    geo : SubsetGeometry
        Matrices of the active set ``healthy & usable`` (``geo.mask``, ``geo.dof``, ...).
    a_hat : ndarray, shape (3,)
        Least-squares specific force from the active set.
    u : ndarray, shape (n,)
        ``H a_hat``: every sensor's axis reading rebuilt from the active set.
    p : ndarray, shape (r,)
        Whitened parity vector (unit noise variance per component when healthy).
    z : ndarray, shape (n,)
        ``z_j = v_j . p``; the single-fault statistic is ``z_j^2 / w_jj``.
    D : float
        ``p . p``: chi-square with r degrees of freedom when healthy.
    y : ndarray, shape (3 + n + r + n,)
        ``[a_hat, u, p, z]`` stacked (``geo.stack @ m``); the fields above are views of it.
    """

    __slots__ = ("D", "a_hat", "geo", "healthy", "m", "p", "t", "u", "usable", "y", "z")

    def __init__(self, n: int, geo: SubsetGeometry) -> None:
        self.t = math.nan
        self.m: FloatArray = np.zeros(n)
        self.usable: BoolArray = np.ones(n, dtype=bool)
        self.healthy: BoolArray = np.ones(n, dtype=bool)
        self.geo = geo
        self.a_hat: FloatArray = np.zeros(3)
        self.u: FloatArray = np.zeros(n)
        self.p: FloatArray = np.zeros(max(geo.dof, 0))
        self.z: FloatArray = np.zeros(n)
        self.D = 0.0
        self.y: FloatArray = np.zeros(3 + 2 * n + max(geo.dof, 0))

    @classmethod
    def from_measurements(cls, geo: SubsetGeometry, m: FloatArray, t: float = 0.0) -> ParitySample:
        """A sample of measurements m (n,) with every sensor of ``geo`` usable and healthy."""
        n = m.shape[0]
        s = cls(n, geo)
        y = geo.stack @ m
        r = geo.dof
        s.t, s.m, s.y = t, m, y
        s.a_hat, s.u = y[:3], y[3 : 3 + n]
        s.p, s.z = y[3 + n : 3 + n + r], y[3 + n + r :]
        s.D = float(s.p @ s.p)
        s.healthy = np.ones(n, dtype=bool)
        s.usable = s.healthy
        return s


@dataclass(frozen=True, eq=False)
class Block:
    """Samples ``[0, B)`` of a block for `DiagnosisMethod.scan`, all with one active set.

    The fields are the vectorised counterparts of `ParitySample`: ``t`` (B,), ``m`` (B, n),
    ``y`` (B, 3 + n + r + n) and its column views ``a_hat`` (B, 3), ``u`` (B, n), ``p``
    (B, r), ``z`` (B, n), and ``D`` (B,); every sensor of
    ``geo`` is usable in every sample and ``healthy`` is fixed. ``statistic``, ``threshold``
    (B,) and ``evidence`` (B, n) are output arrays the method fills for the samples it
    processes.
    """

    t: FloatArray
    m: FloatArray
    healthy: BoolArray
    geo: SubsetGeometry
    y: FloatArray
    a_hat: FloatArray
    u: FloatArray
    p: FloatArray
    z: FloatArray
    D: FloatArray
    statistic: FloatArray
    threshold: FloatArray
    evidence: FloatArray

    @classmethod
    def from_stack(
        cls,
        t: FloatArray,
        m: FloatArray,
        healthy: BoolArray,
        geo: SubsetGeometry,
        y: FloatArray,
        statistic: FloatArray | None = None,
        threshold: FloatArray | None = None,
    ) -> Block:
        """A block from ``y = m @ geo.stack.T`` (B, 3 + n + r + n): the views cut from y.

        ``statistic`` and ``threshold`` (B,) are the output arrays to fill (new NaN arrays
        when not given); ``evidence`` starts at zero.
        """
        n = m.shape[1]
        r = geo.dof
        count = y.shape[0]
        p = y[:, 3 + n : 3 + n + r]
        return cls(
            t=t,
            m=m,
            healthy=healthy,
            geo=geo,
            y=y,
            a_hat=y[:, :3],
            u=y[:, 3 : 3 + n],
            p=p,
            z=y[:, 3 + n + r :],
            D=np.einsum("ij,ij->i", p, p),
            statistic=np.full(count, np.nan) if statistic is None else statistic,
            threshold=np.full(count, np.nan) if threshold is None else threshold,
            evidence=np.zeros((count, n)),
        )

    def record(self, k: int, verdict: Verdict) -> None:
        """Write a verdict's statistic, threshold and evidence into row k of the outputs."""
        self.statistic[k] = verdict.statistic
        self.threshold[k] = verdict.threshold
        if verdict.evidence is not None:
            self.evidence[k] = verdict.evidence

    def sample(self, k: int, into: ParitySample) -> ParitySample:
        """Fill ``into`` with sample k of the block (for the looping fallback)."""
        into.t = float(self.t[k])
        into.m = self.m[k]
        into.usable = self.healthy
        into.healthy = self.healthy
        into.geo = self.geo
        into.a_hat = self.a_hat[k]
        into.u = self.u[k]
        into.p = self.p[k]
        into.z = self.z[k]
        into.D = float(self.D[k])
        into.y = self.y[k]
        return into


@dataclass(slots=True)
class Verdict:
    """A method's answer for one sample.

    Attributes
    ----------
    statistic : float
        The method's main test statistic (NaN when no test was possible).
    threshold : float
        Its threshold.
    evidence : ndarray, shape (n,), or None
        Per-sensor suspicion normalised so that 1.0 is that sensor's threshold; None = zeros.
    alarm : bool
        A fault is detected in this sample (with or without a culprit).
    isolated : tuple of int
        The sensors the method blames for this sample (empty: none, or unisolated when
        ``alarm``).
    sizes : tuple of float
        Estimated fault size of each isolated sensor: relative scale-factor error when
        ``kind == "scale"``, else an additive error in m/s^2.
    kind : str
        Fault type the test supports ("scale" for scale-factor tests, "" when the test cannot
        tell; the Pipeline classifies from the sensor's history then).
    """

    statistic: float
    threshold: float
    evidence: FloatArray | None = None
    alarm: bool = False
    isolated: tuple[int, ...] = ()
    sizes: tuple[float, ...] = field(default_factory=tuple)
    kind: str = ""

    @property
    def quiet(self) -> bool:
        """Nothing to report: no alarm and nobody blamed."""
        return not self.alarm and not self.isolated


class DiagnosisMethod:
    """Base class of the diagnosis methods (see the module docstring).

    Parameters
    ----------
    context : MethodContext
        Layout, noise, rate, precomputed geometry and thresholds.
    options : mapping of str to object
        Method-specific options; every name must be consumed with `take_option`
        (`finish_options` rejects the rest with ConfigurationError).
    """

    #: Registry name, set by `fdir.methods.register_method`.
    name: ClassVar[str] = ""

    def __init__(self, context: MethodContext, options: Mapping[str, Any] | None = None) -> None:
        self.context = context
        self._options: dict[str, Any] = dict(options or {})
        self._used: set[str] = set()

    # -- options ----------------------------------------------------------------------------

    def take_option(
        self,
        key: str,
        default: float,
        *,
        minimum: float | None = None,
        maximum: float | None = None,
        integer: bool = False,
    ) -> float:
        """A numeric option, validated: finite, within [minimum, maximum], integer if asked."""
        self._used.add(key)
        value = self._options.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
            raise ConfigurationError(
                f"method {self.name!r} option {key}: {value!r} is not a number"
            )
        v = float(value)
        if not math.isfinite(v):
            raise ConfigurationError(f"method {self.name!r} option {key}: {value!r} is not finite")
        if integer and v != int(v):
            raise ConfigurationError(
                f"method {self.name!r} option {key}: {value!r} must be an integer"
            )
        if minimum is not None and v < minimum:
            raise ConfigurationError(
                f"method {self.name!r} option {key}: {value!r} is below the minimum {minimum:g}"
            )
        if maximum is not None and v > maximum:
            raise ConfigurationError(
                f"method {self.name!r} option {key}: {value!r} is above the maximum {maximum:g}"
            )
        return v

    def finish_options(self) -> None:
        """Reject option names the method did not take."""
        unknown = sorted(set(self._options) - self._used)
        if unknown:
            known = ", ".join(sorted(self._used)) or "none"
            raise ConfigurationError(
                f"method {self.name!r}: unknown option(s) {', '.join(unknown)} (known: {known})"
            )

    # -- the test -----------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget accumulated evidence; called when the set of healthy sensors changes."""

    def confirmable(self, sensor: int) -> bool:
        """May the Pipeline confirm ``sensor`` failed now that it has been blamed often enough?

        The default says yes; a method that tests its culprit on a window of samples (the GLT's
        episode fit) says no until the window has tested it.
        """
        return True

    def step(self, s: ParitySample) -> Verdict:
        """Test one sample; return the verdict (see `Verdict`)."""
        raise NotImplementedError

    def scan(self, block: Block) -> tuple[int, Verdict | None]:
        """Process a block of samples in order, stopping at the first one that is not quiet.

        Returns ``(q, verdict)``: samples ``[0, q)`` were processed and quiet (their
        statistic, threshold and evidence are written into the block's output arrays); when
        ``q < B`` sample q was processed as well and ``verdict`` is its verdict (normally not
        quiet; the Pipeline treats it like any verdict of `step`), else ``verdict`` is None.
        The default loops over `step`; vectorised methods override it for `Pipeline.run`.
        """
        s = ParitySample(self.context.n, block.geo)
        for k in range(block.t.shape[0]):
            v = self.step(block.sample(k, s))
            block.record(k, v)
            if not v.quiet:
                return k, v
        return block.t.shape[0], None

    def step_row(self, block: Block, k: int) -> Verdict:
        """`step` on sample k of a block, its verdict recorded in the block's outputs."""
        v = self.step(block.sample(k, ParitySample(self.context.n, block.geo)))
        block.record(k, v)
        return v
