"""Writing accepted scale factors into the devices: policy, retries, journal, reconciliation.

A :class:`WriteBack` stands between the pipeline (or an operator) and a scale-factor store
(the CANopen nodes' object dictionaries, or the serial board's calibration file). Every write
follows the same path:

1. :meth:`WriteBack.check` applies the policy (mode, plausibility limit, rate limit, operator
   exclusions); a refusal is journalled as a ``policy`` record and nothing is sent.
2. An ``intent`` record is appended to the journal and fsync'd *before* the device is touched.
3. The store's write runs (download, read back, store); timeouts and other answers that leave
   the outcome uncertain retry the whole write, which is idempotent (same value, verified and
   stored again).
4. A ``result`` record (the value the device holds as read back, stored or not) is fsync'd.

The device's read-back value is the truth: an outcome never claims more than was read back.
A write still uncertain after its attempts is reported ``unknown``; its intent stays open and
is resolved by reading the device back at the next :meth:`WriteBack.reconcile` (start-up) or
before the next write to that sensor. :meth:`WriteBack.state` rebuilds, from the journal, the
last accepted scale factor of every sensor and the operator exclusions, so both survive a
restart.

Journal record kinds (besides the journal's own ``torn``), all with ``seq``, ``time``,
``kind``:

``intent``
    ``id`` (per journal, increasing), ``sensor``, ``label``, ``channel``, ``old`` (last value
    the journal saw the device hold, or null), ``new``, ``reason`` ("recalibrated", "manual",
    "operator", or "reconcile" for a start-up re-write), ``caller`` ({uid, pid, name} or null),
    ``forced``, ``detail``.
``result``
    ``id`` (of its intent), ``sensor``, ``label``, ``outcome`` ("stored", "failed", "unknown",
    or "applied": resolved by read-back, the device holds the value, storage not known),
    ``device`` (read back, null if unreadable), ``stored`` (true, false or null), ``error``,
    ``attempts``, and ``resolved`` (how an open intent was settled) when it settles one.
``reconcile``
    ``sensor``, ``label``, ``channel``, ``device`` (read at start-up, null if unreachable),
    ``journal`` (last accepted value in the journal, or null), ``agree`` (true, false or null
    when nothing to compare), ``action`` ("agree", "recorded", "adopted", "rewritten",
    "rewrite-failed", "rewrite-refused", "unreachable"), ``trust``, ``resolved`` (intent ids
    settled), ``now`` (device value after the action), ``accepted`` (value accepted from now
    on, or null), ``error``.
``exclude`` / ``include``
    ``sensor``, ``label``, ``caller``, ``detail``: operator exclusions.
``policy``
    ``sensor``, ``label``, ``value``, ``reason``, ``caller``, ``forced``, ``refusal``.
"""

from __future__ import annotations

import logging
import math
import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeGuard

from drivers.calibration import Calibration
from drivers.errors import DriverConfigError, SdoAbortError, VerificationError
from gateway.journal import Journal, JournalError, read_journal

__all__ = [
    "AUTOMATIC_REASONS",
    "MODES",
    "OUTCOMES",
    "REASONS",
    "JournalState",
    "ScaleStore",
    "WriteBack",
    "WriteOutcome",
    "WritePolicy",
    "WriteRequest",
    "same_scale",
]

logger = logging.getLogger(__name__)

#: Write-back policy modes: every request, operator requests only, none.
MODES = ("auto", "manual", "off")
#: Why a write is requested: the pipeline's in-flight recalibration, an operator applying a
#: recalibration (``recalibrate --apply``), an operator setting a value (``scale set``).
REASONS = ("recalibrated", "manual", "operator")
#: Reasons the policy mode, the rate limit and the exclusions apply to.
AUTOMATIC_REASONS = ("recalibrated",)
#: Outcomes of a request.
OUTCOMES = ("stored", "refused", "failed", "unknown")
#: Reason of the intent of a start-up re-write of the journalled value (trust="journal").
RECONCILE_REASON = "reconcile"
#: Journal-only outcome of an open intent settled by read-back: value present, storage unknown.
APPLIED = "applied"
#: Trust settings of :meth:`WriteBack.reconcile`.
TRUSTS = ("device", "journal")
#: Requests waiting for the worker; beyond this :meth:`WriteBack.submit` refuses at once.
DEFAULT_QUEUE_SIZE = 16
#: Refusals made while the queue was full, waiting to be journalled by the worker.
_MAX_DEFERRED_REFUSALS = 256

