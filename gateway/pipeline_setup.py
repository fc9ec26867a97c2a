"""The pipeline of a ``[fdir]`` table: one construction for the daemon and the replay.

`accelgw replay` must run the very pipeline `accelgw run` runs, or a replayed log would not
reproduce the live run's events; so both build it here.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fdir import Pipeline, SensorArray
from fdir.selfcal import SelfCalibration
from gateway.config import FdirConfig


def pipeline_from_config(
    array: SensorArray, scale_factors: Sequence[float], fdir: FdirConfig, rate_hz: float
) -> Pipeline:
    """`fdir.Pipeline` with the table's noise, method, thresholds and self-calibration.

    Raises
    ------
    fdir.errors.FdirError
        A value the pipeline refuses (the caller says where it came from).
    """
    return Pipeline(
        array,
        np.array(scale_factors, dtype=float),
        noise_sigma=fdir.noise_sigma,
        rate_hz=rate_hz,
        method=fdir.method,
        method_options=_method_options(fdir),
        false_alarm_budget=fdir.false_alarm_budget,
        admissible_error=fdir.admissible_error,
        admissible_scale_error=fdir.admissible_scale_error,
        healthy_scale_error=fdir.healthy_scale_error,
        confirm_samples=fdir.confirm_samples,
        clear_samples=fdir.clear_samples,
        recovery=SelfCalibration() if fdir.self_calibration else None,
    )


def _method_options(fdir: FdirConfig) -> dict[str, Any]:
    """The table's options of the GLT, where the method has one (``glt``, ``combined``)."""
    glt = {"pair_scale_limit": fdir.pair_scale_limit}
    if fdir.method == "glt":
        return glt
    if fdir.method == "combined":
        return {"glt": glt}
    return {}
