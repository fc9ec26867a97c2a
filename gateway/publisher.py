"""One `fdir.estimate.Estimate` in, the gateway's CAN frames of that sample out.

Each sample gives three periodic frames, in this order: ``SpecificForce``, ``Health`` and
``Diagnosis`` (the same ``Counter`` in all three), then one ``ScaleFactorEvent`` per
"recalibrated" or "proposed" event of the sample. The layouts, IDs, limits and value tables
come from the DBC through `dbc.Codec`; this module only maps the estimate's fields onto signal
names (docs/messages.md).

Values the signals cannot carry are sent as the DBC's reserved codes, never clipped silently:
a force that is NaN becomes ``INVALID`` and one beyond the range ``ABOVE_MAX`` / ``BELOW_MIN``,
with ``Valid`` cleared in both cases.

```python
codec = Codec()
publisher = Publisher(codec, bus)
publisher.publish(estimate)          # frames of one sample; a failed send is counted, logged
```
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping

import can
import numpy as np

from dbc import DIAGNOSIS, FORCE, HEALTH, SCALE_EVENT, Codec, DbcError, SignalValue
from fdir.estimate import Estimate, Event

__all__ = ["FLAG_SIGNALS", "SCALE_EVENT_KINDS", "PublishError", "Publisher", "event_reason"]

logger = logging.getLogger(__name__)

#: Estimate flag name (`fdir.estimate.FLAG_NAMES`) -> its bit in the Health frame.
FLAG_SIGNALS: Mapping[str, str] = {
    "time-not-increasing": "FlagTimeOrder",
    "time-not-finite": "FlagTimeNotFinite",
    "bad-value": "FlagBadValue",
    "absent": "FlagAbsent",
}

#: Event kinds that give a ScaleFactorEvent frame.
SCALE_EVENT_KINDS: tuple[str, ...] = ("recalibrated", "proposed")

# Reserved codes of the DBC's value tables that the publisher relies on.
_INVALID, _ABOVE, _BELOW, _NA = "INVALID", "ABOVE_MAX", "BELOW_MIN", "NOT_AVAILABLE"
_NOT_FITTED, _NONE = "NOT_FITTED", "NONE"
_REQUIRED_NAMES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    (FORCE, "ForceX", (_INVALID, _ABOVE, _BELOW)),
    (FORCE, "ForceY", (_INVALID, _ABOVE, _BELOW)),
    (FORCE, "ForceZ", (_INVALID, _ABOVE, _BELOW)),
    (HEALTH, "Status0", (_NOT_FITTED,)),
    (DIAGNOSIS, "Threshold", (_ABOVE, _NA)),
    (DIAGNOSIS, "Suspect", (_NONE,)),
    (DIAGNOSIS, "SuspectEvidence", (_ABOVE,)),
    (SCALE_EVENT, "Reason", ("RECALIBRATED", "MANUAL", "PROPOSED", "CONTINUOUS")),
    (SCALE_EVENT, "Change", (_NA, _ABOVE, _BELOW)),
    (SCALE_EVENT, "Uncertainty", (_ABOVE, _NA)),
)

_FLOAT32_MAX = float(np.finfo(np.float32).max)


class PublishError(ValueError):
    """An estimate (or event) that cannot be published; names the field, value and limit."""


def event_reason(event: Event) -> str:
    """The ScaleFactorEvent reason of a "recalibrated" or "proposed" event.

    ``PROPOSED`` for a proposal; for an adopted scale factor, from the start of the event's
    detail as `fdir.selfcal` writes it: ``MANUAL`` ("manual calibration ...", or "manual" /
    "operator" from the control socket), ``CONTINUOUS`` ("continuous calibration ...": a
    proposal adopted automatically), else ``RECALIBRATED`` (eq. 6 after a failure).
    """
    if event.kind == "proposed":
        return "PROPOSED"
    detail = event.detail.strip().lower()
    if detail.startswith(("manual", "operator")):
        return "MANUAL"
    if detail.startswith("continuous"):
        return "CONTINUOUS"
    return "RECALIBRATED"


class Publisher:
    """Turns estimates into the gateway's CAN frames and sends them.

    Parameters
    ----------
    codec : dbc.Codec
        The database; it must hold the four messages with the signals and reserved names this
        module uses (checked here).
    bus : can.BusABC, optional
        Where `publish` sends; `frames` needs none.
    send_timeout : float
        Seconds `bus.send` may wait for room in the transmit queue (0 to 1). A frame that
        does not fit in time is dropped and counted: the cycle never waits longer.

    Attributes
    ----------
    sent, send_errors, encode_errors, out_of_range : int
        Frames sent; frames whose send failed; cycles not published because the estimate could
        not be encoded; values sent as a reserved code because they were beyond range.
    """

    def __init__(
        self, codec: Codec, bus: can.BusABC | None = None, *, send_timeout: float = 0.001
    ) -> None:
        if not (isinstance(send_timeout, int | float) and 0.0 <= send_timeout <= 1.0):
            raise PublishError(f"send_timeout: {send_timeout!r} s outside [0, 1]")
        self.codec = codec
        self.bus = bus
        self.send_timeout = float(send_timeout)
        try:
            for message, signal, names in _REQUIRED_NAMES:
                have = codec.choices(message, signal)
                lacking = [n for n in names if n not in have]
                if lacking:
                    raise PublishError(
                        f"codec: {message}.{signal} in {codec.source} lacks the value-table "
                        f"name(s) {', '.join(lacking)}"
                    )
            health = codec.signal_names(HEALTH)
            self.capacity = sum(1 for k in range(16) if f"Status{k}" in health)
            self._modulus = int(codec.limits(FORCE, "Counter")[1]) + 1
            for message in (HEALTH, DIAGNOSIS):
                if int(codec.limits(message, "Counter")[1]) + 1 != self._modulus:
                    raise PublishError(
                        f"codec: {message}.Counter counts to a different modulus than "
                        f"{FORCE}.Counter ({self._modulus})"
                    )
            names = (FORCE, HEALTH, DIAGNOSIS, SCALE_EVENT)
            self._ids = {name: codec.frame_id(name) for name in names}
            self._extended = {name: codec.is_extended(name) for name in names}
            self._limits = {
                (message, signal): codec.limits(message, signal)
                for message in names
                for signal in codec.signal_names(message)
            }
        except DbcError as error:
            raise PublishError(f"codec: {error}") from error
        self._counter = 0
        self.sent = 0
        self.send_errors = 0
        self.encode_errors = 0
        self.out_of_range = 0
        self._failing = 0  # consecutive failed sends

    @property
    def counter(self) -> int:
        """The Counter value the next cycle will carry."""
        return self._counter

    # -- mapping an estimate onto signals ---------------------------------------------------

    def _bounded(self, message: str, signal: str, value: float, missing: str = _NA) -> SignalValue:
        """A number within the signal's limits, else its reserved code (NaN: ``missing``)."""
        low, high = self._limits[message, signal]
        if math.isnan(value):
            return missing
        if value > high or value < low:
            self.out_of_range += 1
            logger.debug("%s.%s: %r beyond [%g, %g]", message, signal, value, low, high)
            return _ABOVE if value > high else _BELOW
        return value

    def values(self, estimate: Estimate) -> list[tuple[str, dict[str, SignalValue]]]:
        """The signal values of one sample's frames, as (message name, values) pairs.

        Does not advance the counter (`frames` does).

        Raises
        ------
        PublishError
            More sensors than the Health frame holds, arrays of the wrong shape, a sensor index
            outside the layout.
        """
        n = len(estimate.status)
        if not 1 <= n <= self.capacity:
            raise PublishError(f"status: {n} sensors, the Health frame holds 1 to {self.capacity}")
        sf = np.asarray(estimate.specific_force, dtype=float)
        if sf.shape != (3,):
            raise PublishError(f"specific_force: shape {sf.shape}, expected (3,)")
        used = np.asarray(estimate.used, dtype=bool)
        evidence = np.asarray(estimate.evidence, dtype=float)
        for name, array in (("used", used), ("evidence", evidence)):
            if array.shape != (n,):
                raise PublishError(f"{name}: shape {array.shape}, expected ({n},) like status")
        counter = self._counter

        # SpecificForce: a number within range or a reserved code; Valid only when all three
        # axes are numbers within range.
        force: dict[str, SignalValue] = {}
        for axis, v in zip("XYZ", sf, strict=True):
            force[f"Force{axis}"] = self._bounded(FORCE, f"Force{axis}", float(v), _INVALID)
        numbers = all(not isinstance(force[f"Force{axis}"], str) for axis in "XYZ")
        valid = bool(estimate.valid) and numbers
        force["Valid"] = int(valid)
        force["Counter"] = counter

        health: dict[str, SignalValue] = {}
        for k in range(self.capacity):
            health[f"Status{k}"] = estimate.status[k] if k < n else _NOT_FITTED
        health["Mode"] = estimate.mode
        health["Valid"] = int(valid)
        health["FaultTolerance"] = int(estimate.fault_tolerance)
        health["Detectable"] = int(estimate.detectable)
        health["Bases"] = int(estimate.bases)
        # InEstimate = sum over used k of 2^k
        health["InEstimate"] = int(sum(1 << k for k in np.flatnonzero(used)))
        flags = set(estimate.flags)
        for name, signal in FLAG_SIGNALS.items():
            health[signal] = int(name in flags)
        unknown = flags - set(FLAG_SIGNALS)
        if unknown:
            logger.debug("flags without a Health bit: %s", ", ".join(sorted(unknown)))
        health["Counter"] = counter

        stat = float(estimate.statistic)
        if math.isfinite(stat) and abs(stat) > _FLOAT32_MAX:
            stat = math.copysign(math.inf, stat)  # float32 cannot hold it: say infinite
        ev = np.nan_to_num(evidence, nan=0.0)
        top = int(np.argmax(ev)) if ev.size and float(ev.max()) > 0.0 else -1
        diagnosis: dict[str, SignalValue] = {
            "Statistic": stat,
            "Threshold": self._bounded(DIAGNOSIS, "Threshold", float(estimate.threshold)),
            "Suspect": top if top >= 0 else _NONE,
            "SuspectEvidence": (
                self._bounded(DIAGNOSIS, "SuspectEvidence", float(ev[top])) if top >= 0 else 0.0
            ),
            "Counter": counter,
        }
        out = [(FORCE, force), (HEALTH, health), (DIAGNOSIS, diagnosis)]
        out += [
            (SCALE_EVENT, self._event_values(e, n))
            for e in estimate.events
            if e.kind in SCALE_EVENT_KINDS
        ]
        return out

    def _event_values(self, event: Event, n: int) -> dict[str, SignalValue]:
        if not 0 <= event.sensor < n:
            raise PublishError(f"event {event.kind!r}: sensor {event.sensor} outside 0..{n - 1}")
        new, old = float(event.new), float(event.old)
        # Change = (new / old - 1) * 1e6 ppm
        change = (new / old - 1.0) * 1e6 if math.isfinite(old) and old > 0.0 else math.nan
        # Uncertainty = (1 - confidence) * 1e6 ppm; a confidence above 1 means nothing
        conf = float(event.confidence)
        uncertainty = (1.0 - conf) * 1e6 if math.isfinite(conf) and conf <= 1.0 else math.nan
        return {
            "Sensor": int(event.sensor),
            "Reason": event_reason(event),
            "ScaleFactor": new,
            "Change": self._bounded(SCALE_EVENT, "Change", change),
            "Uncertainty": self._bounded(SCALE_EVENT, "Uncertainty", uncertainty),
        }

    # -- frames and sending -----------------------------------------------------------------

    def frames(self, estimate: Estimate) -> list[can.Message]:
        """The frames of one sample (one call = one cycle: the counter advances).

        Returns
        -------
        list of can.Message
            SpecificForce, Health, Diagnosis, then one ScaleFactorEvent per "recalibrated" or
            "proposed" event, classic CAN with the DBC's IDs.

        Raises
        ------
        PublishError
            The estimate does not fit the frames (the message names the field, the value and
            the limit); the counter does not advance.
        """
        try:
            payloads = [(name, self.codec.encode(name, v)) for name, v in self.values(estimate)]
        except DbcError as error:
            raise PublishError(f"t={estimate.t!r}: {error}") from error
        self._counter = (self._counter + 1) % self._modulus
        return [
            can.Message(
                arbitration_id=self._ids[name],
                is_extended_id=self._extended[name],
                data=data,
                dlc=len(data),
                is_fd=False,
            )
            for name, data in payloads
        ]

    def publish(self, estimate: Estimate) -> int:
        """Send the frames of one sample; returns how many were sent.

        A frame that cannot be sent (full queue, bus error, interface gone) is counted in
        `send_errors` and logged (the first failure, then every failure count that is a power
        of ten, so that a dead bus does not flood the log); an estimate that cannot be encoded
        is counted in `encode_errors` and logged. Neither is raised: the cycle goes on.

        Raises
        ------
        PublishError
            The publisher has no bus.
        """
        if self.bus is None:
            raise PublishError("bus: the publisher has none (Publisher(codec, bus))")
        try:
            frames = self.frames(estimate)
        except PublishError as error:
            self.encode_errors += 1
            logger.error("sample not published (%d so far): %s", self.encode_errors, error)
            return 0
        sent = 0
        for message in frames:
            try:
                self.bus.send(message, timeout=self.send_timeout)
            except Exception as error:  # any backend failure: count it, never end the cycle
                self.send_errors += 1
                self._failing += 1
                if _power_of_ten(self.send_errors):
                    logger.warning(
                        "send of 0x%03X failed (%d failures so far): %s: %s",
                        message.arbitration_id,
                        self.send_errors,
                        type(error).__name__,
                        error,
                    )
                continue
            sent += 1
            if self._failing:
                logger.info("sending again after %d failed frames", self._failing)
                self._failing = 0
        self.sent += sent
        return sent


def _power_of_ten(count: int) -> bool:
    """True for 1, 10, 100, ..."""
    while count >= 10 and count % 10 == 0:
        count //= 10
    return count == 1
