"""The direction catalogue and the named layouts of FDIR.md.

The document's Figure 1 (the catalogue of spare axes) is lost; FDIR.md fixes it. ``S4``/``S5``
and the free skew axes of the ``opt-N`` layouts come from the synthesis optimiser
(``accelgw synthesize N``, see fdir.synthesis); their numbers are recorded here so that the
presets do not depend on an optimiser run, and a test re-runs the optimiser and compares.
"""

from __future__ import annotations

import math

import numpy as np

from fdir.errors import UnknownPresetError
from fdir.geometry import SensorArray

_R2 = 1.0 / math.sqrt(2.0)
_R3 = 1.0 / math.sqrt(3.0)

#: Named measuring directions (unit vectors in body axes).
CATALOGUE: dict[str, tuple[float, float, float]] = {
    "x": (1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 1.0),
    "S1": (_R2, _R2, 0.0),
    "S2": (0.0, _R2, _R2),
    "S3": (_R2, 0.0, _R2),
    "S": (_R3, _R3, _R3),
}

#: Skew axes chosen by the synthesis optimiser, recorded (see module docstring).
#: Keys are preset names; values are the free axes added to x, y, z in order.
#: Made by ``accelgw synthesize N`` (fdir.synthesis.optimise_layout with its default
#: settings: 32 starts, seed 20261212, isolate min((n-3)//2, 2) additive faults with subset
#: margin 0.1, precision within 4% of its bound), rounded to 6 decimals; ``preset_array``
#: renormalises them.
OPTIMISED_SKEW_AXES: dict[str, list[tuple[float, float, float]]] = {
    "opt-4": [
        (0.577350, -0.577350, -0.577350),
    ],
    "opt-5": [
        (-0.411511, 0.785155, -0.462807),
        (-0.444578, -0.480807, 0.755761),
    ],
    "opt-6": [
        (0.605509, 0.605509, 0.516447),
        (0.605509, -0.516447, -0.605509),
        (-0.516447, 0.605509, -0.605509),
    ],
    "opt-7": [
        (0.700879, -0.470523, 0.536075),
        (0.397960, 0.481625, 0.780811),
        (-0.561102, -0.346066, 0.751933),
        (-0.591333, 0.610006, 0.527464),
    ],
    "opt-8": [
        (0.872196, 0.489156, 0.000000),
        (0.650744, -0.434915, 0.622399),
        (0.650744, -0.434915, -0.622399),
        (0.457758, 0.609298, 0.647467),
        (-0.457758, -0.609298, 0.647467),
    ],
    "opt-9": [
        (0.807999, 0.383396, -0.447376),
        (0.807999, -0.383396, -0.447376),
        (0.593385, 0.594618, 0.542516),
        (-0.311608, 0.620632, 0.719525),
        (-0.311608, -0.620632, 0.719525),
        (-0.593385, 0.594618, -0.542516),
    ],
}

#: The document's S4 and S5 (for seed-5) are the optimised free axes of opt-5.
_SEED5_FROM = "opt-5"

#: Preset name -> labels of catalogue directions (a primed label is a duplicate).
SEED_LAYOUTS: dict[str, list[str]] = {
    "seed-4": ["x", "y", "z", "S"],
    "seed-5": ["x", "y", "z", "S4", "S5"],
    "seed-6": ["x", "y", "z", "S1", "S2", "S3"],
    "seed-7": ["x", "y", "z", "S1", "S2", "S3", "S"],
    "seed-8": ["x", "x'", "y", "y'", "z", "z'", "S", "S'"],
    "seed-9": ["x", "x'", "y", "y'", "z", "z'", "S1", "S2", "S3"],
    "structural-9": ["x", "x'", "x''", "y", "y'", "y''", "z", "z'", "z''"],
}

OPT_RANGE = range(4, 10)

#: Every preset name, in the order reports list them.
PRESET_NAMES: tuple[str, ...] = (
    *SEED_LAYOUTS,
    *(f"opt-{n}" for n in OPT_RANGE),
)

DEFAULT_PRESET = "seed-9"


def direction(label: str) -> tuple[float, float, float]:
    """Unit vector of a catalogue label; primes mark duplicates on the same axis."""
    base = label.rstrip("'")
    if base in CATALOGUE:
        return CATALOGUE[base]
    if base in ("S4", "S5"):
        axes = OPTIMISED_SKEW_AXES.get(_SEED5_FROM)
        if axes is None:
            raise UnknownPresetError(f"direction {label!r}: the optimised S4/S5 are not recorded")
        return axes[int(base[1]) - 4]
    raise UnknownPresetError(f"direction {label!r}: not in the catalogue ({', '.join(CATALOGUE)})")


def preset_array(name: str) -> SensorArray:
    """The SensorArray of a named preset."""
    if name in SEED_LAYOUTS:
        labels = SEED_LAYOUTS[name]
        return SensorArray(labels, np.array([direction(lb) for lb in labels]), name=name)
    if name.startswith("opt-") and name in PRESET_NAMES:
        skew = OPTIMISED_SKEW_AXES.get(name)
        if skew is None:
            raise UnknownPresetError(f"preset {name!r}: optimised axes not recorded yet")
        labels = ["x", "y", "z", *(f"A{i + 1}" for i in range(len(skew)))]
        axes = np.vstack([np.eye(3), np.array(skew, dtype=np.float64)])
        return SensorArray.from_vectors(labels, axes, name=name)
    raise UnknownPresetError(f"preset {name!r}: unknown; choose one of {', '.join(PRESET_NAMES)}")
