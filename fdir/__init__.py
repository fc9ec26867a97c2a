"""fdir: fault detection, isolation and recovery for redundant single-axis accelerometers.

Pure computation over numpy arrays: no I/O, no CAN, no clocks (time comes in with the data).
"""

import importlib
from typing import TYPE_CHECKING, Any

from fdir.errors import ConfigurationError, FdirError, GeometryError, UnknownPresetError
from fdir.geometry import SensorArray

if TYPE_CHECKING:
    from fdir.estimate import Estimate, RunResult
    from fdir.pipeline import Pipeline
    from fdir.pipeline_config import PipelineConfig
    from fdir.scenario import Scenario
    from fdir.selfcal import SelfCalibration

#: Names imported on first use (they pull in scipy): name -> module.
_LAZY = {
    "Estimate": "fdir.estimate",
    "RunResult": "fdir.estimate",
    "Pipeline": "fdir.pipeline",
    "PipelineConfig": "fdir.pipeline_config",
    "Scenario": "fdir.scenario",
    "SelfCalibration": "fdir.selfcal",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'fdir' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "ConfigurationError",
    "Estimate",
    "FdirError",
    "GeometryError",
    "Pipeline",
    "PipelineConfig",
    "RunResult",
    "Scenario",
    "SelfCalibration",
    "SensorArray",
    "UnknownPresetError",
]
