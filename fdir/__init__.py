"""fdir: fault detection, isolation and recovery for redundant single-axis accelerometers.

Pure computation over numpy arrays: no I/O, no CAN, no clocks (time comes in with the data).
"""

from fdir.errors import ConfigurationError, FdirError, GeometryError, UnknownPresetError
from fdir.geometry import SensorArray

__all__ = [
    "ConfigurationError",
    "FdirError",
    "GeometryError",
    "SensorArray",
    "UnknownPresetError",
]
