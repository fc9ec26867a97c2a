"""The direction catalogue and the named layouts as data (docs/analysis.md, "Layouts").

Tables and directions only: `fdir.geometry.SensorArray.preset` builds the array from them, so
this module depends on nothing but fdir.errors and geometry may read it.

The document's Figure 1 (the catalogue of spare axes) is lost; docs/synthesis.md ("The catalogue")
states the one used. ``S4``/``S5``
(two skew axes added to x, y, z) and the axes of the ``opt-N`` layouts (all n axes free, see
``OPTIMISED_MODES``) come from the synthesis optimiser (``accelgw synthesize N``, see
fdir.synthesis); their numbers are recorded here so that the presets do not depend on an
optimiser run, and tests re-run the optimiser and compare rotation-invariant figures.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from fdir.errors import UnknownPresetError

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

#: The document's S4 and S5 (preset ``seed-5`` = x y z S4 S5): the two skew axes the synthesis
#: optimiser chooses for five sensors WITH x, y, z kept (``accelgw synthesize 5 --mode
#: primaries``: 32 starts, seed 20261212, isolate one additive fault with subset margin 0.1,
#: precision within 4% of its bound 2.0, which is optimal for layouts that keep the
#: primaries), rounded to 6 decimals.
SEED5_SKEW_AXES: list[tuple[float, float, float]] = [
    (-0.411511, 0.785155, -0.462807),
    (-0.444578, -0.480807, 0.755761),
]

#: Axis mode of each optimised preset (fdir.synthesis): ``"free"``, all n axes optimised
#: (labels A1..An, A1 on +x, A2 in the xy plane); ``"primaries"``, x, y, z kept and n - 3
#: axes optimised (labels x y z A1..). docs/synthesis.md gives the reason per n.
OPTIMISED_MODES: dict[str, str] = {
    "opt-4": "free",
    "opt-5": "free",
    "opt-6": "free",
    "opt-7": "free",
    "opt-8": "free",
    "opt-9": "free",
}

#: The optimised axes of each ``opt-N`` preset, recorded (see module docstring): all n axes
#: in free mode, the n - 3 axes added to x, y, z in primaries mode. Made by ``accelgw
#: synthesize N`` (fdir.synthesis.optimise_layout with its default settings: 32 starts, seed
#: 20261212, isolate min((n-3)//2, 2) additive faults with subset margin 0.1, precision
#: within 4% of its bound), rounded to 6 decimals; ``SensorArray.preset`` renormalises them.
OPTIMISED_AXES: dict[str, list[tuple[float, float, float]]] = {
    "opt-4": [
        (1.000000, 0.000000, 0.000000),
        (0.333333, 0.942809, 0.000000),
        (0.333333, -0.471405, 0.816497),
        (-0.333333, 0.471405, 0.816497),
    ],
    "opt-5": [
        (1.000000, 0.000000, 0.000000),
        (0.539345, 0.842085, 0.000000),
        (0.539345, -0.590088, 0.600753),
        (-0.206011, 0.772435, 0.600753),
        (-0.206011, -0.112697, 0.972038),
    ],
    "opt-6": [
        (1.000000, 0.000000, 0.000000),
        (-0.447214, 0.894427, 0.000000),
        (0.447214, 0.723607, 0.525731),
        (0.447214, 0.723607, -0.525731),
        (0.447214, -0.276393, 0.850651),
        (-0.447214, 0.276393, 0.850651),
    ],
    "opt-7": [
        (1.000000, 0.000000, 0.000000),
        (-0.497300, 0.867579, 0.000000),
        (0.710242, 0.003061, 0.703951),
        (0.490352, 0.745923, -0.450725),
        (0.403295, 0.796367, 0.450725),
        (0.350548, -0.617713, 0.703951),
        (-0.369486, 0.214091, 0.904237),
    ],
    "opt-8": [
        (1.000000, 0.000000, 0.000000),
        (0.763328, -0.646011, 0.000000),
        (0.791128, 0.181094, -0.584228),
        (0.598521, 0.427468, 0.677528),
        (0.409049, -0.367152, 0.835391),
        (0.266334, 0.940046, -0.213025),
        (-0.319295, 0.662936, 0.677175),
        (-0.335267, 0.011105, 0.942058),
    ],
    "opt-9": [
        (1.000000, 0.000000, 0.000000),
        (-0.311034, 0.950399, 0.000000),
        (0.694744, -0.626278, 0.353705),
        (0.585398, -0.112720, 0.802872),
        (0.376679, 0.739224, 0.558266),
        (0.376679, 0.739224, -0.558266),
        (0.003803, -0.202160, 0.979345),
        (-0.398726, 0.670517, 0.625640),
        (-0.585398, 0.112720, 0.802872),
    ],
}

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
        return SEED5_SKEW_AXES[int(base[1]) - 4]
    raise UnknownPresetError(f"direction {label!r}: not in the catalogue ({', '.join(CATALOGUE)})")


def optimised_layout(name: str) -> tuple[list[str], npt.NDArray[np.float64]]:
    """Labels and recorded axis vectors (not yet renormalised) of an ``opt-N`` preset.

    Raises
    ------
    UnknownPresetError
        When ``name`` is no preset, a seed preset (their directions are in SEED_LAYOUTS), or
        an ``opt-N`` whose axes are not recorded.
    """
    if name.startswith("opt-") and name in PRESET_NAMES:
        recorded = OPTIMISED_AXES.get(name)
        if recorded is None:
            raise UnknownPresetError(f"preset {name!r}: optimised axes not recorded yet")
        optimised = np.array(recorded, dtype=np.float64)
        names = [f"A{i + 1}" for i in range(len(recorded))]
        if OPTIMISED_MODES[name] == "free":
            return names, optimised
        return ["x", "y", "z", *names], np.vstack([np.eye(3), optimised])
    if name in SEED_LAYOUTS:
        raise UnknownPresetError(
            f"preset {name!r}: not an optimised preset (opt-N); its labels are in SEED_LAYOUTS"
        )
    raise UnknownPresetError(f"preset {name!r}: unknown; choose one of {', '.join(PRESET_NAMES)}")
