"""One `fdir.estimate.Estimate` in, the gateway's CAN frames of that sample out.

Each sample gives five periodic frames, in this order: ``SpecificForceX``, ``SpecificForceY``,
``SpecificForceZ`` (force and delta-velocity of one axis each), ``Health`` and ``Diagnosis``,
all with the same ``Counter``; then, per "recalibrated" or "proposed" event of the sample, one
``ScaleFactorEvent`` followed by one ``ScaleFactorOld`` (when the old value is known), with a
counter of their own. `Publisher.send_scale_event` sends such a pair at any time (the
daemon's write-back outcomes). The layouts, IDs, limits and value tables come from the DBC
through `dbc.Codec`, which also fills in each frame's E2E CRC (`dbc.e2e`); this module only
maps the estimate's fields onto signal names (docs/messages.md).

Values the signals cannot carry are sent as the DBC's reserved codes, never clipped silently:
a force that is NaN becomes ``INVALID`` and one beyond the range ``ABOVE_MAX`` / ``BELOW_MIN``,
with ``Valid`` cleared in both cases.

The delta-velocity of a sample is its force times ``dt = 1 / rate_hz``, sent in whole steps
of the signal with the rounding remainder carried into the next sample
(`DeltaVelocityIntegrator`), so that the sum of the published steps stays within one step of
the integral of the estimate, however long the run. A sample whose estimate is not valid (or
not finite) is not integrated: its delta-velocity is sent as ``INVALID`` and the remainder
waits for the next valid sample.

```python
codec = Codec()
publisher = Publisher(codec, bus, rate_hz=200.0)
publisher.publish(estimate)          # frames of one sample; a failed send is counted, logged
publisher.send_scale_event(6, old=1.0, new=1.0, reason="WRITE_REFUSED")
```
"""

from __future__ import annotations

import logging
import math
import numbers
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import can
import numpy as np

from dbc import (
    DIAGNOSIS,
    FORCE_AXES,
    HEALTH,
    SCALE_EVENT,
    SCALE_OLD,
    Codec,
    DbcError,
    SignalValue,
)
from fdir.estimate import Estimate, Event

__all__ = [
    "FLAG_SIGNALS",
    "PERIODIC",
    "RATE_LIMITS_HZ",
    "SCALE_EVENT_KINDS",
    "DeltaVelocityIntegrator",
    "PublishError",
    "Publisher",
    "event_reason",
]

logger = logging.getLogger(__name__)

#: Estimate flag name (`fdir.estimate.FLAG_NAMES`) -> its bit in the Health frame.
FLAG_SIGNALS: Mapping[str, str] = {
    "time-not-increasing": "FlagTimeOrder",
    "time-not-finite": "FlagTimeNotFinite",
    "bad-value": "FlagBadValue",
    "absent": "FlagAbsent",
    "common-mode": "FlagCommonMode",
}

#: Event kinds that give a ScaleFactorEvent frame.
SCALE_EVENT_KINDS: tuple[str, ...] = ("recalibrated", "proposed")

#: The periodic messages of one sample, in the order they are sent.
PERIODIC: tuple[str, ...] = (*FORCE_AXES, HEALTH, DIAGNOSIS)

_AXES = "XYZ"
_REASONS = (
    "RECALIBRATED",
    "MANUAL",
    "PROPOSED",
    "CONTINUOUS",
    "WRITE_REFUSED",
    "WRITE_UNKNOWN",
    "HELD",
)

