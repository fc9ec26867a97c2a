"""The gateway service: one object that owns the cycle loop and everything around it.

    source -> Pipeline.step -> publisher -> write-back policy -> journal
                      ^                                  |
                      +---- control requests (served in the cycle thread) <- control socket

`accelgw run`, `accelgw demo` and the tests all run this object. The pipeline is touched by
the cycle thread only: a control request that needs it is queued and executed between two
samples (`call`), so the FDIR state never sees two threads. Device writes run on the
write-back worker; their outcomes come back to the cycle thread, which makes the pipeline's
belief follow what the device really holds and publishes the ScaleFactorEvent with the
outcome's reason.

```python
service = GatewayService(load_config(path))
with service:                         # start(): source, reconcile, pipeline, control, READY
    service.run(stop_event)           # cycles until the event is set
```
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import can
import numpy as np

from dbc import Codec
from drivers.calibration import Calibration
from drivers.can_bus import open_bus
from drivers.canopen_counters import CanopenCounters
from drivers.canopen_source import CanopenSource, ChannelState
from drivers.canopen_source import SourceConfig as CanopenConfig
from drivers.errors import DeviceError, DriverConfigError, DriverError
from drivers.file_store import FileScaleStore
from drivers.sample import Sample
from drivers.serial_source import SerialSource
from drivers.source import SampleSource
from fdir import Pipeline, SensorArray
from fdir.errors import FdirError
from fdir.estimate import Estimate, Event
from fdir.presets import PRESET_NAMES
from gateway.config import ConfigError, GatewayConfig, load_config
from gateway.control import ControlRefused, ControlServer, ControlUsage
from gateway.journal import Journal
from gateway.layout_file import load_layout as load_file
from gateway.logsetup import set_level
from gateway.operations import Operations
from gateway.pipeline_setup import pipeline_from_config
from gateway.publisher import Publisher
from gateway.simulate import bus_options
from gateway.systemd import SystemdNotifier, watchdog_interval_s
from gateway.writeback import WriteBack, WriteOutcome, WritePolicy, WriteRequest

__all__ = ["COMMANDS", "GatewayService", "ServiceError"]

logger = logging.getLogger(__name__)

#: python-can interfaces that hand a process its own frames back (udp_multicast loops every
#: datagram back to its sender), so the source counts the daemon's own SYNC as foreign there.
_ECHOING_INTERFACES = frozenset({"udp_multicast"})

T = TypeVar("T")

#: Control commands and whether each needs write permission.
COMMANDS: Mapping[str, bool] = {
    "status": False,
    "scale-get": False,
    "recalibrate": False,  # write permission needed only with apply (checked in the handler)
    "scale-set": True,
    "exclude": True,
    "include": True,
    "reset-faults": True,
}

#: ScaleFactorEvent reason of a stored write, by the request's reason.
_STORED_REASON = {"recalibrated": "RECALIBRATED", "manual": "MANUAL", "operator": "MANUAL"}

#: How long a control request may wait for the cycle thread.
_CALL_TIMEOUT_S = 5.0


class ServiceError(RuntimeError):
    """The service cannot start or cannot go on (one line: what and why)."""


class ScaleStore(Protocol):
    """What the service needs of a scale-factor store (SDO or file)."""

    @property
    def n_channels(self) -> int: ...

    def read(self, channel: int) -> Calibration: ...

    def read_all(self) -> tuple[Calibration, ...]: ...

    def write(
        self, channel: int, *, scale: float | None = None, bias: float | None = None
    ) -> Calibration: ...


@dataclass
class ServiceCounters:
    """Cycle counters since start."""

    cycles: int = 0
    valid: int = 0
    published_frames: int = 0
    calls: int = 0
    writes_stored: int = 0
    writes_refused: int = 0
    writes_failed: int = 0
    writes_unknown: int = 0
    reloads: int = 0
    reloads_refused: int = 0


@dataclass
class _PendingWrite:
    """A scale factor the pipeline adopted, waiting for the device write's outcome."""

    event: Event
    request: WriteRequest
    waiter: Future[WriteOutcome] | None = None