_F32 = struct.Struct("<f")
_STOP = object()
#: Refusal of the requests still queued when the write-back closes.
_STOPPING = "write-back stopping: not written"


class ScaleStore(Protocol):
    """Where the channels' scale factors live (:class:`drivers.sdo_store.SdoScaleStore` and
    :class:`drivers.file_store.FileScaleStore` satisfy it)."""

    @property
    def n_channels(self) -> int:
        """Number of channels, 0 first."""
        ...

    def read(self, channel: int) -> Calibration:
        """What the device holds now."""
        ...

    def write(
        self, channel: int, *, scale: float | None = None, bias: float | None = None
    ) -> Calibration:
        """Write, verify by read-back, store; return what the device now holds."""
        ...


def same_scale(a: float, b: float) -> bool:
    """True when two scale factors are the same value as a device stores it (float32)."""
    if a == b:
        return True
    if not (math.isfinite(a) and math.isfinite(b)):
        return False
    try:
        return _F32.pack(a) == _F32.pack(b)
    except (OverflowError, struct.error):
        return False


def _is_number(value: object) -> TypeGuard[int | float]:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return text or type(error).__name__


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class WritePolicy:
    """When and how scale factors may be written into the devices.

    Attributes
    ----------
    mode : str
        "auto" (automatic and operator requests), "manual" (operator requests only) or "off"
        (no device write at all, forced or not).
    max_relative_change : float
        Plausibility limit ``|new / factory - 1|``; requests beyond it are refused unless
        forced. In (0, 0.5].
    min_interval_s : float
        Per sensor, the shortest time between two automatic writes, in seconds, [0, 86400].
    attempts : int
        Tries of the whole idempotent write (download, read back, store) when its outcome is
        uncertain (timeouts, lost answers), 1..10. Refusals by the device are never retried.
    retry_backoff_s : float
        Wait before retry ``n`` is ``n * retry_backoff_s`` seconds, [0, 10].
    """

    mode: str = "auto"
    max_relative_change: float = 0.02
    min_interval_s: float = 60.0
    attempts: int = 3
    retry_backoff_s: float = 0.5

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode: value {self.mode!r} is not one of {', '.join(MODES)}")
        _check_range("max_relative_change", self.max_relative_change, 0.0, 0.5, low_open=True)
        _check_range("min_interval_s", self.min_interval_s, 0.0, 86400.0)
        if (
            isinstance(self.attempts, bool)
            or not isinstance(self.attempts, int)
            or not 1 <= self.attempts <= 10
        ):
            raise ValueError(f"attempts: value {self.attempts!r} outside 1..10")
        _check_range("retry_backoff_s", self.retry_backoff_s, 0.0, 10.0)


def _check_range(
    name: str, value: object, low: float, high: float, *, low_open: bool = False
) -> None:
    bracket = "(" if low_open else "["
    if (
        not _is_number(value)
        or not math.isfinite(float(value))
        or not (low < float(value) if low_open else low <= float(value))
        or not float(value) <= high
    ):
        raise ValueError(f"{name}: value {value!r} outside {bracket}{low:g}, {high:g}]")


@dataclass(frozen=True)
class WriteRequest:
    """A request to write one sensor's scale factor.

    Attributes
    ----------
    sensor : int
        Sensor index (0-based, the store's channel).
    value : float
        The new scale factor K.
    reason : str
        One of :data:`REASONS`.
    caller : mapping, optional
        Who asked: ``{"uid": ..., "pid": ..., "name": ...}`` (None for the gateway itself).
    forced : bool
        Skip the plausibility limit (journalled as such).
    detail : str
        Free text for the journal (the estimate's uncertainty, the operator's reason, ...).
    """

    sensor: int
    value: float
    reason: str
    caller: Mapping[str, Any] | None = None
    forced: bool = False
    detail: str = ""

    def __post_init__(self) -> None:
        if isinstance(self.sensor, bool) or not isinstance(self.sensor, int):
            raise ValueError(f"sensor: expected an integer index, got {self.sensor!r}")
        if not _is_number(self.value):
            raise ValueError(f"value: expected a number, got {self.value!r}")
        if self.reason not in REASONS:
            raise ValueError(f"reason: value {self.reason!r} is not one of {', '.join(REASONS)}")
        if self.caller is not None and (
            not isinstance(self.caller, Mapping)
            or not all(
                isinstance(k, str) and isinstance(v, str | int | float | bool | None)
                for k, v in self.caller.items()
            )
        ):
            raise ValueError(
                f"caller: expected a mapping of strings to plain values, got {self.caller!r}"
            )
        if not isinstance(self.forced, bool):
            raise ValueError(f"forced: expected true or false, got {self.forced!r}")
        if not isinstance(self.detail, str):
            raise ValueError(f"detail: expected a string, got {self.detail!r}")

    @property
    def automatic(self) -> bool:
        """True for the gateway's own requests (policy mode, rate limit, exclusions apply)."""
        return self.reason in AUTOMATIC_REASONS