# Reserved codes of the DBC's value tables that the publisher relies on.
_INVALID, _ABOVE, _BELOW, _NA = "INVALID", "ABOVE_MAX", "BELOW_MIN", "NOT_AVAILABLE"
_NOT_FITTED, _NONE = "NOT_FITTED", "NONE"
_SATURATING = (_INVALID, _ABOVE, _BELOW)
_REQUIRED_NAMES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    *((m, f"Force{a}", _SATURATING) for m, a in zip(FORCE_AXES, _AXES, strict=True)),
    *((m, f"DeltaVelocity{a}", _SATURATING) for m, a in zip(FORCE_AXES, _AXES, strict=True)),
    (HEALTH, "Status0", (_NOT_FITTED,)),
    (DIAGNOSIS, "Threshold", (_ABOVE, _NA)),
    (DIAGNOSIS, "Suspect", (_NONE,)),
    (DIAGNOSIS, "SuspectEvidence", (_ABOVE,)),
    (SCALE_EVENT, "Reason", _REASONS),
    (SCALE_EVENT, "Uncertainty", (_ABOVE, _NA)),
    (SCALE_OLD, "Reason", _REASONS),
)

_FLOAT32_MAX = float(np.finfo(np.float32).max)

#: Sample rates the publisher accepts for the delta-velocity's dt = 1 / rate_hz.
RATE_LIMITS_HZ = (1.0, 10000.0)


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