def load_layout(config: GatewayConfig) -> SensorArray:
    """The configured layout: a preset, or a JSON layout file."""
    if config.layout.file:
        try:
            return load_file(config.layout.file)
        except Exception as error:  # UsageError and friends: one line
            raise ServiceError(f"layout.file: {error}") from error
    if config.layout.preset not in PRESET_NAMES:
        raise ServiceError(
            f"layout.preset: value {config.layout.preset!r} is not one of {', '.join(PRESET_NAMES)}"
        )
    return SensorArray.preset(config.layout.preset)


class GatewayService:
    """Source, pipeline, publisher, write-back, journal and control server, composed once.

    Parameters
    ----------
    config : GatewayConfig
        The validated configuration.
    notifier : SystemdNotifier, optional
        systemd's notify socket (one from the environment by default); the service closes it.
    on_estimate : callable, optional
        Called in the cycle thread with every sample and its estimate (the demo's screen).
    on_line : callable, optional
        Called with every line the service has to say to a person (writes, reconciliation).
    sample_rate_hz : float, optional
        The rate the data were taken at, when the bus replays them faster (the demo): sample
        times then come from the cycle number, ``seq / sample_rate_hz``, instead of the clock.
    """

    def __init__(
        self,
        config: GatewayConfig,
        *,
        notifier: SystemdNotifier | None = None,
        on_estimate: Callable[[Sample, Estimate], None] | None = None,
        on_line: Callable[[str], None] | None = None,
        sample_rate_hz: float | None = None,
    ) -> None:
        self.config = config
        self.sample_rate_hz = sample_rate_hz
        self.notifier = notifier or SystemdNotifier()
        self.on_estimate = on_estimate
        self.on_line = on_line
        self.array = load_layout(config)
        if len(config.source.node_ids) != self.array.n and config.source.kind == "canopen":
            raise ServiceError(
                f"source.node_ids: {len(config.source.node_ids)} nodes for the "
                f"{self.array.n} sensors of layout {self.array.name}"
            )
        self.counters = ServiceCounters()
        # Read and counted through SampleSource alone; only the bus, the node supervision and
        # the bus counters are CANopen's.
        self.source: SampleSource | None = None
        self.store: ScaleStore | None = None
        self.journal: Journal | None = None
        self.writeback: WriteBack | None = None
        self.pipeline: Pipeline | None = None
        self.publisher: Publisher | None = None
        self._publish_bus: can.BusABC | None = None  # publish.interface's bus, ours to close
        self.control: ControlServer | None = None
        self.last: Estimate | None = None
        self.events: deque[Event] = deque(maxlen=64)
        self.device_scale: list[float] = []
        self.proposals: dict[int, tuple[float, float, str]] = {}
        self._calls: queue.Queue[tuple[Callable[[], Any], Future[Any]]] = queue.Queue(64)
        self._pending: dict[int, _PendingWrite] = {}
        self._callers: dict[int, tuple[Mapping[str, Any] | None, Future[WriteOutcome]]] = {}
        # K values already in the device whose "recalibrated" event is still to come
        self._written: dict[int, float] = {}
        self._t0: float | None = None
        self._cycle_thread: int | None = None
        # the source's counters of set-aside frames at the last status (see _log_bus_anomalies)
        self._bus_seen: tuple[tuple[int, ...], int, int] | None = None
        self._next_status = 0.0
        self._next_watchdog = 0.0
        self._watchdog_s = watchdog_interval_s()
        self._reload_path: str | None = None
        self._started = False
        self._closed = False

    # -- life cycle ---------------------------------------------------------------------------

    def __enter__(self) -> GatewayService:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> GatewayService:
        """Open the source, reconcile the devices with the journal, build the pipeline, listen.

        Raises ServiceError (one line) when a part cannot be set up; what was opened is closed.
        """
        if self._started:
            return self
        self._started = True
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def _start(self) -> None:
        cfg = self.config
        self._open_source()
        assert self.store is not None
        journal_path = Path(cfg.state.journal)
        try:
            journal_path.parent.mkdir(parents=True, exist_ok=True)
            self.journal = Journal(journal_path)
        except OSError as error:
            raise ServiceError(f"state.journal: {journal_path}: {error}") from error
        factory = [c.scale for c in self._read_device_calibration()]
        self.writeback = WriteBack(
            self.store,
            self.journal,
            _policy(cfg),
            self.array.labels,
            factory,
        ).start()
        for record in self.writeback.reconcile(trust=cfg.writeback.trust_at_start):
            if record.get("action") not in ("agree", "recorded"):
                self._say(f"reconcile: {_describe_record(record)}")
        self.device_scale = [c.scale for c in self._read_device_calibration()]
        self.pipeline = self._build_pipeline(self.device_scale)
        for sensor in sorted(self.writeback.state().excluded):
            self.pipeline.exclude(sensor, detail="operator (kept from the journal)")
            self._say(f"{self.array.labels[sensor]} stays EXCLUDED (operator, journal)")
        if cfg.publish.enabled:
            self._open_publisher()
        if cfg.control.socket:
            self._open_control()
        self.notifier.ready(status=self.summary())
        logger.info("ready: %s", self.summary())

    def _open_publisher(self) -> None:
        """The gateway's frames: on their own bus when one is configured, else the source's."""
        cfg = self.config
        bus: can.BusABC
        if cfg.publish.interface:
            options = bus_options(
                cfg.publish.interface,
                port=cfg.source.multicast_port,
                hop_limit=cfg.source.multicast_hop_limit,
            )
            if cfg.publish.interface == "virtual":
                options["receive_own_messages"] = False
            try:
                bus = open_bus(cfg.publish.interface, cfg.publish.channel, **options)
            except (DeviceError, DriverConfigError) as error:
                raise ServiceError(f"publish: {error}") from error
            self._publish_bus = bus
        elif isinstance(self.source, CanopenSource):
            bus = self.source.bus
        else:
            logger.warning(
                "publish: the serial source has no CAN bus; set publish.interface and "
                "publish.channel to send the gateway's frames"
            )
            return
        self.publisher = Publisher(
            Codec(),
            bus,
            rate_hz=self.sample_rate_hz or cfg.source.sync_rate_hz,
            scale_events_from_estimate=False,
        )

    def _open_source(self) -> None:
        cfg = self.config.source
        n = self.array.n
        try:
            if cfg.kind == "serial":
                serial = SerialSource.open(cfg.serial_url, baudrate=cfg.baudrate)
                self.source = serial
                store = FileScaleStore(self.config.state.calibration_file, n)
                if not store.exists():
                    Path(store.path).parent.mkdir(parents=True, exist_ok=True)
                    store.create([Calibration(float(k), 0.0) for k in self.array.scale_factors])
                    self._say(f"calibration file {store.path} created with the layout's factors")
                self.store = store
                return
            source_config = CanopenConfig(
                node_ids=tuple(cfg.node_ids),
                sync_rate_hz=cfg.sync_rate_hz,
                sync_producer=cfg.sync_producer,
                deadline_s=cfg.deadline_s or None,
                heartbeat_ms=cfg.heartbeat_ms or None,
                sdo_timeout_s=cfg.sdo_timeout_s,
                sample_queue=max(64, int(4 * cfg.sync_rate_hz)),
            )
            extra: dict[str, Any] = {"bitrate": cfg.bitrate} if cfg.bitrate else {}
            if cfg.interface == "virtual":
                extra["receive_own_messages"] = False
            extra.update(
                bus_options(
                    cfg.interface, port=cfg.multicast_port, hop_limit=cfg.multicast_hop_limit
                )
            )
            source = CanopenSource.open(cfg.interface, cfg.channel, source_config, **extra)
            self.source = source
            source.start()
            self.store = source.store
            self._wait_for_nodes(source)
        except (DriverError, OSError) as error:
            raise ServiceError(f"source: {error}") from error

    def _wait_for_nodes(self, source: CanopenSource) -> None:
        cfg = self.config.source
        deadline = time.monotonic() + cfg.ready_timeout_s
        while True:
            answered = sum(c is not None for c in source.calibrations)
            if answered >= cfg.ready_nodes:
                return
            if time.monotonic() >= deadline:
                raise ServiceError(
                    f"source: {answered} of {len(source.node_ids)} nodes answered within "
                    f"{cfg.ready_timeout_s:g} s; source.ready_nodes asks {cfg.ready_nodes}"
                )
            self.notifier.status(f"waiting for nodes: {answered}/{cfg.ready_nodes} answered")
            source.next_event(timeout=0.2)

    def _read_device_calibration(self) -> list[Calibration]:
        """Every channel's calibration as the device (or file) holds it; the layout's where not."""
        assert self.store is not None
        out = []
        for channel in range(self.array.n):
            try:
                out.append(self.store.read(channel))
            except DriverError as error:
                k = float(self.array.scale_factors[channel])
                self._say(f"{self.array.labels[channel]}: scale factor unreadable ({error}); {k:g}")
                out.append(Calibration(k, 0.0))
        return out

    def _build_pipeline(self, scale_factors: list[float]) -> Pipeline:
        rate_hz = self.sample_rate_hz or self.config.source.sync_rate_hz
        try:
            return pipeline_from_config(self.array, scale_factors, self.config.fdir, rate_hz)
        except FdirError as error:
            raise ServiceError(f"fdir: {error}") from error

    def _open_control(self) -> None:
        c = self.config.control
        path = Path(c.socket)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.control = ControlServer(
                path,
                Operations(self).handle,
                commands=COMMANDS,
                mode=int(c.mode, 8),
                group=c.group or None,
                operator_group=c.operator_group or None,
            ).start()
        except OSError as error:
            raise ServiceError(f"control.socket: {path}: {error}") from error

    def close(self) -> None:
        """Last Health frame, STOPPING, then control, write-back, journal, source. Safe twice."""
        if self._closed:
            return
        self._closed = True
        self.notifier.stopping()
        if self.publisher is not None and self.last is not None:
            self.publisher.publish(self.last)
        for part in (self.control, self.writeback, self.journal, self.source):
            if part is None:
                continue
            try:
                part.close()
            except Exception as error:  # close everything else even when one part fails
                logger.warning("closing %s: %s", type(part).__name__, error)
        if self._publish_bus is not None:
            try:
                self._publish_bus.shutdown()
            except Exception as error:
                logger.warning("closing the publish bus: %s", error)
        self.notifier.close()

    # -- the cycle ----------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Cycle until ``stop`` is set (or the source is closed)."""
        while not stop.is_set():
            self.cycle(timeout=0.1)

    def cycle(self, timeout: float = 0.1) -> Estimate | None:
        """Wait up to ``timeout`` for a sample and process it; serve queued control calls."""
        assert self.source is not None and self.pipeline is not None
        self._cycle_thread = threading.get_ident()
        self._serve_calls()
        self._take_outcomes()
        if self._reload_path is not None:
            self._reload()
        sample = self.source.read(timeout=timeout)
        if sample is None:
            self._heartbeat(time.monotonic(), completed=False)
            return None
        t = self._sample_time(sample)
        est = self.pipeline.step(t, np.asarray(sample.raw), np.asarray(sample.present))
        self.last = est
        self.counters.cycles += 1
        self.counters.valid += int(est.valid)
        if self.publisher is not None:
            self.counters.published_frames += self.publisher.publish(est)
        if self.on_estimate is not None:
            self.on_estimate(sample, est)
        for event in est.events:
            self._record(event)
            if event.kind == "recalibrated" and event.sensor >= 0:
                self._on_recalibrated(event)
        if self.control is not None and self.control.watching:
            self.control.broadcast(self.report())
        self._heartbeat(time.monotonic(), completed=True)
        return est

    def _sample_time(self, sample: Sample) -> float:
        """Seconds since the first sample: from the clock, or from the cycle number."""
        if self.sample_rate_hz is not None:
            return sample.seq / self.sample_rate_hz
        if self._t0 is None:
            self._t0 = sample.t
        return sample.t - self._t0

    def _heartbeat(self, now: float, completed: bool) -> None:
        """WATCHDOG=1 only while cycles complete; STATUS= every status interval."""
        if completed and self._watchdog_s and now >= self._next_watchdog:
            self.notifier.watchdog()
            self._next_watchdog = now + self._watchdog_s / 3.0
        if now >= self._next_status:
            text = self.summary()
            self.notifier.status(text)
            logger.info("status: %s", text)
            self._log_bus_anomalies()
            self._next_status = now + self.config.service.status_interval_s

    def bus_counters(self) -> dict[str, Any] | None:
        """Frames the CANopen source set aside, for the status reply (None: not CANopen).

        ``malformed`` is per channel (a wrong length, a non-finite value, an echo of a SYNC
        counter never sent); ``foreign_sync`` counts SYNC frames of another producer while
        this daemon produces SYNC (on udp_multicast also its own, which that interface hands
        back), ``bad_sync`` SYNC frames longer than one byte.
        """
        if self.source is None:
            return None
        counts = self.source.counters()
        if not isinstance(counts, CanopenCounters):
            return None
        return {
            "malformed": list(counts.malformed),
            "late": sum(counts.late),
            "missing": sum(counts.missing),
            "duplicate": sum(counts.duplicate),
            "foreign_sync": counts.foreign_sync,
            "bad_sync": counts.bad_sync,
            "error_frames": counts.error_frames,
            "bus_errors": counts.bus_errors,
        }

    def _log_bus_anomalies(self) -> None:
        """One warning per status interval in which frames were set aside (what, how many)."""
        bus = self.bus_counters()
        if bus is None:
            return
        seen = (tuple(bus["malformed"]), bus["foreign_sync"], bus["bad_sync"])
        before = self._bus_seen or ((0,) * len(seen[0]), 0, 0)
        self._bus_seen = seen
        new_malformed = {
            self.array.labels[j]: now - then
            for j, (now, then) in enumerate(zip(seen[0], before[0], strict=True))
            if now > then
        }
        foreign, bad = seen[1] - before[1], seen[2] - before[2]
        if self.config.source.interface in _ECHOING_INTERFACES:
            foreign = 0  # the daemon's own SYNC frames, handed back by the interface
        if new_malformed or foreign or bad:
            logger.warning(
                "bus: set aside since the last status: malformed frames %s; "
                "SYNC of another producer %d; SYNC longer than 1 byte %d",
                " ".join(f"{label}={n}" for label, n in new_malformed.items()) or "0",
                foreign,
                bad,
            )

    def _record(self, event: Event) -> None:
        self.events.append(event)
        if logger.isEnabledFor(logging.INFO):  # the description is built only to be logged
            logger.info("event %s", _describe_event(self.array.labels, event))

    # -- scale factors: the pipeline proposes, the device decides ------------------------------

    def _on_recalibrated(self, event: Event) -> None:
        """The pipeline adopted a new K: write it by policy; it stands if the device holds it."""
        assert self.writeback is not None
        j = event.sensor
        if self._written.pop(j, None) == event.new:
            return  # an operator's write, stored and published already
        caller, waiter = self._callers.pop(j, (None, None))
        manual = event.detail.lower().startswith(("manual", "operator"))
        request = WriteRequest(
            sensor=j,
            value=float(event.new),
            reason="manual" if manual else "recalibrated",
            caller=caller,
            detail=event.detail,
        )
        self._pending[j] = _PendingWrite(event, request, waiter)
        self.writeback.submit(request)

    def _take_outcomes(self) -> None:
        assert self.writeback is not None and self.pipeline is not None
        for outcome in self.writeback.outcomes():
            pending = self._pending.pop(outcome.request.sensor, None)
            self._apply_outcome(outcome, pending)
            if pending is not None and pending.waiter is not None:
                pending.waiter.set_result(outcome)

    def _apply_outcome(self, outcome: WriteOutcome, pending: _PendingWrite | None) -> None:
        assert self.pipeline is not None
        j = outcome.request.sensor
        label = self.array.labels[j]
        t = self.last.t if self.last is not None else math.nan
        old = pending.event.old if pending is not None else float(self.pipeline.scale_factors[j])
        new = outcome.request.value
        sigma = _uncertainty(pending.event if pending else None)
        device = outcome.device_value
        if outcome.outcome == "stored":
            self.counters.writes_stored += 1
            self.device_scale[j] = device
            if pending is None:  # an operator's write: the pipeline follows now
                self._written[j] = device
                self.pipeline.set_scale_factor(j, device, t, detail="operator")
            reason = _STORED_REASON.get(outcome.request.reason, "MANUAL")
            self._say(f"{label}: K {old:.6f} -> {device:.6f} written, read back and stored")
        else:
            held = device if math.isfinite(device) else old
            if pending is not None:
                self.pipeline.restore_scale_factor(
                    j, held, t, detail=f"write {outcome.outcome}: {outcome.error}"
                )
            if math.isfinite(device):
                self.device_scale[j] = device
            if outcome.outcome == "refused":
                self.counters.writes_refused += 1
                reason = "HELD"
                self.proposals[j] = (new, sigma, outcome.error)
            elif outcome.outcome == "failed":
                self.counters.writes_failed += 1
                reason = "WRITE_REFUSED"
            else:
                self.counters.writes_unknown += 1
                reason = "WRITE_UNKNOWN"
            self._say(
                f"{label}: K {new:.6f} not in the device ({outcome.outcome}: {outcome.error}); "
                f"the pipeline keeps {held:.6f}"
            )
        if self.publisher is not None:
            self.publisher.send_scale_event(
                j, old, device if math.isfinite(device) else new, reason, sigma
            )

    def write_scale(
        self, sensor: int, value: float, *, forced: bool, reason: str, caller: Mapping[str, Any]
    ) -> WriteOutcome:
        """An operator's write (`scale set`): blocking; the pipeline follows the device."""
        assert self.writeback is not None
        request = WriteRequest(
            sensor=sensor,
            value=value,
            reason="operator",
            caller=caller,
            forced=forced,
            detail=reason,
        )
        outcome = self.writeback.write_now(request, timeout=_CALL_TIMEOUT_S * 4)
        self.call(lambda: self._apply_outcome(outcome, None))
        return outcome

    def expect_write(self, sensor: int, caller: Mapping[str, Any]) -> Future[WriteOutcome]:
        """The next recalibration of ``sensor`` comes from this caller; its outcome resolves the
        returned future (cycle thread only)."""
        future: Future[WriteOutcome] = Future()
        self._callers[sensor] = (caller, future)
        return future

    # -- control calls ------------------------------------------------------------------------

    def call(self, fn: Callable[[], T], timeout: float = _CALL_TIMEOUT_S) -> T:
        """Run ``fn`` in the cycle thread (between two samples) and return its result.

        Called from the cycle thread itself, it runs at once. Raises ControlRefused when the
        cycle does not take it within ``timeout`` (a stalled service).
        """
        if threading.get_ident() == self._cycle_thread or self._cycle_thread is None:
            return fn()
        future: Future[T] = Future()
        try:
            self._calls.put(((fn), future), timeout=timeout)
        except queue.Full:
            raise ControlRefused("the service is busy (call queue full)") from None
        try:
            return future.result(timeout=timeout)
        except TimeoutError:
            raise ControlRefused(f"the cycle did not answer within {timeout:g} s") from None

    def _serve_calls(self) -> None:
        # asked every cycle, found empty almost always: no exception on that path
        while not self._calls.empty():
            try:
                fn, future = self._calls.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue
            self.counters.calls += 1
            try:
                future.set_result(fn())
            except BaseException as error:  # the caller's thread re-raises it
                future.set_exception(error)

    # -- reload ---------------------------------------------------------------------------------

    def request_reload(self, path: str) -> None:
        """Ask the cycle thread to reload the configuration file (SIGHUP; thread-safe)."""
        self._reload_path = path

    def _reload(self) -> None:
        path, self._reload_path = self._reload_path, None
        assert path is not None and self.writeback is not None
        self.notifier.reloading()
        try:
            new = load_config(path)
        except ConfigError as error:
            self.counters.reloads_refused += 1
            logger.error("reload refused, the running configuration stays: %s", error)
            self.notifier.ready(status=self.summary())
            return
        fixed = new.changed_outside_reloadable(self.config)
        if fixed:
            logger.warning("reload: %s changed; those take effect at restart", ", ".join(fixed))
        if new.fdir != self.config.fdir:
            self._rebuild_pipeline(new)
        self.writeback.policy = _policy(new)
        set_level(new.service.log_level)
        self.config = dataclasses.replace(
            self.config, fdir=new.fdir, writeback=new.writeback, service=new.service
        )
        self.counters.reloads += 1
        logger.info("configuration reloaded from %s", path)
        self.notifier.ready(status=self.summary())

    def _rebuild_pipeline(self, new: GatewayConfig) -> None:
        """New thresholds: a new pipeline with the same beliefs (K, exclusions, failures)."""
        assert self.pipeline is not None
        old = self.pipeline
        saved = self.config
        self.config = dataclasses.replace(self.config, fdir=new.fdir)
        try:
            pipeline = self._build_pipeline([float(k) for k in old.scale_factors])
        except ServiceError as error:
            self.config = saved
            logger.error("reload: %s; the running pipeline stays", error)
            return
        for j, status in enumerate(old.status):
            if status in ("EXCLUDED", "FAILED"):
                pipeline.exclude(j, detail=f"kept over a reload ({status.lower()})")
        self.pipeline = pipeline

    # -- what the operators see ---------------------------------------------------------------

    def summary(self) -> str:
        """One line for systemd's STATUS= and the log."""
        est = self.last
        if est is None or self.pipeline is None:
            return f"{self.array.name}: starting"
        bad = [
            f"{label}={status}"
            for label, status in zip(self.array.labels, est.status, strict=True)
            if status != "OK"
        ]
        return (
            f"{est.mode}, {self.counters.cycles} cycles, "
            f"{'valid' if est.valid else 'NOT valid'}"
            + (f"; {' '.join(bad)}" if bad else "; all sensors OK")
        )

    def report(self) -> dict[str, Any]:
        """The status reply and the watch report (cycle thread)."""
        assert self.pipeline is not None
        est = self.last
        pipe = self.pipeline
        counts: Counter[str] = Counter(pipe.status)
        sensors = []
        for j, label in enumerate(self.array.labels):
            sensors.append(
                {
                    "label": label,
                    "index": j,
                    "status": pipe.status[j],
                    "fault": pipe.fault_types[j],
                    "scale_factor": float(pipe.scale_factors[j]),
                    "device_scale_factor": _finite(self.device_scale[j])
                    if j < len(self.device_scale)
                    else None,
                    "evidence": _finite(float(est.evidence[j])) if est is not None else None,
                    "used": bool(est.used[j]) if est is not None else False,
                    "node": self.config.source.node_ids[j]
                    if self.config.source.kind == "canopen"
                    else None,
                    "channel_state": self._channel_state(j),
                }
            )
        return {
            "t": est.t if est is not None else None,
            "mode": pipe.mode,
            "valid": bool(est.valid) if est is not None else False,
            "monitored": bool(est.monitored) if est is not None else None,
            "specific_force": [_finite(float(v)) for v in est.specific_force]
            if est is not None
            else None,
            "statistic": _finite(est.statistic) if est is not None else None,
            "threshold": _finite(est.threshold) if est is not None else None,
            "fault_tolerance": est.fault_tolerance if est is not None else None,
            "layout": self.array.name,
            "samples": self.counters.cycles,
            "status_counts": dict(counts),
            "sensors": sensors,
            "policy": self.config.writeback.policy,
            "proposals": {
                self.array.labels[j]: {"scale_factor": k, "uncertainty": s, "why_held": why}
                for j, (k, s, why) in self.proposals.items()
            },
            "counters": dataclasses.asdict(self.counters),
            "source": self._source_counters(),
            "bus": self.bus_counters(),
            "events": [_event_dict(self.array.labels, e) for e in list(self.events)[-10:]],
        }

    def _source_counters(self) -> dict[str, Any]:
        """The source's own counters (drops, overruns, late and missing answers per node)."""
        if self.source is None:
            return {}
        return dataclasses.asdict(self.source.counters())

    def _channel_state(self, j: int) -> str | None:
        if isinstance(self.source, CanopenSource):
            state = self.source.channel_states()[j]
            return "online" if state is ChannelState.ONLINE else "offline"
        return None

    def sensor_index(self, given: Any) -> int:
        """A sensor named by label ("S1") or index (3 or "3"); ControlUsage otherwise."""
        labels = self.array.labels
        if isinstance(given, str) and given in labels:
            return labels.index(given)
        if isinstance(given, bool):
            given = None
        if isinstance(given, int) or (isinstance(given, str) and given.isdigit()):
            j = int(given)
            if 0 <= j < len(labels):
                return j
        raise ControlUsage(
            f"sensor: value {str(given)[:40]!r} is not one of {', '.join(labels)} "
            f"or an index 0..{len(labels) - 1}"
        )

    def _say(self, text: str) -> None:
        logger.info("%s", text)
        if self.on_line is not None:
            self.on_line(text)


