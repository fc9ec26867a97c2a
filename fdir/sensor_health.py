"""`SensorHealth`: the per-sensor health state machine of a pipeline.

Per sensor: its status (`fdir.health.SensorStatus` codes), its fault type, and the counters
that move it:

- OK -> SUSPECT ("isolated") when the diagnosis blames it (`blame`); SUSPECT -> OK
  ("cleared") after ``clear_samples`` consecutive samples without blame; a SUSPECT sensor
  blamed in ``confirm_samples`` samples is ready to be confirmed (`ready_to_confirm`: the
  pipeline decides, with the method and the classifier); a sensor that turns SUSPECT
  ``intermittent_limit`` times within ``intermittent_window_s`` fails at once;
- the data checks (`count_data`, `check_data`): ``offline_after`` consecutive absent
  samples -> OFFLINE and ``online_after`` present ones back to OK; ``dead_after``
  consecutive rejected values fail a sensor as "dead", ``stuck_after`` identical raw
  outputs as "stuck" (and name the type of a FAILED sensor still being classified);
- `fail` confirms (FAILED) and, with ``exclude_other_faults``, moves a sensor whose fault is
  not a scale-factor fault on to EXCLUDED; `reclassify` names a FAILED sensor's type later.

Every change appends its `Event` to the shared ``events`` list and is reported to the
``on_change`` listener with whether the set of sensors in service changed, so that the owner
(the Pipeline) can reset what depends on it. No numpy beyond the counters, no I/O.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fdir.health import (
    EXCLUDED,
    FAILED,
    OFFLINE,
    OK,
    SCALE_KIND,
    STATUS_NAMES,
    SUSPECT,
    Event,
)

__all__ = ["RECLASSIFIABLE", "HealthSettings", "SensorHealth", "StatusListener"]

logger = logging.getLogger(__name__)

BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

#: Fault types of a FAILED sensor that more evidence may still change.
RECLASSIFIABLE = ("unknown", SCALE_KIND, "bias", "sign")

#: Called after every status change: (sensor, whether the set in service changed).
StatusListener = Callable[[int, bool], None]


@dataclass(frozen=True)
class HealthSettings:
    """The persistence and data-check counts of `SensorHealth` (see `PipelineConfig`)."""

    confirm_samples: int = 5
    clear_samples: int = 40
    offline_after: int = 20
    online_after: int = 20
    dead_after: int = 20
    stuck_after: int = 50
    intermittent_limit: int = 5
    intermittent_window_s: float = 60.0
    exclude_other_faults: bool = True


def _ignore(j: int, service_changed: bool) -> None:
    """The default listener: nothing depends on the statuses."""


class SensorHealth:
    """Statuses, fault types and persistence counters of n sensors.

    Parameters
    ----------
    n : int
        Number of sensors.
    settings : HealthSettings
        The counts.
    events : list of Event, optional
        Where the events go (the owner's list of the current sample); a new list by default.
    on_change : callable, optional
        ``on_change(sensor, service_changed)`` after each status change.

    Attributes
    ----------
    status : ndarray of int8, shape (n,)
        Status codes. Change them only through the methods (the names follow them).
    names : tuple of str
        Status names.
    kinds : list of str
        Fault type of each sensor ("" when none).
    healthy : ndarray of bool, shape (n,)
        In service (OK or SUSPECT).
    dirty : bool
        A data-check counter is running (the owner's quick path must not be taken).
    """

    def __init__(
        self,
        n: int,
        settings: HealthSettings,
        events: list[Event] | None = None,
        on_change: StatusListener | None = None,
    ) -> None:
        self.n = n
        self.settings = settings
        self.events: list[Event] = [] if events is None else events
        self.on_change: StatusListener = _ignore if on_change is None else on_change
        self.reset()

    def reset(self) -> None:
        """Every sensor OK, every counter at zero, no episode remembered."""
        n = self.n
        self.status = np.zeros(n, dtype=np.int8)
        self.names: tuple[str, ...] = ("OK",) * n
        self.kinds: list[str] = [""] * n
        self.healthy = np.ones(n, dtype=bool)
        self.absent: IntArray = np.zeros(n, dtype=np.int64)
        self.bad: IntArray = np.zeros(n, dtype=np.int64)
        self.repeat: IntArray = np.zeros(n, dtype=np.int64)
        self.online: IntArray = np.zeros(n, dtype=np.int64)
        self.dirty = False
        self.hits: IntArray = np.zeros(n, dtype=np.int64)
        self.misses: IntArray = np.zeros(n, dtype=np.int64)
        self.episodes: list[deque[float]] = [deque() for _ in range(n)]
        self.intermittent = [False] * n

    # -- status changes ---------------------------------------------------------------------

    def set_status(
        self,
        j: int,
        code: int,
        kind: str,
        t: float,
        *,
        size: float = math.nan,
        old: float = math.nan,
        new: float = math.nan,
        confidence: float = math.nan,
        detail: str = "",
    ) -> Event:
        """Move sensor j to status ``code`` and record the event ``kind``."""
        self.status[j] = code
        names = list(self.names)
        names[j] = STATUS_NAMES[code]
        self.names = tuple(names)
        in_service = code in (OK, SUSPECT)
        service_changed = in_service != bool(self.healthy[j])
        if service_changed:
            self.healthy[j] = in_service
            # the evidence of every suspect was gathered on the old set
            self.hits[:] = 0
            self.misses[:] = 0
        if code != SUSPECT:
            self.hits[j] = 0
            self.misses[j] = 0
        event = Event(
            kind,
            j,
            float(t),
            fault=self.kinds[j],
            size=size,
            old=old,
            new=new,
            confidence=confidence,
            detail=detail,
        )
        self.events.append(event)
        self.on_change(j, service_changed)
        logger.debug("sensor %d: %s at t=%.6f (%s)", j, kind, t, STATUS_NAMES[code])
        return event

    def fail(self, j: int, t: float, kind: str, size: float = math.nan, detail: str = "") -> None:
        """Confirm sensor j as failed with fault type ``kind`` (and exclude it if need be)."""
        self.kinds[j] = kind
        self.set_status(j, FAILED, "confirmed", t, size=size, detail=detail)
        if self.settings.exclude_other_faults and kind not in (SCALE_KIND, "unknown"):
            self.set_status(j, EXCLUDED, "excluded", t, detail=f"{kind} fault")

    def reclassify(self, j: int, t: float, kind: str, detail: str = "") -> None:
        """A FAILED sensor's fault type became clear: event, and exclusion if not "scale"."""
        self.kinds[j] = kind
        self.events.append(Event("classified", j, t, fault=kind, detail=detail))
        if self.settings.exclude_other_faults and kind != SCALE_KIND:
            self.set_status(j, EXCLUDED, "excluded", t, detail=f"{kind} fault")
        else:
            self.on_change(j, False)

    def withdraw(self, j: int, t: float, detail: str) -> None:
        """Take back the blame of a SUSPECT sensor: OK again, the episode not counted."""
        episodes = self.episodes[j]
        if episodes:
            episodes.pop()
        self.kinds[j] = ""
        self.set_status(j, OK, "cleared", t, detail=detail)

    # -- persistence ------------------------------------------------------------------------

    def blame(
        self, blamed: Sequence[int], sizes: Sequence[float], kind: str, t: float
    ) -> BoolArray:
        """The sensors the diagnosis blames in this sample; returns those ready to confirm.

        OK sensors turn SUSPECT (an episode; the ``intermittent_limit``-th episode within
        the window fails the sensor at once), SUSPECT ones count another blamed sample;
        SUSPECT sensors not blamed count a clean one and clear after ``clear_samples``.
        ``kind`` is the method's fault type ("" when it names none).
        """
        for k, j in enumerate(blamed):
            st = int(self.status[j])
            size = sizes[k] if k < len(sizes) else math.nan
            if st == OK:
                if kind:
                    self.kinds[j] = kind
                self.set_status(j, SUSPECT, "isolated", t, size=size)
                self.hits[j] = 1
                self.misses[j] = 0
                self._episode(j, t, size)
            elif st == SUSPECT:
                self.hits[j] += 1
                self.misses[j] = 0
                if kind:
                    self.kinds[j] = kind
        clear = self.settings.clear_samples
        for jj in np.flatnonzero(self.status == SUSPECT):
            j = int(jj)
            if j not in blamed:
                self.misses[j] += 1
                if self.misses[j] >= clear:
                    self.kinds[j] = ""
                    self.set_status(j, OK, "cleared", t)
        return self.ready_to_confirm()

    def _episode(self, j: int, t: float, size: float) -> None:
        """Count a SUSPECT episode of sensor j; too many within the window fail it."""
        s = self.settings
        ep = self.episodes[j]
        ep.append(t)
        while ep and ep[0] < t - s.intermittent_window_s:
            ep.popleft()
        if len(ep) >= s.intermittent_limit:
            # repeated short episodes: spikes, or a fault growing through the per-sample
            # threshold; out of service now, the classifier tells which
            ep.clear()
            self.intermittent[j] = True
            self.fail(
                j,
                t,
                self.kinds[j] or "unknown",
                size,
                f"intermittent: {s.intermittent_limit} episodes in {s.intermittent_window_s:g} s",
            )

    def ready_to_confirm(self) -> BoolArray:
        """SUSPECT sensors blamed in at least ``confirm_samples`` samples, shape (n,)."""
        ready: BoolArray = (self.status == SUSPECT) & (self.hits >= self.settings.confirm_samples)
        return ready

    # -- data checks ------------------------------------------------------------------------

    def count_data(self, present: BoolArray, usable: BoolArray, repeat: BoolArray) -> None:
        """Count absent, rejected and repeated values (and present ones of OFFLINE sensors)."""
        self.absent = np.where(present, 0, self.absent + 1)
        self.bad = np.where(present & ~usable, self.bad + 1, 0)
        self.repeat = np.where(repeat, self.repeat + 1, 0)
        offline = self.status == OFFLINE
        self.online = np.where(offline & present, self.online + 1, 0)
        self.dirty = bool(
            self.absent.any() or self.bad.any() or self.repeat.any() or self.online.any()
        )

    def check_data(self, t: float) -> None:
        """The status changes the counters call for."""
        s = self.settings
        for j in range(self.n):
            st = int(self.status[j])
            if st in (OK, SUSPECT):
                if self.absent[j] >= s.offline_after:
                    self.set_status(j, OFFLINE, "offline", t)
                elif self.bad[j] >= s.dead_after:
                    self.fail(j, t, "dead", detail=f"{self.bad[j]} rejected values")
                elif s.stuck_after and self.repeat[j] >= s.stuck_after:
                    self.fail(j, t, "stuck", detail=f"{self.repeat[j]} identical outputs")
            elif st == OFFLINE and self.online[j] >= s.online_after:
                self.set_status(j, OK, "online", t)
            elif st == FAILED and self.kinds[j] in RECLASSIFIABLE:
                # a gross fault is often confirmed by the test before the data checks have
                # counted enough repeats or rejected values; they still name its type
                if self.bad[j] >= s.dead_after:
                    self.reclassify(j, t, "dead", f"{self.bad[j]} rejected values")
                elif s.stuck_after and self.repeat[j] >= s.stuck_after:
                    self.reclassify(j, t, "stuck", f"{self.repeat[j]} identical outputs")
