"""`PipelineConfig`: every tuning setting of a `fdir.pipeline.Pipeline`, checked once.

A frozen record: built (and validated) once, it can be shared between pipelines, compared
and printed. What describes the sensors themselves (the layout, the believed scale factors,
the noise of each measurement) and the stateful recovery component are given to the Pipeline
beside it, not in it.

::

    config = PipelineConfig(method="glt", confirm_samples=8)
    pipe = Pipeline(array, scale_factors, noise_sigma, config=config)
    pipe = Pipeline(array, confirm_samples=8)          # the same keywords, as a convenience

Every field is checked in ``__post_init__``; a bad one raises `ConfigurationError` (also a
``ValueError``) with one line naming the field, the value and the limit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, TypedDict

import numpy as np

from fdir.errors import ConfigurationError
from fdir.methods import DEFAULT_METHOD, method_class
from fdir.thresholds import per_test_false_alarm
from fdir.validation import positive_float, positive_int

__all__ = ["MAX_RATE_HZ", "PipelineConfig", "PipelineOptions"]

#: Standard gravity, m/s^2 (the full-scale default is quoted in g).
_G = 9.80665

#: Highest sample rate a pipeline accepts, Hz.
MAX_RATE_HZ = 100_000.0

#: Smallest block of `Pipeline.run`'s vectorised path (below it the per-block overhead wins).
MIN_BLOCK_SIZE = 16


@dataclass(frozen=True)
class PipelineConfig:
    """The tuning of a Pipeline (defaults: the documented ones).

    Attributes
    ----------
    rate_hz : float
        Sample rate, Hz (200; at most 100 000).
    method : str
        Diagnosis method by name (`fdir.methods`): "combined" (default), "glt",
        "sequential", "relations", or a registered peer method.
    method_options : mapping, optional
        Options of the method (checked by the method when the pipeline builds it).
    false_alarm_budget : float
        False alarms per hour the per-sample tests may spend (0.01).
    admissible_error : float
        Admissible additive error of one sensor, m/s^2 (the document's eps_adm; 0.01).
    admissible_scale_error : float
        Relative scale-factor error at which a sensor has failed (1e-3).
    healthy_scale_error : float
        Largest scale-factor error of a healthy sensor (3e-4: 3 x 50 ppm instability plus
        100 ppm/h drift over an hour, rounded up); >= 0 and below ``admissible_scale_error``.
    window_s : float
        Window of the sequential statistics, s (20).
    confirm_samples, clear_samples : int
        Persistence: blamed samples to confirm (5), clean samples to clear (40).
    offline_after, online_after : int
        Absent samples to OFFLINE (20), present samples back to OK (20).
    dead_after, stuck_after : int
        Rejected values to "dead" (20), identical raw outputs to "stuck" (50; 0 disables).
    full_scale : float
        Largest plausible |m|, m/s^2 (50 g); beyond it a value is rejected.
    intermittent_limit : int
        SUSPECT episodes within ``intermittent_window_s`` that fail a sensor (5 in 60 s).
    intermittent_window_s : float
        See ``intermittent_limit`` (60 s).
    noisy_ratio : float
        Residual scatter, in units of its expected variance, that classifies "noisy" (4).
    classify_every : int
        Samples between re-classifications of FAILED sensors (200).
    exclude_other_faults : bool
        Move FAILED sensors with a non-scale fault type on to EXCLUDED (True).
    block_size : int
        Samples per vectorised block in `Pipeline.run` (4096; at least 16).
    """

    rate_hz: float = 200.0
    method: str = DEFAULT_METHOD
    method_options: Mapping[str, Any] | None = None
    false_alarm_budget: float = 0.01
    admissible_error: float = 0.01
    admissible_scale_error: float = 1e-3
    healthy_scale_error: float = 3e-4
    window_s: float = 20.0
    confirm_samples: int = 5
    clear_samples: int = 40
    offline_after: int = 20
    online_after: int = 20
    dead_after: int = 20
    stuck_after: int = 50
    full_scale: float = 50.0 * _G
    intermittent_limit: int = 5
    intermittent_window_s: float = 60.0
    noisy_ratio: float = 4.0
    classify_every: int = 200
    exclude_other_faults: bool = True
    block_size: int = 4096

    def __post_init__(self) -> None:
        self._set("rate_hz", positive_float("rate_hz", self.rate_hz))
        if self.rate_hz > MAX_RATE_HZ:
            raise ConfigurationError(
                f"rate_hz: {self.rate_hz!r} above the limit {MAX_RATE_HZ:g} Hz"
            )
        self._check_method()
        self._check_thresholds()
        for name in ("confirm_samples", "clear_samples", "offline_after", "online_after"):
            self._set(name, positive_int(name, getattr(self, name)))
        self._set("dead_after", positive_int("dead_after", self.dead_after))
        self._set("stuck_after", positive_int("stuck_after", self.stuck_after, minimum=0))
        self._set("intermittent_limit", positive_int("intermittent_limit", self.intermittent_limit))
        self._set("classify_every", positive_int("classify_every", self.classify_every))
        self._set("block_size", positive_int("block_size", self.block_size, MIN_BLOCK_SIZE))
        for name in ("full_scale", "intermittent_window_s", "noisy_ratio"):
            self._set(name, positive_float(name, getattr(self, name)))
        if not isinstance(self.exclude_other_faults, bool):
            raise ConfigurationError(
                f"exclude_other_faults: {self.exclude_other_faults!r} is not a bool"
            )

    def _set(self, name: str, value: object) -> None:
        """Store a field's checked (normalised) value in the frozen record."""
        object.__setattr__(self, name, value)

    def _check_method(self) -> None:
        if not isinstance(self.method, str):
            raise ConfigurationError(f"method: {self.method!r} is not a method name")
        method_class(self.method)  # an unknown name is refused with the registered choices
        options = self.method_options
        if options is not None:
            if not isinstance(options, Mapping):
                raise ConfigurationError(f"method_options: {options!r} is not a mapping")
            # a read-only copy: the record is frozen, the caller's dict may change later
            self._set("method_options", MappingProxyType(dict(options)))

    def _check_thresholds(self) -> None:
        """The thresholds' settings, with the limits `fdir.thresholds.ThresholdSet` applies."""
        for name in ("false_alarm_budget", "admissible_error", "admissible_scale_error"):
            self._set(name, positive_float(name, getattr(self, name)))
        self._set("window_s", positive_float("window_s", self.window_s))
        per_test_false_alarm(self.false_alarm_budget, self.rate_hz)  # refuses >= 0.5 per test
        e0, e1 = self.healthy_scale_error, self.admissible_scale_error
        if isinstance(e0, bool) or not isinstance(e0, (int, float, np.floating, np.integer)):
            raise ConfigurationError(f"healthy_scale_error: {e0!r} is not a number")
        if not math.isfinite(e0) or e0 < 0.0 or e0 >= e1:
            raise ConfigurationError(
                f"healthy_scale_error: {e0!r} must be >= 0 and below admissible_scale_error {e1:g}"
            )
        self._set("healthy_scale_error", float(e0))

    def replace(self, **changes: Any) -> PipelineConfig:
        """A copy with some fields changed (checked again)."""
        return dataclasses.replace(self, **changes)


class PipelineOptions(TypedDict, total=False):
    """The keyword arguments `Pipeline` accepts beside ``config``: `PipelineConfig`'s fields."""

    method_options: Mapping[str, Any] | None
    false_alarm_budget: float
    admissible_error: float
    admissible_scale_error: float
    healthy_scale_error: float
    window_s: float
    confirm_samples: int
    clear_samples: int
    offline_after: int
    online_after: int
    dead_after: int
    stuck_after: int
    full_scale: float
    intermittent_limit: int
    intermittent_window_s: float
    noisy_ratio: float
    classify_every: int
    exclude_other_faults: bool
    block_size: int
