"""The control requests of the operators, carried out on a running `GatewayService`.

Each request arrives on a control-socket thread (`gateway.control.ControlServer`); whatever
touches the pipeline is run in the cycle thread through `GatewayService.call`. `Operations`
sees the service only through `ControlledService` (what a request may read or call), so the
service imports this module and not the other way round. Device writes
go through the service's write-back (journal, limits, read-back), never around it. Every
write request names its caller in the journal. The replies are documented in docs/control.md.
"""

from __future__ import annotations

import contextlib
import math
import pwd
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from typing import Any, Protocol, TypeVar

from drivers.errors import DriverError
from fdir import Pipeline, SensorArray
from fdir.errors import FdirError
from fdir.estimate import Estimate
from gateway.control import Caller, ControlRefused, ControlUsage
from gateway.writeback import ScaleStore, WriteBack, WriteOutcome

__all__ = ["DEFAULT_WINDOW_S", "MAX_WINDOW_S", "ControlledService", "Operations"]

T = TypeVar("T")

#: The longest calibration window an operator may open, and the one opened by default, s.
MAX_WINDOW_S = 600.0
DEFAULT_WINDOW_S = 30.0


class ControlledService(Protocol):
    """What the operators' requests read or call on the running service (`GatewayService`)."""

    @property
    def array(self) -> SensorArray: ...

    @property
    def pipeline(self) -> Pipeline | None: ...

    @property
    def writeback(self) -> WriteBack | None: ...

    @property
    def store(self) -> ScaleStore | None: ...

    @property
    def last(self) -> Estimate | None: ...

    def call(self, fn: Callable[[], T], timeout: float = ...) -> T:
        """Run ``fn`` in the cycle thread and return its result."""
        ...

    def report(self) -> dict[str, Any]:
        """The status reply (cycle thread)."""
        ...

    def write_scale(
        self, sensor: int, value: float, *, forced: bool, reason: str, caller: Mapping[str, Any]
    ) -> WriteOutcome:
        """An operator's write of one scale factor, blocking."""
        ...

    def expect_write(self, sensor: int, caller: Mapping[str, Any]) -> Future[WriteOutcome]:
        """The next recalibration of ``sensor`` is this caller's (cycle thread)."""
        ...

    def sensor_index(self, given: Any) -> int:
        """A sensor named by label or index; ControlUsage otherwise."""
        ...