@dataclass(frozen=True)
class WriteOutcome:
    """What became of a :class:`WriteRequest`.

    Attributes
    ----------
    request : WriteRequest
        The request.
    outcome : str
        "stored" (read back equal and stored), "refused" (policy or limits; nothing sent),
        "failed" (the device refused, verification failed, or the value did not land),
        "unknown" (no definite answer; settled later by read-back).
    device_value : float
        What the device holds now as read back (NaN if it could not be read). For a refusal
        nothing is read: the last value the journal saw the device hold (NaN if none).
    stored : bool or None
        Whether the new value is stored in the device (None when unknown).
    error : str
        One line; "" when stored.
    journal_id : int or None
        Id of the intent record; None when refused before any write.
    """

    request: WriteRequest
    outcome: str
    device_value: float
    stored: bool | None
    error: str
    journal_id: int | None


@dataclass(frozen=True)
class JournalState:
    """What the journal says, as rebuilt from its records.

    Attributes
    ----------
    accepted : mapping of int to float
        Sensor -> the last scale factor confirmed stored in the device (or adopted at
        start-up). Sensors the journal never saw are absent.
    excluded : frozenset of int
        Sensors the operator excluded (and did not include again).
    pending : mapping of int to tuple of int
        Sensor -> ids of intents without a definite result (their outcome is unknown).
    device : mapping of int to float
        Sensor -> the last value the journal saw the device hold.
    last_intent_id : int
        The highest intent id (0 when none).
    """

    accepted: Mapping[int, float]
    excluded: frozenset[int]
    pending: Mapping[int, tuple[int, ...]]
    device: Mapping[int, float]
    last_intent_id: int


class _StateBuilder:
    """Folds journal records, in order, into the write-back's state."""

    def __init__(self, n_sensors: int) -> None:
        self._n = n_sensors
        self.accepted: dict[int, float] = {}
        self.device: dict[int, float] = {}
        self.excluded: set[int] = set()
        self.pending: dict[int, dict[str, Any]] = {}  # intent id -> intent record
        self.last_intent_id = 0

    def _sensor(self, record: Mapping[str, Any]) -> int | None:
        sensor = record.get("sensor")
        if isinstance(sensor, int) and not isinstance(sensor, bool) and 0 <= sensor < self._n:
            return sensor
        return None

    def apply(self, record: Mapping[str, Any]) -> None:
        kind = record.get("kind")
        sensor = self._sensor(record)
        if kind == "intent":
            ident = record.get("id")
            if isinstance(ident, int) and sensor is not None and _is_number(record.get("new")):
                self.pending[ident] = dict(record)
                self.last_intent_id = max(self.last_intent_id, ident)
        elif kind == "result":
            intent = self.pending.get(record.get("id"))  # type: ignore[arg-type]
            if intent is None:
                return
            sensor = intent["sensor"]
            device = record.get("device")
            if record.get("outcome") != "unknown":
                del self.pending[intent["id"]]
            if not _is_number(device):
                return
            self.device[sensor] = float(device)
            if record.get("outcome") == "stored" and record.get("stored") is True:
                self.accepted[sensor] = float(device)
        elif kind == "reconcile" and sensor is not None:
            if _is_number(record.get("now")):
                self.device[sensor] = float(record["now"])
            if _is_number(record.get("accepted")):
                self.accepted[sensor] = float(record["accepted"])
        elif kind == "exclude" and sensor is not None:
            self.excluded.add(sensor)
        elif kind == "include" and sensor is not None:
            self.excluded.discard(sensor)

    def pending_for(self, sensor: int) -> list[dict[str, Any]]:
        return [i for _, i in sorted(self.pending.items()) if i["sensor"] == sensor]

    def snapshot(self) -> JournalState:
        pending: dict[int, tuple[int, ...]] = {}
        for ident, intent in sorted(self.pending.items()):
            pending[intent["sensor"]] = (*pending.get(intent["sensor"], ()), ident)
        return JournalState(
            accepted=dict(self.accepted),
            excluded=frozenset(self.excluded),
            pending=pending,
            device=dict(self.device),
            last_intent_id=self.last_intent_id,
        )