class DeltaVelocityIntegrator:
    """Per-sample delta-velocity in whole signal steps, the rounding remainder carried on.

    For each axis, ``exact = force * dt / step + carry`` (in steps); the sample sends
    ``code = round(exact)`` and keeps ``carry = exact - code`` (at most half a step) for the
    next one. The sum of the codes of any run therefore differs from the integral of the
    force, in steps, by the last carry only: within half a step, never growing with time.

    Parameters
    ----------
    dt : float
        Sample period, seconds (> 0).
    step : float
        The signal's step (its DBC scale), m/s (> 0).
    limit : int
        Largest code magnitude the signal carries as a number. A code beyond it is reported
        as None (sent saturated) and that axis's carry restarts from 0.

    Attributes
    ----------
    carry : list of float
        The remainder per axis, in steps.
    """

    def __init__(self, dt: float, step: float, limit: int) -> None:
        for name, value in (("dt", dt), ("step", step)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise PublishError(f"{name}: {value!r} is not a positive finite number")
        if not (isinstance(limit, int) and limit > 0):
            raise PublishError(f"limit: {limit!r} is not a positive integer")
        self.dt = float(dt)
        self.step_size = float(step)
        self.limit = limit
        self._per_step = self.dt / self.step_size  # force -> steps of one sample
        self.carry = [0.0, 0.0, 0.0]

    def peek(self, force: Sequence[float]) -> tuple[list[int | None], list[float]]:
        """The codes of one sample and the carry after it, without committing them."""
        codes: list[int | None] = []
        carry: list[float] = []
        if len(force) != 3:
            raise PublishError(f"force: {len(force)} values, expected 3 (x, y, z)")
        for value, before in zip(force, self.carry, strict=True):
            if not math.isfinite(value):
                raise PublishError(f"force: {value!r} is not finite (do not integrate the sample)")
            exact = float(value) * self._per_step + before
            code = round(exact)
            if abs(code) > self.limit:
                codes.append(None)
                carry.append(0.0)
            else:
                codes.append(code)
                carry.append(exact - code)
        return codes, carry

    def step(self, force: Sequence[float]) -> list[int | None]:
        """Integrate one sample (three finite forces, m/s^2); the codes to send."""
        codes, self.carry = self.peek(force)
        return codes


class _Cycle(NamedTuple):
    """The values of one sample's frames and the state after it (committed by `frames`)."""

    rows: list[tuple[str, list[SignalValue]]]  # per frame: message, values in DBC order
    carry: list[float]  # delta-velocity remainder per axis, in steps
    events: int  # ScaleFactorEvent frames among the values
    integrated: bool  # the sample's force entered the delta-velocity


class Publisher:
    """Turns estimates into the gateway's CAN frames and sends them.

    Parameters
    ----------
    codec : dbc.Codec
        The database; it must hold the messages with the signals and reserved names this
        module uses (checked here).
    bus : can.BusABC, optional
        Where `publish` and `send_scale_event` send; `frames` needs none.
    send_timeout : float
        Seconds `bus.send` may wait for room in the transmit queue (0 to 1). A frame that
        does not fit in time is dropped and counted: the cycle never waits longer.
    rate_hz : float
        The estimates' sample rate (1 to 10000 Hz): the delta-velocity integrates over
        ``dt = 1 / rate_hz`` per estimate. Below ``full_range_rate_hz`` (50 Hz with the
        packaged DBC) a force near the end of its range gives a delta-velocity beyond its
        signal, sent saturated (a warning is logged here).
    scale_events_from_estimate : bool
        True: every "recalibrated" or "proposed" event of an estimate gives a ScaleFactorEvent.
        False: "recalibrated" events give none (the daemon sends the outcome of the device
        write itself with `send_scale_event`); "proposed" ones still do.

    Attributes
    ----------
    sent, send_errors, encode_errors, out_of_range : int
        Frames sent; frames whose send failed; cycles (or events) not published because they
        could not be encoded; values sent as a reserved code because they were beyond range.
    not_integrated : int
        Samples whose delta-velocity was sent as INVALID (estimate not valid or not finite).
    full_range_rate_hz : float
        The lowest rate at which the delta-velocity signal holds a full-range force.
    """

    def __init__(
        self,
        codec: Codec,
        bus: can.BusABC | None = None,
        *,
        send_timeout: float = 0.001,
        rate_hz: float = 200.0,
        scale_events_from_estimate: bool = True,
    ) -> None:
        if not (isinstance(send_timeout, int | float) and 0.0 <= send_timeout <= 1.0):
            raise PublishError(f"send_timeout: {send_timeout!r} s outside [0, 1]")
        low_rate, high_rate = RATE_LIMITS_HZ
        if not (
            isinstance(rate_hz, int | float)
            and not isinstance(rate_hz, bool)
            and low_rate <= rate_hz <= high_rate
        ):
            raise PublishError(f"rate_hz: {rate_hz!r} Hz outside [{low_rate:g}, {high_rate:g}]")
        if not isinstance(scale_events_from_estimate, bool):
            raise PublishError(
                f"scale_events_from_estimate: {scale_events_from_estimate!r} is not a bool"
            )
        self.codec = codec
        self.bus = bus
        self.send_timeout = float(send_timeout)
        self.rate_hz = float(rate_hz)
        self.scale_events_from_estimate = scale_events_from_estimate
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
            self._modulus = int(codec.limits(PERIODIC[0], "Counter")[1]) + 1
            for message in PERIODIC[1:]:
                if int(codec.limits(message, "Counter")[1]) + 1 != self._modulus:
                    raise PublishError(
                        f"codec: {message}.Counter counts to a different modulus than "
                        f"{PERIODIC[0]}.Counter ({self._modulus})"
                    )
            self._event_modulus = int(codec.limits(SCALE_EVENT, "Counter")[1]) + 1
            names = (*PERIODIC, SCALE_EVENT, SCALE_OLD)
            self._ids = {name: codec.frame_id(name) for name in names}
            self._extended = {name: codec.is_extended(name) for name in names}
            self._limits = {
                (message, signal): codec.limits(message, signal)
                for message in names
                for signal in codec.signal_names(message)
            }
            dv = codec.signal(FORCE_AXES[0], "DeltaVelocityX")
            dv_high = self._limits[FORCE_AXES[0], "DeltaVelocityX"][1]
            force_high = self._limits[FORCE_AXES[0], "ForceX"][1]
            self._packers = {name: codec.packer(name) for name in names}
            # per message: its packer, frame ID and ID kind, found with one lookup per frame
            self._heads = {
                name: (self._packers[name], self._ids[name], self._extended[name]) for name in names
            }
        except DbcError as error:
            raise PublishError(f"codec: {error}") from error
        self._place_signals()
        dv_step = float(dv.scale)
        self._dv_step = dv_step
        self._integrator = DeltaVelocityIntegrator(
            1.0 / self.rate_hz, dv_step, round(dv_high / dv_step)
        )
        # dv = force / rate: the signal holds a full-range force from this rate up
        self.full_range_rate_hz = force_high / dv_high
        if self.rate_hz < self.full_range_rate_hz:
            logger.warning(
                "rate_hz %g Hz: DeltaVelocity holds forces up to %g m/s^2 only (full range "
                "from %g Hz); beyond, it is sent saturated",
                self.rate_hz,
                dv_high * self.rate_hz,
                self.full_range_rate_hz,
            )
        self._counter = 0
        self._event_counter = 0
        self.sent = 0
        self.send_errors = 0
        self.encode_errors = 0
        self.out_of_range = 0
        self.not_integrated = 0
        self._failing = 0  # consecutive failed sends

    def _place_signals(self) -> None:
        """Where each value goes in its frame's row (the DBC's signal order), found once."""

        def places(message: str) -> dict[str, int]:
            return {name: k for k, name in enumerate(self._packers[message].signals)}

        def at(where: dict[str, int], message: str, signal: str) -> int:
            if signal not in where:
                raise PublishError(f"codec: {message} in {self.codec.source} lacks {signal}")
            return where[signal]

        self._axis_places: list[tuple[int, int, int, int]] = []
        for message, axis in zip(FORCE_AXES, _AXES, strict=True):
            where = places(message)
            self._axis_places.append(
                tuple(  # type: ignore[arg-type]
                    at(where, message, signal)
                    for signal in ("Counter", "Valid", f"Force{axis}", f"DeltaVelocity{axis}")
                )
            )
        where = places(HEALTH)
        self._health_len = len(where)
        self._status_places = [at(where, HEALTH, f"Status{k}") for k in range(self.capacity)]
        self._health_places = tuple(
            at(where, HEALTH, signal)
            for signal in ("Counter", "Mode", "FaultTolerance", "Detectable", "InEstimate")
        )
        self._flag_places = [
            (name, at(where, HEALTH, signal)) for name, signal in FLAG_SIGNALS.items()
        ]
        self._unmonitored_place = at(where, HEALTH, "FlagUnmonitored")
        self._health_template: list[SignalValue] = [0] * self._health_len
        for place in self._status_places:
            self._health_template[place] = _NOT_FITTED
        covered = {
            *self._status_places,
            *self._health_places,
            *(k for _, k in self._flag_places),
            self._unmonitored_place,
        }
        lacking = [name for name, k in where.items() if k not in covered]
        if lacking:  # a signal this module does not fill would fail every cycle
            raise PublishError(
                f"codec: {HEALTH} in {self.codec.source} has signal(s) {', '.join(lacking)} "
                "that the publisher does not fill"
            )
        self._force_limits = [
            self._limits[message, f"Force{axis}"]
            for message, axis in zip(FORCE_AXES, _AXES, strict=True)
        ]
        self._diagnosis_order = self._packers[DIAGNOSIS].signals
        filled = {"Counter", "Suspect", "Statistic", "Threshold", "SuspectEvidence"}
        if set(self._diagnosis_order) != filled:
            raise PublishError(
                f"codec: {DIAGNOSIS} in {self.codec.source} has signals "
                f"{', '.join(self._diagnosis_order)}; the publisher fills "
                f"{', '.join(sorted(filled))}"
            )

    @property
    def counter(self) -> int:
        """The Counter value the next cycle will carry."""
        return self._counter

    @property
    def event_counter(self) -> int:
        """The Counter value the next ScaleFactorEvent (and its ScaleFactorOld) will carry."""
        return self._event_counter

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

        Does not advance the counters nor the delta-velocity (`frames` does).

        Raises
        ------
        PublishError
            More sensors than the Health frame holds, arrays of the wrong shape, a sensor index
            outside the layout.
        """
        return [
            (name, dict(zip(self._packers[name].signals, row, strict=True)))
            for name, row in self._cycle(estimate).rows
        ]

    def _cycle(self, estimate: Estimate) -> _Cycle:
        """One sample's values and what committing it changes (`frames` commits)."""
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
        # plain floats from here: numpy's per-call overhead dominates on three values
        force_list: list[float] = sf.tolist()
        forces: list[SignalValue] = []
        numbers_only = True
        for (low, high), value in zip(self._force_limits, force_list, strict=True):
            if low <= value <= high:
                forces.append(value)
                continue
            numbers_only = False
            if value != value:  # NaN
                forces.append(_INVALID)
            else:
                self.out_of_range += 1
                forces.append(_ABOVE if value > high else _BELOW)
        estimate_valid = bool(estimate.valid)
        valid = estimate_valid and numbers_only
        # delta-velocity: only a valid, finite estimate is integrated
        integrate = estimate_valid and (numbers_only or all(math.isfinite(v) for v in force_list))
        carry = self._integrator.carry
        dv: list[SignalValue] = [_INVALID] * 3
        if integrate:
            codes, carry = self._integrator.peek(force_list)
            for k, code in enumerate(codes):
                if code is None:
                    self.out_of_range += 1
                    dv[k] = _ABOVE if force_list[k] > 0 else _BELOW
                else:
                    dv[k] = code * self._dv_step
        out: list[tuple[str, list[SignalValue]]] = []
        valid_code = int(valid)
        for k, axis_message in enumerate(FORCE_AXES):
            row: list[SignalValue] = [0, 0, 0, 0]
            at_counter, at_valid, at_force, at_dv = self._axis_places[k]
            row[at_counter] = counter
            row[at_valid] = valid_code
            row[at_force] = forces[k]
            row[at_dv] = dv[k]
            out.append((axis_message, row))

        # NOT_FITTED in the status places beyond the layout's sensors, 0 elsewhere until set
        health: list[SignalValue] = self._health_template.copy()
        for place, status in zip(self._status_places, estimate.status, strict=False):
            health[place] = status
        at_counter, at_mode, at_tolerance, at_detectable, at_used = self._health_places
        health[at_counter] = counter
        health[at_mode] = estimate.mode
        health[at_tolerance] = int(estimate.fault_tolerance)
        health[at_detectable] = int(estimate.detectable)
        # InEstimate = sum over used k of 2^k
        in_estimate = 0
        for k, inside in enumerate(used.tolist()):
            if inside:
                in_estimate |= 1 << k
        health[at_used] = in_estimate
        flags = estimate.flags
        if flags:
            for name, place in self._flag_places:
                health[place] = int(name in flags)
            unknown = set(flags) - set(FLAG_SIGNALS)
            if unknown:
                logger.debug("flags without a Health bit: %s", ", ".join(sorted(unknown)))
        # not a sample flag but the estimate's state: its values are no longer checked
        health[self._unmonitored_place] = int(not estimate.monitored)

        stat = float(estimate.statistic)
        if math.isfinite(stat) and abs(stat) > _FLOAT32_MAX:
            stat = math.copysign(math.inf, stat)  # float32 cannot hold it: say infinite
        ev = [0.0 if math.isnan(x) else x for x in evidence.tolist()]
        largest = max(ev, default=0.0)
        top = ev.index(largest) if largest > 0.0 else -1
        by_name: dict[str, SignalValue] = {
            "Counter": counter,
            "Suspect": top if top >= 0 else _NONE,
            "Statistic": stat,
            "Threshold": self._bounded(DIAGNOSIS, "Threshold", float(estimate.threshold)),
            "SuspectEvidence": (
                self._bounded(DIAGNOSIS, "SuspectEvidence", float(ev[top])) if top >= 0 else 0.0
            ),
        }
        diagnosis = [by_name[signal] for signal in self._diagnosis_order]
        out += [(HEALTH, health), (DIAGNOSIS, diagnosis)]
        events = 0
        for event in estimate.events:
            if event.kind not in SCALE_EVENT_KINDS:
                continue
            if event.kind == "recalibrated" and not self.scale_events_from_estimate:
                continue
            if not 0 <= event.sensor < n:
                raise PublishError(
                    f"event {event.kind!r}: sensor {event.sensor} outside 0..{n - 1}"
                )
            conf = float(event.confidence)
            # Uncertainty = 1 - confidence; a confidence above 1 means nothing
            uncertainty = 1.0 - conf if math.isfinite(conf) and conf <= 1.0 else math.nan
            for name, values in self._event_values(
                (self._event_counter + events) % self._event_modulus,
                int(event.sensor),
                float(event.old),
                float(event.new),
                event_reason(event),
                uncertainty,
            ):
                out.append((name, [values[signal] for signal in self._packers[name].signals]))
            events += 1
        return _Cycle(out, carry, events, integrate)

    def _event_values(
        self, counter: int, sensor: int, old: float, new: float, reason: str, uncertainty: float
    ) -> list[tuple[str, dict[str, SignalValue]]]:
        """The ScaleFactorEvent values, then ScaleFactorOld's when ``old`` can be sent."""
        # Uncertainty in ppm = relative standard error x 1e6
        ppm = uncertainty * 1e6 if math.isfinite(uncertainty) and uncertainty >= 0.0 else math.nan
        out: list[tuple[str, dict[str, SignalValue]]] = [
            (
                SCALE_EVENT,
                {
                    "Counter": counter,
                    "Sensor": sensor,
                    "Reason": reason,
                    "ScaleFactor": new,
                    "Uncertainty": self._bounded(SCALE_EVENT, "Uncertainty", ppm),
                },
            )
        ]
        low, high = self._limits[SCALE_OLD, "OldScaleFactor"]
        if math.isfinite(old) and low <= old <= high:
            out.append(
                (
                    SCALE_OLD,
                    {"Counter": counter, "Sensor": sensor, "Reason": reason, "OldScaleFactor": old},
                )
            )
        elif not math.isnan(old):
            logger.debug("old scale factor %r of sensor %d beyond [%g, %g]", old, sensor, low, high)
        return out

    # -- frames and sending -----------------------------------------------------------------

    def _messages(self, payloads: list[tuple[str, bytes]]) -> list[can.Message]:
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

    def frames(self, estimate: Estimate) -> list[can.Message]:
        """The frames of one sample (one call = one cycle: the counters advance).

        Returns
        -------
        list of can.Message
            SpecificForceX, Y, Z, Health, Diagnosis, then per "recalibrated" or "proposed"
            event a ScaleFactorEvent and its ScaleFactorOld; classic CAN with the DBC's IDs.

        Raises
        ------
        PublishError
            The estimate does not fit the frames (the message names the field, the value and
            the limit); the counters and the delta-velocity do not advance.
        """
        # one loop from rows to messages: this runs once per sample
        heads = self._heads
        messages: list[can.Message] = []
        append = messages.append
        try:
            cycle = self._cycle(estimate)
            for name, row in cycle.rows:
                pack, frame_id, extended = heads[name]
                data = pack(row)
                append(
                    can.Message(
                        arbitration_id=frame_id,
                        is_extended_id=extended,
                        data=data,
                        dlc=len(data),
                        is_fd=False,
                    )
                )
        except DbcError as error:
            raise PublishError(f"t={estimate.t!r}: {error}") from error
        self.not_integrated += int(not cycle.integrated)
        self._integrator.carry = cycle.carry
        self._counter = (self._counter + 1) % self._modulus
        self._event_counter = (self._event_counter + cycle.events) % self._event_modulus
        return messages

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
        return self._send(frames)

    def scale_event_frames(
        self, sensor: int, old: float, new: float, reason: str, uncertainty: float = math.nan
    ) -> list[can.Message]:
        """The frames of one scale-factor event (the event counter advances).

        Parameters are those of `send_scale_event`.

        Raises
        ------
        PublishError
            A parameter the frames cannot carry (names it, its value and the limit); the
            counter does not advance.
        """
        given: object = sensor  # callers from the control socket may pass anything
        if isinstance(given, bool) or not isinstance(given, numbers.Integral):
            raise PublishError(f"sensor: {sensor!r} is not an integer")
        if not 0 <= int(given) < self.capacity:
            raise PublishError(f"sensor: {sensor!r} outside 0..{self.capacity - 1}")
        table = self.codec.reason_codes
        if not isinstance(reason, str) or reason not in table:
            raise PublishError(f"reason: {reason!r} is not one of {', '.join(table)}")
        checked: dict[str, float] = {}
        given_numbers: tuple[tuple[str, object], ...] = (
            ("old", old),
            ("new", new),
            ("uncertainty", uncertainty),
        )
        for name, value in given_numbers:
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise PublishError(f"{name}: {value!r} is not a real number")
            checked[name] = float(value)
        low, high = self._limits[SCALE_EVENT, "ScaleFactor"]
        if not (math.isfinite(checked["new"]) and low <= checked["new"] <= high):
            raise PublishError(f"new: {new!r} outside [{low:g}, {high:g}]")
        low, high = self._limits[SCALE_OLD, "OldScaleFactor"]
        if not math.isnan(checked["old"]) and not (low <= checked["old"] <= high):
            raise PublishError(f"old: {old!r} outside [{low:g}, {high:g}] (NaN: unknown)")
        if not math.isnan(checked["uncertainty"]) and not (
            0.0 <= checked["uncertainty"] < math.inf
        ):
            raise PublishError(f"uncertainty: {uncertainty!r} is negative or infinite")
        values = self._event_values(
            self._event_counter,
            int(given),
            checked["old"],
            checked["new"],
            reason,
            checked["uncertainty"],
        )
        try:
            payloads = [(name, self.codec.encode(name, v)) for name, v in values]
        except DbcError as error:
            raise PublishError(f"scale event: {error}") from error
        self._event_counter = (self._event_counter + 1) % self._event_modulus
        return self._messages(payloads)

    def send_scale_event(
        self, sensor: int, old: float, new: float, reason: str, uncertainty: float = math.nan
    ) -> int:
        """Encode and send one scale-factor event now; returns how many frames were sent.

        Parameters
        ----------
        sensor : int
            Index of the sensor in the layout (0 to 8).
        old : float
            The scale factor before the event (NaN: unknown; then no ScaleFactorOld frame).
        new : float
            The scale factor the event is about, within [0.001, 1000]: the new one, or, for
            ``WRITE_REFUSED``, the one the device holds.
        reason : str
            A name of the Reason value table: ``RECALIBRATED``, ``MANUAL``, ``PROPOSED``,
            ``CONTINUOUS``, ``WRITE_REFUSED``, ``WRITE_UNKNOWN`` or ``HELD``.
        uncertainty : float
            Relative standard error of ``new`` as a fraction (9.5e-6 is sent as 9.5 ppm); NaN:
            not known.

        Returns
        -------
        int
            Frames sent (2, or 1 without the old value; fewer when a send fails, which is
            counted in `send_errors` and logged as in `publish`).

        Raises
        ------
        PublishError
            A bad parameter (see `scale_event_frames`), or the publisher has no bus.
        """
        if self.bus is None:
            raise PublishError("bus: the publisher has none (Publisher(codec, bus))")
        return self._send(self.scale_event_frames(sensor, old, new, reason, uncertainty))

    def _send(self, frames: list[can.Message]) -> int:
        """Send frames; count and log failures, never raise them."""
        assert self.bus is not None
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