def _policy(config: GatewayConfig) -> WritePolicy:
    w = config.writeback
    return WritePolicy(
        mode=w.policy,
        max_relative_change=w.max_relative_change,
        min_interval_s=w.min_interval_s,
        attempts=w.attempts,
    )


def _uncertainty(event: Event | None) -> float:
    """Relative standard error of a new K from its event's confidence (1 - relative std)."""
    if event is None or not math.isfinite(event.confidence):
        return math.nan
    return 1.0 - event.confidence


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _event_dict(labels: tuple[str, ...], event: Event) -> dict[str, Any]:
    return {
        "t": _finite(event.t),
        "kind": event.kind,
        "sensor": labels[event.sensor] if event.sensor >= 0 else None,
        "fault": event.fault or None,
        "old": _finite(event.old),
        "new": _finite(event.new),
        "detail": event.detail or None,
    }


def _describe_event(labels: tuple[str, ...], event: Event) -> str:
    who = labels[event.sensor] if event.sensor >= 0 else "module"
    parts = [f"{event.kind} {who} t={event.t:.2f}"]
    if event.fault:
        parts.append(f"fault {event.fault}")
    if math.isfinite(event.old) and math.isfinite(event.new):
        parts.append(f"K {event.old:.6f} -> {event.new:.6f}")
    if event.detail:
        parts.append(event.detail)
    return "; ".join(parts)


def _describe_record(record: Mapping[str, Any]) -> str:
    keys = ("label", "action", "device", "journal", "error")
    return ", ".join(f"{k} {record[k]}" for k in keys if record.get(k) is not None)
