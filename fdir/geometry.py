"""Sensor geometry: the array of single-axis accelerometers.

A `SensorArray` is the measurement matrix H (n x 3, one unit input axis per row), the
sensors' labels and their nominal scale factors. It is immutable; everything else in fdir
takes one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fdir import presets
from fdir.errors import GeometryError

FloatArray = npt.NDArray[np.float64]

#: A given axis vector counts as unit when its norm is within this of 1.
UNIT_TOLERANCE = 1e-6
#: Singular values below this (relative to the largest) count as zero for rank.
RANK_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class SensorArray:
    """n single-axis sensors with unit input axes.

    Parameters
    ----------
    labels : sequence of str, length n
        Unique sensor names, e.g. ``("x", "x'", "y", ...)``.
    axes : array_like, shape (n, 3)
        Unit input axes in body coordinates; row i is ``h_i``.
    scale_factors : array_like, shape (n,), optional
        Nominal scale factors ``K_i`` (raw units per m/s^2); 1.0 when omitted.
    name : str, optional
        Preset name or a free description.
    """

    labels: tuple[str, ...]
    axes: FloatArray
    scale_factors: FloatArray = field(default_factory=lambda: np.ones(0))
    name: str = "custom"

    def __init__(
        self,
        labels: Sequence[str],
        axes: npt.ArrayLike,
        scale_factors: npt.ArrayLike | None = None,
        name: str = "custom",
    ) -> None:
        labels_t = tuple(str(label) for label in labels)
        h = np.array(axes, dtype=np.float64)
        if h.ndim != 2 or h.shape[1] != 3:
            raise GeometryError(f"axes: expected shape (n, 3), got {h.shape}")
        n = h.shape[0]
        if len(labels_t) != n:
            raise GeometryError(f"labels: expected {n} labels (one per axis), got {len(labels_t)}")
        if n < 3:
            raise GeometryError(f"axes: at least 3 sensors are needed to span 3-D, got {n}")
        seen: dict[str, int] = {}
        for i, label in enumerate(labels_t):
            if not label:
                raise GeometryError(f"sensor {i}: empty label")
            if label in seen:
                raise GeometryError(
                    f"sensor {i} ({label!r}): duplicate label, already used by sensor {seen[label]}"
                )
            seen[label] = i
        for i, row in enumerate(h):
            if not np.all(np.isfinite(row)):
                raise GeometryError(f"sensor {labels_t[i]!r}: axis {row.tolist()} is not finite")
            norm = float(np.linalg.norm(row))
            if abs(norm - 1.0) > UNIT_TOLERANCE:
                raise GeometryError(
                    f"sensor {labels_t[i]!r}: axis {row.tolist()} has norm {norm:.9g}, "
                    f"expected 1 within {UNIT_TOLERANCE:g}"
                )
        h = h / np.linalg.norm(h, axis=1, keepdims=True)
        rank = matrix_rank(h)
        if rank < 3:
            raise GeometryError(
                f"axes: the sensors span only {rank} dimension(s), at least 3 are needed"
            )
        if scale_factors is None:
            k = np.ones(n)
        else:
            k = np.array(scale_factors, dtype=np.float64).reshape(-1)
            if k.shape != (n,):
                raise GeometryError(f"scale_factors: expected {n} values, got {k.shape[0]}")
            for i, value in enumerate(k):
                if not np.isfinite(value) or value <= 0.0:
                    raise GeometryError(
                        f"sensor {labels_t[i]!r}: scale factor {value!r} must be finite and > 0"
                    )
        h.setflags(write=False)
        k.setflags(write=False)
        object.__setattr__(self, "labels", labels_t)
        object.__setattr__(self, "axes", h)
        object.__setattr__(self, "scale_factors", k)
        object.__setattr__(self, "name", name)

    # -- construction -----------------------------------------------------------------------

    @classmethod
    def preset(cls, name: str) -> SensorArray:
        """One of the named layouts (``seed-4`` ... ``opt-9``; docs/analysis.md, "Layouts").

        Raises
        ------
        UnknownPresetError
            For a name that is not in fdir.presets.PRESET_NAMES.
        """
        if name in presets.SEED_LAYOUTS:
            labels = presets.SEED_LAYOUTS[name]
            return cls(labels, np.array([presets.direction(lb) for lb in labels]), name=name)
        labels, vectors = presets.optimised_layout(name)
        return cls.from_vectors(labels, vectors, name=name)

    @classmethod
    def from_vectors(
        cls,
        labels: Sequence[str],
        vectors: npt.ArrayLike,
        scale_factors: npt.ArrayLike | None = None,
        name: str = "custom",
    ) -> SensorArray:
        """Build from direction vectors of any non-zero length (normalised here)."""
        v = np.array(vectors, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise GeometryError(f"vectors: expected shape (n, 3), got {v.shape}")
        labels_t = tuple(labels)
        norms = np.linalg.norm(v, axis=1)
        for i, norm in enumerate(norms):
            label = labels_t[i] if i < len(labels_t) else str(i)
            if not np.isfinite(norm):
                raise GeometryError(f"sensor {label!r}: vector {v[i].tolist()} is not finite")
            if norm < 1e-9:
                raise GeometryError(f"sensor {label!r}: vector {v[i].tolist()} has zero length")
        return cls(labels_t, v / norms[:, None], scale_factors, name)

    @classmethod
    def from_angles(
        cls,
        labels: Sequence[str],
        angles_deg: npt.ArrayLike,
        scale_factors: npt.ArrayLike | None = None,
        name: str = "custom",
    ) -> SensorArray:
        """Build from (azimuth, elevation) pairs in degrees.

        Azimuth is measured in the XY plane from +x towards +y, elevation from the XY plane
        towards +z: ``h = (cos el cos az, cos el sin az, sin el)``.
        """
        a = np.array(angles_deg, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 2:
            raise GeometryError(
                f"angles: expected shape (n, 2) of (azimuth, elevation), got {a.shape}"
            )
        for i, row in enumerate(a):
            label = labels[i] if i < len(labels) else str(i)
            if not np.all(np.isfinite(row)):
                raise GeometryError(f"sensor {label!r}: angles {row.tolist()} are not finite")
            if abs(row[1]) > 90.0:
                raise GeometryError(f"sensor {label!r}: elevation {row[1]:g} deg outside [-90, 90]")
        az, el = np.radians(a[:, 0]), np.radians(a[:, 1])
        v = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        return cls(labels, v, scale_factors, name)

    # -- derived quantities -------------------------------------------------------------

    @property
    def n(self) -> int:
        """Number of sensors."""
        return len(self.labels)

    @property
    def H(self) -> FloatArray:  # the maths letter
        """Measurement matrix, shape (n, 3): ``m = H a + noise``."""
        return self.axes

    def index(self, label: str) -> int:
        """Index of a sensor by label (raises GeometryError naming the label)."""
        try:
            return self.labels.index(label)
        except ValueError:
            raise GeometryError(
                f"sensor {label!r}: not in layout {self.name} ({', '.join(self.labels)})"
            ) from None

    def with_scale_factors(self, scale_factors: npt.ArrayLike) -> SensorArray:
        """The same geometry with other nominal scale factors."""
        return SensorArray(self.labels, self.axes, scale_factors, self.name)

    def subset(self, indices: Sequence[int]) -> FloatArray:
        """Rows of H for the given sensors, shape (len(indices), 3)."""
        return self.axes[list(indices)]

    def __repr__(self) -> str:
        return f"SensorArray(name={self.name!r}, labels={list(self.labels)!r})"


def matrix_rank(h: npt.ArrayLike) -> int:
    """Numerical rank of a small matrix (relative singular-value tolerance)."""
    m = np.asarray(h, dtype=np.float64)
    if m.size == 0:
        return 0
    s = np.linalg.svd(m, compute_uv=False)
    if s[0] == 0.0:
        return 0
    return int(np.sum(s > RANK_TOLERANCE * max(1.0, float(s[0]))))