class Operations:
    """The handler a `ControlServer` calls: ``handle(command, request, caller) -> reply``."""

    def __init__(self, service: ControlledService) -> None:
        self.service = service
        self._table: dict[str, Callable[[Mapping[str, Any], Caller], dict[str, Any]]] = {
            "status": self.status,
            "scale-get": self.scale_get,
            "scale-set": self.scale_set,
            "recalibrate": self.recalibrate,
            "exclude": self.exclude,
            "include": self.include,
            "reset-faults": self.reset_faults,
        }

    def handle(self, command: str, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        """Carry out one request; ControlUsage / ControlRefused name what is wrong."""
        action = self._table.get(command)
        if action is None:
            raise ControlUsage(f"cmd: {command!r} is not one of {', '.join(self._table)}")
        try:
            return action(request, caller)
        except (FdirError, DriverError) as error:
            raise ControlRefused(str(error)) from error

    # -- reading --------------------------------------------------------------------------------

    def status(self, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        return self.service.call(self.service.report)

    def scale_get(self, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        service = self.service
        sensors = self._sensors(request.get("sensor"))
        believed = service.call(lambda: [float(k) for k in _pipeline(service).scale_factors])
        assert service.writeback is not None and service.store is not None
        journal = service.writeback.state().accepted
        out = []
        for j in sensors:
            try:
                device: float | None = service.store.read(j).scale
                error = None
            except DriverError as failure:
                device, error = None, str(failure)
            entry: dict[str, Any] = {
                "label": service.array.labels[j],
                "index": j,
                "pipeline": believed[j],
                "device": device,
                "journal": journal.get(j),
            }
            if error:
                entry["error"] = error
            entry["agree"] = device is not None and math.isclose(device, believed[j], rel_tol=1e-6)
            out.append(entry)
        return {"sensors": out}

    # -- writing --------------------------------------------------------------------------------

    def scale_set(self, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        j = self._sensor(request.get("sensor"))
        value = request.get("value")
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise ControlUsage(f"value: {str(value)[:40]!r} is not a finite number")
        forced = _flag(request, "force")
        reason = request.get("reason") or "operator"
        if not isinstance(reason, str) or len(reason) > 200:
            raise ControlUsage("reason: not a string of at most 200 characters")
        outcome = self.service.write_scale(
            j, float(value), forced=forced, reason=reason, caller=_who(caller)
        )
        return self._outcome_reply(j, outcome)

    def recalibrate(self, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        """Open an eq. 6 window now, wait ``window_s``, report; with ``apply``, adopt and write."""
        service = self.service
        j = self._sensor(request.get("sensor"))
        apply = _flag(request, "apply")
        if apply and not caller.may_write:
            raise ControlRefused(f"recalibrate --apply: uid {caller.uid} may not write")
        window = request.get("window_s")
        if window is None:
            window = DEFAULT_WINDOW_S
        if (
            isinstance(window, bool)
            or not isinstance(window, int | float)
            or not (0.5 <= window <= MAX_WINDOW_S)
        ):
            raise ControlUsage(f"window_s: value {window!r} outside [0.5, {MAX_WINDOW_S:g}] s")
        pipe = _pipeline(service)
        service.call(lambda: pipe.open_calibration(j, _now(service)))
        try:
            deadline = time.monotonic() + float(window)
            while time.monotonic() < deadline:
                time.sleep(min(0.1, max(0.0, deadline - time.monotonic())))
            fit = service.call(lambda: pipe.calibration_report(j))
            reply: dict[str, Any] = {
                "label": service.array.labels[j],
                "k_old": fit.k_old,
                "k": _finite(fit.k),
                "std_error": _finite(fit.std_error),
                "rel_change": _finite(fit.rel_change),
                "samples": fit.samples,
                "excitation_rms": _finite(fit.excitation_rms),
                "accepted": bool(fit.accepted),
                "reason": fit.reason or None,
                "applied": False,
            }
            if not apply:
                return reply
            if not fit.accepted:
                raise ControlRefused(
                    f"{service.array.labels[j]}: K {fit.k:.6f} not accepted: {fit.reason}"
                )
            future: Future[WriteOutcome] = service.call(lambda: _apply(service, j, _who(caller)))
        except BaseException:
            service.call(lambda: _close_window(service, j))
            raise
        outcome = future.result(timeout=30.0)
        reply.update(self._outcome_reply(j, outcome))
        reply["applied"] = outcome.outcome == "stored"
        return reply

    def exclude(self, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        return self._set_in_service(request, caller, "exclude")

    def include(self, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        return self._set_in_service(request, caller, "include")

    def _set_in_service(
        self, request: Mapping[str, Any], caller: Caller, kind: str
    ) -> dict[str, Any]:
        """An operator's exclude or include: the pipeline now, the journal for restarts."""
        j = self._sensor(request.get("sensor"))
        service = self.service
        pipe = _pipeline(service)
        act = pipe.exclude if kind == "exclude" else pipe.include
        service.call(lambda: act(j, _now(service), f"operator uid {caller.uid}"))
        self._journal(kind, j, _who(caller))
        return {"label": service.array.labels[j], "status": pipe.status[j]}

    def reset_faults(self, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        """Return FAILED and EXCLUDED sensors to service (one, or all but operator exclusions)."""
        service = self.service
        given = request.get("sensor")
        assert service.writeback is not None
        kept = set() if given is not None else set(service.writeback.state().excluded)
        sensors = self._sensors(given)

        def reset() -> list[str]:
            pipe = _pipeline(service)
            done = []
            for j in sensors:
                if j not in kept and pipe.status[j] in ("FAILED", "EXCLUDED", "CALIBRATING"):
                    pipe.include(j, _now(service), f"faults reset by uid {caller.uid}")
                    done.append(service.array.labels[j])
            return done

        done = service.call(reset)
        for label in done:
            self._journal("include", service.array.labels.index(label), _who(caller))
        return {"reset": done, "kept_excluded": [service.array.labels[j] for j in sorted(kept)]}

    # -- helpers --------------------------------------------------------------------------------

    def _sensor(self, given: Any) -> int:
        if given is None:
            raise ControlUsage("sensor: missing (a label such as S1, or an index)")
        return self.service.sensor_index(given)

    def _sensors(self, given: Any) -> list[int]:
        if given is None:
            return list(range(self.service.array.n))
        return [self._sensor(given)]

    def _journal(self, kind: str, j: int, who: Mapping[str, Any]) -> None:
        """An operator's exclusion or inclusion, journalled so that it survives a restart."""
        writeback = self.service.writeback
        assert writeback is not None
        if kind == "exclude":
            writeback.exclude(j, caller=who, detail="operator")
        else:
            writeback.include(j, caller=who, detail="operator")

    def _outcome_reply(self, j: int, outcome: WriteOutcome) -> dict[str, Any]:
        reply = {
            "label": self.service.array.labels[j],
            "outcome": outcome.outcome,
            "requested": outcome.request.value,
            "device": _finite(outcome.device_value),
            "stored": outcome.stored,
            "forced": outcome.request.forced,
            "journal_id": outcome.journal_id,
        }
        if outcome.outcome != "stored":
            raise ControlRefused(
                f"{self.service.array.labels[j]}: K {outcome.request.value:.6f} "
                f"{outcome.outcome}: {outcome.error}"
            )
        return reply


def _pipeline(service: ControlledService) -> Any:
    assert service.pipeline is not None
    return service.pipeline


def _apply(service: ControlledService, j: int, who: Mapping[str, Any]) -> Future[WriteOutcome]:
    """Cycle thread: adopt the window's K; the recalibrated event goes to the write-back."""
    future = service.expect_write(j, who)
    # its "recalibrated" event comes out with the next sample, and the cycle hands it to the
    # write-back like an automatic one (with this caller)
    _pipeline(service).apply_calibration(j, t=_now(service))
    return future


def _close_window(service: ControlledService, j: int) -> None:
    with contextlib.suppress(FdirError):  # applied already, or never opened
        _pipeline(service).close_calibration(j)


def _now(service: ControlledService) -> float:
    return service.last.t if service.last is not None else math.nan


def _who(caller: Caller) -> dict[str, Any]:
    """The caller as the journal records it: uid, pid and user name."""
    try:
        name = pwd.getpwuid(caller.uid).pw_name
    except KeyError:
        name = str(caller.uid)
    return {"uid": caller.uid, "pid": caller.pid, "name": name}


def _flag(request: Mapping[str, Any], name: str) -> bool:
    value = request.get(name, False)
    if not isinstance(value, bool):
        raise ControlUsage(f"{name}: value {str(value)[:40]!r} is not true or false")
    return value


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