@dataclass(frozen=True)
class _Attempted:
    outcome: str
    device: float
    stored: bool | None
    error: str
    attempts: int


class WriteBack:
    """The write-back of scale factors, with its policy, journal and worker thread.

    Parameters
    ----------
    store : ScaleStore
        The devices (or calibration file); channel i is sensor i.
    journal : Journal
        An open journal; its existing records give the starting state. Not closed here.
    policy : WritePolicy
        Mode, limits and retries.
    labels : sequence of str
        Sensor labels ("S1", ...), one per channel, for messages and the journal.
    factory : sequence of float
        Factory scale factors, one per channel: the reference of the plausibility limit.
    clock : callable
        Monotonic seconds, for the rate limit (tests pass a fake clock).
    queue_size : int
        Requests :meth:`submit` may queue, 1..1024.

    Notes
    -----
    Device writes are serialised: one at a time, from the worker or from :meth:`write_now`.
    The rate limit counts from the intent of the last automatic write and is kept in memory
    only (it restarts with the process).
    """

    def __init__(
        self,
        store: ScaleStore,
        journal: Journal,
        policy: WritePolicy,
        labels: Sequence[str],
        factory: Sequence[float],
        *,
        clock: Callable[[], float] = time.monotonic,
        queue_size: int = DEFAULT_QUEUE_SIZE,
    ) -> None:
        if not isinstance(policy, WritePolicy):
            raise ValueError(f"policy: expected a WritePolicy, got {type(policy).__name__}")
        if not isinstance(journal, Journal):
            raise ValueError(f"journal: expected a Journal, got {type(journal).__name__}")
        n = store.n_channels
        labels = list(labels)
        if len(labels) != n or not all(isinstance(label, str) and label for label in labels):
            raise ValueError(f"labels: expected {n} non-empty strings (one per channel)")
        factory = list(factory)
        if len(factory) != n:
            raise ValueError(f"factory: expected {n} values (one per channel), got {len(factory)}")
        for index, value in enumerate(factory):
            if not _is_number(value) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"factory[{index}]: value {value!r} is not a positive number")
        if isinstance(queue_size, bool) or not isinstance(queue_size, int):
            raise ValueError(f"queue_size: expected an integer, got {queue_size!r}")
        if not 1 <= queue_size <= 1024:
            raise ValueError(f"queue_size: value {queue_size!r} outside 1..1024")
        self._store = store
        self._journal = journal
        self._policy = policy
        self._labels = tuple(labels)
        self._factory = tuple(float(v) for v in factory)
        self._clock = clock
        self._n = n
        self._builder = _StateBuilder(n)
        for record in read_journal(journal.path).records:
            self._builder.apply(record)
        self._state_lock = threading.Lock()  # the builder and the rate-limit stamps
        self._append_lock = threading.Lock()  # journal order == builder order
        self._write_lock = threading.Lock()  # one device write at a time
        self._last_automatic: dict[int, float] = {}
        self._queue: queue.Queue[object] = queue.Queue(maxsize=queue_size)
        self._done: list[WriteOutcome] = []
        self._deferred: deque[tuple[WriteRequest, str]] = deque(maxlen=_MAX_DEFERRED_REFUSALS)
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    # ---------------------------------------------------------------- properties
    @property
    def policy(self) -> WritePolicy:
        """The policy in force."""
        return self._policy

    @policy.setter
    def policy(self, policy: WritePolicy) -> None:
        if not isinstance(policy, WritePolicy):
            raise ValueError(f"policy: expected a WritePolicy, got {type(policy).__name__}")
        self._policy = policy

    @property
    def labels(self) -> tuple[str, ...]:
        """Sensor labels, channel 0 first."""
        return self._labels

    # ---------------------------------------------------------------- policy
    def check(self, request: WriteRequest) -> str | None:
        """Why the policy refuses ``request`` (one line), or None if it may be written.

        Pure: reads the policy, the journal state and the rate-limit clock, changes nothing.
        """
        given: object = request  # callers outside the type checker may pass anything
        if not isinstance(given, WriteRequest):
            return f"request: expected a WriteRequest, got {type(given).__name__}"
        sensor = request.sensor
        if not 0 <= sensor < self._n:
            return f"sensor: value {sensor!r} outside 0..{self._n - 1}"
        label = self._labels[sensor]
        value = float(request.value)
        if not math.isfinite(value) or value <= 0:
            return f"{label}: value {request.value!r} is not a finite positive scale factor"
        policy = self._policy
        if policy.mode == "off":
            return f"{label}: write-back policy is off: no device writes"
        if request.automatic and policy.mode == "manual":
            return (
                f"{label}: write-back policy is manual: {request.reason} K {value!r} is not "
                "written automatically"
            )
        with self._state_lock:
            excluded = sensor in self._builder.excluded
            last = self._last_automatic.get(sensor)
        if request.automatic and excluded:
            return f"{label}: excluded by the operator: no automatic write"
        if not request.forced:
            factory = self._factory[sensor]
            change = value / factory - 1.0
            if abs(change) > policy.max_relative_change:
                return (
                    f"{label}: value {value!r} is {change * 100:+.3f} % from the factory K "
                    f"{factory!r}, beyond the limit +-{policy.max_relative_change * 100:g} %"
                )
        if request.automatic and last is not None:
            elapsed = self._clock() - last
            if elapsed < policy.min_interval_s:
                return (
                    f"{label}: rate limit: last automatic write {elapsed:.1f} s ago, minimum "
                    f"interval {policy.min_interval_s:g} s"
                )
        return None

    def state(self) -> JournalState:
        """Accepted scale factors, exclusions and open intents, from the journal."""
        with self._state_lock:
            return self._builder.snapshot()

    # ---------------------------------------------------------------- operator exclusions
    def exclude(
        self, sensor: int, *, caller: Mapping[str, Any] | None = None, detail: str = ""
    ) -> dict[str, Any]:
        """Journal an operator exclusion of ``sensor`` (it survives a restart); return it."""
        return self._exclusion("exclude", sensor, caller, detail)

    def include(
        self, sensor: int, *, caller: Mapping[str, Any] | None = None, detail: str = ""
    ) -> dict[str, Any]:
        """Journal the end of an operator exclusion of ``sensor``; return the record."""
        return self._exclusion("include", sensor, caller, detail)

    def _exclusion(
        self, kind: str, sensor: int, caller: Mapping[str, Any] | None, detail: str
    ) -> dict[str, Any]:
        if isinstance(sensor, bool) or not isinstance(sensor, int) or not 0 <= sensor < self._n:
            raise ValueError(f"sensor: value {sensor!r} outside 0..{self._n - 1}")
        return self._append(
            {
                "kind": kind,
                "sensor": sensor,
                "label": self._labels[sensor],
                "caller": dict(caller) if caller is not None else None,
                "detail": detail,
            }
        )

    # ---------------------------------------------------------------- writing
    def write_now(self, request: WriteRequest, timeout: float | None = None) -> WriteOutcome:
        """Check, journal and write ``request``, blocking until its outcome is known.

        Parameters
        ----------
        request : WriteRequest
            What to write.
        timeout : float, optional
            Seconds to wait for a write already in progress, and after which no further
            retry starts (an attempt under way runs to its own bounded end).

        Returns
        -------
        WriteOutcome
            Never raises for device or journal trouble: the outcome says what happened.
        """
        if timeout is not None and (
            not _is_number(timeout) or not math.isfinite(timeout) or timeout <= 0
        ):
            raise ValueError(f"timeout: value {timeout!r} must be a positive number of seconds")
        deadline = None if timeout is None else time.monotonic() + timeout
        if not self._write_lock.acquire(timeout=-1 if timeout is None else timeout):
            return self._refuse(
                request, f"another device write did not finish within {timeout:g} s", True
            )
        try:
            return self._write_locked(request, deadline)
        finally:
            self._write_lock.release()

    def _write_locked(self, request: WriteRequest, deadline: float | None) -> WriteOutcome:
        refusal = self.check(request)
        if refusal is None:
            refusal = self._settle_before_write(request.sensor)
        if refusal is not None:
            return self._refuse(request, refusal, True)
        sensor, value = request.sensor, float(request.value)
        if request.automatic:
            with self._state_lock:
                self._last_automatic[sensor] = self._clock()
        try:
            intent = self._append_intent(
                sensor, value, request.reason, request.caller, request.forced, request.detail
            )
        except JournalError as error:
            # without its intent on disk the write must not happen
            logger.error("write-back: %s", error)
            return self._refuse(request, f"journal unwritable, nothing sent: {error}", False)
        attempted = self._attempt(sensor, value, deadline)
        self._append_result(intent, attempted)
        return WriteOutcome(
            request=request,
            outcome=attempted.outcome,
            device_value=attempted.device,
            stored=attempted.stored,
            error=attempted.error,
            journal_id=int(intent["id"]),
        )

    def _refuse(self, request: WriteRequest, refusal: str, journal: bool) -> WriteOutcome:
        logger.info("write-back refused: %s", refusal)
        if journal:
            self._journal_refusal(request, refusal)
        sensor = request.sensor if isinstance(request, WriteRequest) else -1
        with self._state_lock:
            last = self._builder.device.get(sensor, math.nan)
        return WriteOutcome(request, "refused", last, None, refusal, None)

    def _journal_refusal(self, request: WriteRequest, refusal: str) -> None:
        in_range = isinstance(request, WriteRequest) and 0 <= request.sensor < self._n
        try:
            self._append(
                {
                    "kind": "policy",
                    "sensor": request.sensor if in_range else None,
                    "label": self._labels[request.sensor] if in_range else None,
                    "value": _finite_or_none(float(request.value)) if in_range else None,
                    "reason": request.reason if in_range else None,
                    "caller": dict(request.caller) if in_range and request.caller else None,
                    "forced": request.forced if in_range else None,
                    "refusal": refusal,
                }
            )
        except JournalError as error:
            logger.error("write-back: refusal not journalled: %s", error)

    def _append(self, record: Mapping[str, Any]) -> dict[str, Any]:
        with self._append_lock:
            written = self._journal.append(record)
            with self._state_lock:
                self._builder.apply(written)
        return written

    def _append_intent(
        self,
        sensor: int,
        value: float,
        reason: str,
        caller: Mapping[str, Any] | None,
        forced: bool,
        detail: str,
    ) -> dict[str, Any]:
        with self._append_lock:
            with self._state_lock:
                ident = self._builder.last_intent_id + 1
                old = self._builder.device.get(sensor)
            record = {
                "kind": "intent",
                "id": ident,
                "sensor": sensor,
                "label": self._labels[sensor],
                "channel": sensor,
                "old": old,
                "new": value,
                "reason": reason,
                "caller": dict(caller) if caller is not None else None,
                "forced": forced,
                "detail": detail,
            }
            written = self._journal.append(record)
            with self._state_lock:
                self._builder.apply(written)
        logger.info(
            "write-back: intent #%d %s K %r -> %r (%s%s)",
            ident,
            self._labels[sensor],
            old,
            value,
            reason,
            ", forced" if forced else "",
        )
        return written

    def _append_result(
        self, intent: Mapping[str, Any], attempted: _Attempted, resolved: str | None = None
    ) -> None:
        record: dict[str, Any] = {
            "kind": "result",
            "id": intent["id"],
            "sensor": intent["sensor"],
            "label": intent["label"],
            "outcome": attempted.outcome,
            "device": _finite_or_none(attempted.device),
            "stored": attempted.stored,
            "error": attempted.error,
            "attempts": attempted.attempts,
        }
        if resolved is not None:
            record["resolved"] = resolved
        try:
            self._append(record)
        except JournalError as error:
            # the intent stays open: the next reconcile settles it by reading the device back
            logger.error("write-back: result of intent #%s not journalled: %s", intent["id"], error)
        level = logging.INFO if attempted.outcome in ("stored", APPLIED) else logging.WARNING
        logger.log(
            level,
            "write-back: result #%s %s: %s, device K %r%s",
            intent["id"],
            intent["label"],
            attempted.outcome,
            attempted.device,
            f" ({attempted.error})" if attempted.error else "",
        )

    def _read_back(self, sensor: int) -> float:
        try:
            return float(self._store.read(sensor).scale)
        except Exception as error:  # any store trouble: the value is simply not known
            logger.warning("write-back: %s: read-back failed: %s", self._labels[sensor], error)
            return math.nan

    def _attempt(self, sensor: int, value: float, deadline: float | None) -> _Attempted:
        """The store's write with retries of uncertain outcomes; never raises."""
        attempts = self._policy.attempts
        backoff = self._policy.retry_backoff_s
        last_error: Exception | None = None
        attempt = 0
        for attempt in range(1, attempts + 1):
            try:
                held = float(self._store.write(sensor, scale=value).scale)
            except (SdoAbortError, VerificationError, DriverConfigError) as error:
                # a definite refusal: retrying the same write would be refused again
                return _Attempted(
                    "failed", self._read_back(sensor), False, _one_line(error), attempt
                )
            except Exception as error:  # timeouts, lost answers, file trouble: outcome uncertain
                last_error = error
                logger.warning(
                    "write-back: %s: attempt %d/%d uncertain: %s",
                    self._labels[sensor],
                    attempt,
                    attempts,
                    error,
                )
                if attempt == attempts:
                    break
                wait = attempt * backoff
                if deadline is not None and time.monotonic() + wait >= deadline:
                    break
                if self._stopping.wait(wait):
                    break
                continue
            if same_scale(held, value):
                return _Attempted("stored", held, True, "", attempt)
            return _Attempted(
                "failed", held, False, f"device holds {held!r} after writing {value!r}", attempt
            )
        device = self._read_back(sensor)
        cause = _one_line(last_error) if last_error is not None else "no answer"
        if math.isnan(device):
            return _Attempted(
                "unknown",
                device,
                None,
                f"no definite answer after {attempt} attempt(s); device unreadable ({cause})",
                attempt,
            )
        if not same_scale(device, value):
            return _Attempted(
                "failed",
                device,
                False,
                f"not applied: device holds {device!r} ({cause})",
                attempt,
            )
        return _Attempted(
            "unknown",
            device,
            None,
            f"device holds {value!r} but storing it is unconfirmed after {attempt} attempt(s) "
            f"({cause})",
            attempt,
        )

    def _settle_before_write(self, sensor: int) -> str | None:
        """Settle the sensor's open intents by read-back; a refusal text if it cannot."""
        with self._state_lock:
            open_intents = self._builder.pending_for(sensor)
        if not open_intents:
            return None
        device = self._read_back(sensor)
        ids = ", ".join(f"#{i['id']}" for i in open_intents)
        if math.isnan(device):
            return (
                f"{self._labels[sensor]}: earlier write {ids} is unresolved and the device "
                "does not answer a read-back"
            )
        for intent in open_intents:
            self._append_result(intent, self._settled(intent, device), "read back before a write")
        return None

    def _settled(self, intent: Mapping[str, Any], device: float) -> _Attempted:
        if same_scale(device, float(intent["new"])):
            return _Attempted(APPLIED, device, None, "", 0)
        return _Attempted("failed", device, False, f"not applied: device holds {device!r}", 0)

    # ---------------------------------------------------------------- start-up
    def reconcile(self, trust: str = "device") -> list[dict[str, Any]]:
        """Compare every device with the journal at start-up; journal and return the findings.

        For each sensor: read the device; settle its open intents (a device holding an open
        intent's value gets the same idempotent write again so that it is stored; one that
        does not hold it was never written); then compare with the last accepted value in
        the journal. A disagreement is reported (warning and ``agree`` false) and, by
        ``trust``, either adopted ("device": the device's value is accepted) or corrected
        ("journal": the journalled value is written again, through intent and result).
        With the policy mode "off" nothing is written: open intents are only settled by the
        read-back and a disagreement is reported ("rewrite-refused" when trusting the
        journal).

        Parameters
        ----------
        trust : {"device", "journal"}
            Which side wins a disagreement.

        Returns
        -------
        list of dict
            The ``reconcile`` records, one per sensor, as journalled.
        """
        if trust not in TRUSTS:
            raise ValueError(f"trust: value {trust!r} is not one of {', '.join(TRUSTS)}")
        with self._write_lock:
            return [self._reconcile_one(sensor, trust) for sensor in range(self._n)]

    def _reconcile_one(self, sensor: int, trust: str) -> dict[str, Any]:
        label = self._labels[sensor]
        with self._state_lock:
            open_intents = self._builder.pending_for(sensor)
            expected = self._builder.accepted.get(sensor)
        record: dict[str, Any] = {
            "kind": "reconcile",
            "sensor": sensor,
            "label": label,
            "channel": sensor,
            "device": None,
            "journal": expected,
            "agree": None,
            "action": "unreachable",
            "trust": trust,
            "resolved": [],
            "now": None,
            "accepted": None,
            "error": "",
        }
        try:
            device = float(self._store.read(sensor).scale)
        except Exception as error:
            record["error"] = _one_line(error)
            logger.warning("reconcile %s: device unreachable: %s", label, error)
            return self._append(record)
        record["device"] = device
        now = device
        writes_allowed = self._policy.mode != "off"
        for intent in open_intents:
            if writes_allowed and same_scale(device, float(intent["new"])):
                # it landed; the same idempotent write again makes sure it is also stored
                attempted = self._attempt(sensor, float(intent["new"]), None)
                self._append_result(intent, attempted, "written again at start-up")
                if math.isfinite(attempted.device):
                    now = attempted.device
            else:
                self._append_result(intent, self._settled(intent, device), "read back at start-up")
            record["resolved"].append(intent["id"])
        with self._state_lock:
            expected = self._builder.accepted.get(sensor)
        record["journal"] = expected
        if expected is None:
            record.update(action="recorded", accepted=now)
        elif same_scale(now, expected):
            record.update(action="agree", agree=True, accepted=now)
        elif trust == "device":
            logger.warning(
                "reconcile %s: device holds K %r, journal says %r: adopting the device's value",
                label,
                now,
                expected,
            )
            record.update(action="adopted", agree=False, accepted=now)
        elif not writes_allowed:
            logger.warning(
                "reconcile %s: device holds K %r, journal says %r: write-back policy is off, "
                "not rewritten",
                label,
                now,
                expected,
            )
            record.update(action="rewrite-refused", agree=False, error="write-back policy is off")
        else:
            logger.warning(
                "reconcile %s: device holds K %r, journal says %r: writing the journal's value",
                label,
                now,
                expected,
            )
            record["agree"] = False
            try:
                intent = self._append_intent(
                    sensor, expected, RECONCILE_REASON, None, False, f"device held {now!r}"
                )
            except JournalError as error:
                record.update(action="rewrite-failed", error=_one_line(error))
            else:
                attempted = self._attempt(sensor, expected, None)
                self._append_result(intent, attempted)
                if math.isfinite(attempted.device):
                    now = attempted.device
                if attempted.outcome == "stored":
                    record.update(action="rewritten", accepted=now)
                else:
                    record.update(action="rewrite-failed", error=attempted.error)
        record["now"] = now
        return self._append(record)

    # ---------------------------------------------------------------- the worker
    def start(self) -> WriteBack:
        """Start the worker thread that runs :meth:`submit`'s requests. Returns self."""
        if self._closed:
            raise RuntimeError("write-back is closed; create a new one")
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="accelgw-writeback", daemon=True)
            self._thread.start()
        return self

    def submit(self, request: WriteRequest) -> None:
        """Queue ``request`` for the worker without blocking; see :meth:`outcomes`.

        A full queue, or a write-back not started or closed, gives an immediate "refused"
        outcome (journalled by the worker as soon as it can).
        """
        if self._thread is None or self._closed:
            refusal = "write-back is not running"
        else:
            try:
                self._queue.put_nowait(request)
                return
            except queue.Full:
                refusal = f"write queue full ({self._queue.maxsize} requests waiting)"
        logger.warning("write-back refused: %s", refusal)
        with self._state_lock:
            last = self._builder.device.get(getattr(request, "sensor", -1), math.nan)
            self._deferred.append((request, refusal))
            self._done.append(WriteOutcome(request, "refused", last, None, refusal, None))

    def outcomes(self) -> list[WriteOutcome]:
        """Outcomes completed since the last call, oldest first (never blocks for long)."""
        with self._state_lock:
            done, self._done = self._done, []
        return done

    def _journal_deferred(self) -> None:
        while True:
            with self._state_lock:
                if not self._deferred:
                    return
                request, refusal = self._deferred.popleft()
            self._journal_refusal(request, refusal)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            self._journal_deferred()
            if item is _STOP:
                return
            assert isinstance(item, WriteRequest)
            if self._stopping.is_set():
                outcome = self._refuse(item, _STOPPING, True)
            else:
                try:
                    outcome = self.write_now(item)
                except Exception as error:  # a bug must not kill the worker silently
                    logger.exception("write-back: request %r failed", item)
                    outcome = WriteOutcome(item, "failed", math.nan, None, _one_line(error), None)
            with self._state_lock:
                self._done.append(outcome)

    def close(self, timeout: float = 10.0) -> None:
        """Stop the worker: a write in progress finishes (waited for up to ``timeout`` s),
        queued ones are refused. The journal is left open. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stopping.set()
        thread = self._thread
        if thread is None:
            return
        while True:  # make room for the stop marker: what is still queued is refused
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, WriteRequest):
                with self._state_lock:
                    last = self._builder.device.get(item.sensor, math.nan)
                    self._deferred.append((item, _STOPPING))
                    self._done.append(WriteOutcome(item, "refused", last, None, _STOPPING, None))
        self._queue.put(_STOP)
        thread.join(timeout)
        if thread.is_alive():
            logger.warning("write-back: a device write still running after %g s", timeout)

    def __enter__(self) -> WriteBack:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
