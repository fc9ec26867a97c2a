"""The health vocabulary: sensor statuses, module modes, sample flags, events, fault types.

Health model (docs/fdir-runtime.md). Per sensor:

- ``OK``: in service;
- ``SUSPECT``: a test blamed it, not yet confirmed (still in service, but left out of the
  estimate of every sample in which it is blamed);
- ``FAILED``: isolated and confirmed; out of the estimate, its output reconstructed;
- ``CALIBRATING``: a recovery component is collecting excitation for a new scale factor;
- ``EXCLUDED``: failed and not recoverable (stuck, dead, noisy, bias, intermittent), or
  excluded by an operator;
- ``OFFLINE``: no data.

Module: ``NOMINAL`` (all in service), ``DEGRADED`` (faults isolated and handled),
``UNISOLATED`` (a fault is detected, its culprit unknown: the estimate is not valid), ``LOST``
(the sensors in service no longer span 3-D).

The codes are integer enums, so that the columns of `fdir.estimate.RunResult` (int8) and the
DBC's value tables hold the same numbers, and a member's name is the name the API shows
(``SensorStatus.FAILED.name == "FAILED"``). The module-level names (``OK``, ``NOMINAL``,
``FLAG_ABSENT``, ...) are the members themselves. This module depends on nothing else in fdir:
every other module may use it.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = [
    "CALIBRATING",
    "DEGRADED",
    "EVENT_KINDS",
    "EXCLUDED",
    "FAILED",
    "FAULT_TYPES",
    "FLAG_ABSENT",
    "FLAG_BAD_VALUE",
    "FLAG_COMMON_MODE",
    "FLAG_NAMES",
    "FLAG_TIME_NAN",
    "FLAG_TIME_ORDER",
    "LOST",
    "MODE_NAMES",
    "NOMINAL",
    "OFFLINE",
    "OK",
    "SCALE_KIND",
    "STATUS_NAMES",
    "SUSPECT",
    "UNISOLATED",
    "Event",
    "ModuleMode",
    "SampleFlag",
    "SensorStatus",
    "flag_names",
]


class SensorStatus(enum.IntEnum):
    """A sensor's health; the code is its index in STATUS_NAMES."""

    OK = 0
    SUSPECT = 1
    FAILED = 2
    CALIBRATING = 3
    EXCLUDED = 4
    OFFLINE = 5


class ModuleMode(enum.IntEnum):
    """The module's mode; the code is its index in MODE_NAMES."""

    NOMINAL = 0
    DEGRADED = 1
    UNISOLATED = 2
    LOST = 3


class SampleFlag(enum.IntFlag):
    """Problems with a sample itself (bits of `RunResult.flags`; FLAG_NAMES gives the names
    `Estimate.flags` shows, bit k of the code being FLAG_NAMES[k])."""

    TIME_ORDER = 1
    TIME_NAN = 2
    BAD_VALUE = 4
    ABSENT = 8
    COMMON_MODE = 16  # no channel delivered a fresh value: a bus or acquisition fault, held


#: Sensor status names; a status code is an index into this tuple.
STATUS_NAMES: tuple[str, ...] = tuple(status.name for status in SensorStatus)
OK, SUSPECT, FAILED, CALIBRATING, EXCLUDED, OFFLINE = SensorStatus

#: Module mode names; a mode code is an index into this tuple.
MODE_NAMES: tuple[str, ...] = tuple(mode.name for mode in ModuleMode)
NOMINAL, DEGRADED, UNISOLATED, LOST = ModuleMode

#: Sample flag names as the API shows them, bit k named by entry k.
FLAG_NAMES: tuple[str, ...] = (
    "time-not-increasing",
    "time-not-finite",
    "bad-value",
    "absent",
    "common-mode",
)
FLAG_TIME_ORDER, FLAG_TIME_NAN, FLAG_BAD_VALUE, FLAG_ABSENT, FLAG_COMMON_MODE = SampleFlag

#: Event kinds, in the order a sensor usually meets them.
EVENT_KINDS: tuple[str, ...] = (
    "detected",  # module: a fault detected without a culprit (UNISOLATED begins)
    "isolated",  # sensor: OK -> SUSPECT
    "confirmed",  # sensor: SUSPECT -> FAILED
    "cleared",  # sensor: SUSPECT -> OK; module (sensor -1): the unisolated alarm ended
    "classified",  # sensor: the fault type of a FAILED sensor became clearer
    "calibrating",  # sensor: FAILED -> CALIBRATING
    "recalibrated",  # sensor: -> OK with a new scale factor (old, new, confidence)
    "restored",  # sensor: -> FAILED "scale", the device holds another factor (old, new)
    "excluded",  # sensor: -> EXCLUDED
    "included",  # sensor: an operator returned it to service
    "offline",  # sensor: -> OFFLINE (no data)
    "online",  # sensor: OFFLINE -> OK (data again)
    "mode",  # module: the mode changed (detail = new mode)
    "proposed",  # sensor: continuous calibration proposes a scale factor (old, new, confidence)
    "observability",  # sensor: its scale factor became observable or not (detail = why)
    "rejected",  # module: a sample was rejected (detail = why)
    "common-mode",  # module: every channel absent, rejected or repeating at once (begins/ends)
    "monitoring",  # module: `Estimate.monitored` changed (detail "lost: why" or "resumed")
)

#: The fault type a recalibration can repair.
SCALE_KIND = "scale"

#: Fault types a FAILED or EXCLUDED sensor may carry (`Pipeline.fault_types`, `Event.fault`):
#: "sign" is a scale factor of the wrong sign, "unknown" a fault not classified yet.
FAULT_TYPES: tuple[str, ...] = (
    SCALE_KIND,
    "sign",
    "bias",
    "stuck",
    "dead",
    "noisy",
    "intermittent",
    "unknown",
)


def flag_names(bits: int) -> tuple[str, ...]:
    """Names of the flags set in ``bits``."""
    return tuple(name for k, name in enumerate(FLAG_NAMES) if bits >> k & 1)


@dataclass(frozen=True, slots=True)
class Event:
    """One health event.

    Attributes
    ----------
    kind : str
        One of EVENT_KINDS.
    sensor : int
        Sensor index, -1 for module-level events.
    t : float
        Time of the sample that caused it, s.
    fault : str
        Fault type where known (one of FAULT_TYPES); empty otherwise.
    size : float
        Estimated fault size (relative for "scale", m/s^2 otherwise); NaN when unknown.
    old, new : float
        "recalibrated": the scale factor before and after.
    confidence : float
        "recalibrated": the recovery component's confidence (e.g. 1 - relative standard error).
    detail : str
        Free text ("mode": the new mode; "rejected": the reason).
    """

    kind: str
    sensor: int
    t: float
    fault: str = ""
    size: float = math.nan
    old: float = math.nan
    new: float = math.nan
    confidence: float = math.nan
    detail: str = ""
