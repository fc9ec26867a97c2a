"""``accelgw replay``: a recorded bus log through the live cycle assembly and the pipeline.

The log's SYNC and TPDO1 frames go through `drivers.assembly.CycleAssembler`, the class the
live CANopen source runs, with the configured deadline and supervision, judged on the log's
own time stamps; the samples go through `fdir.Pipeline.run` in one batch, with sample times in
seconds from the first SYNC (as ``accelgw run`` counts them from its first sample). The
initial scale factors come from the log's SDO traffic (expedited uploads and confirmed
downloads of object 0x2100): per node, the last transfer before the first SYNC, else the
first one after it; a node without any gets the configured layout's factor when a
configuration is given, else the EDS default 1.0.

When the log holds the gateway's own Health frames (``dbc/accelgw.dbc``), the live run's
status and mode changes are compared with the replay's, sample by sample: the n-th Health frame
is the gateway's n-th sample, which is the n-th SYNC cycle of the log when the recording began
before the gateway and the gateway lost no sample (a gap in the frames' alive counter says it
did).

```python
result = replay_log(Path("run.log"), ReplaySetup.from_config(load_config("gw.toml")))
summary = result.summary()          # what --json writes
```
"""

from __future__ import annotations

import dataclasses
import math
import struct
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from dbc import HEALTH, Codec
from dbc.e2e import E2EChecker
from drivers import device_profile as P
from drivers.assembly import AssemblyCounters, ClosedCycle, CycleAssembler
from drivers.canopen_source import SourceConfig
from fdir import Pipeline, SensorArray
from fdir.errors import FdirError
from fdir.estimate import MODE_NAMES, STATUS_NAMES, Event, RunResult
from gateway.config import FdirConfig, GatewayConfig
from gateway.pipeline_setup import pipeline_from_config
from gateway.replay_log import LogCounts, LogError, Progress, log_frames

__all__ = [
    "DEFAULT_SCALE_FACTOR",
    "LiveComparison",
    "ReplayError",
    "ReplayResult",
    "ReplaySetup",
    "ScaleFactorTraffic",
    "replay_log",
    "status_transitions",
]

#: The EDS default of the scale-factor object 0x2100.
DEFAULT_SCALE_FACTOR = 1.0
#: Samples per `Pipeline.run` call (progress between them; the results do not depend on it).
_RUN_BLOCK = 20_000

FloatArray = npt.NDArray[np.float64]

# SDO command specifiers (CiA 301): the upper three bits, and the flags of an expedited transfer.
_SDO_UPLOAD_RESPONSE = 0x40
_SDO_DOWNLOAD_REQUEST = 0x20
_SDO_DOWNLOAD_RESPONSE = 0x60
_SDO_ABORT = 0x80
_SDO_EXPEDITED = 0x02
_SDO_SIZE_GIVEN = 0x01
_REAL32 = struct.Struct("<f")


class ReplayError(ValueError):
    """A log that cannot be replayed, or settings that do not fit it (one line)."""


@dataclass(frozen=True)
class ReplaySetup:
    """What the replay needs to know of the live gateway that made the log.

    Attributes
    ----------
    array : SensorArray
        The layout.
    source : drivers.canopen_source.SourceConfig
        Node IDs, SYNC rate, deadline and supervision, as the live source had them.
    fdir : gateway.config.FdirConfig
        The pipeline's settings.
    fallback_scale : tuple of float or None
        Scale factors of the nodes the log's SDO traffic does not tell (the configured layout's);
        None: the EDS default 1.0.
    """

    array: SensorArray
    source: SourceConfig
    fdir: FdirConfig
    fallback_scale: tuple[float, ...] | None = None

    @classmethod
    def from_config(
        cls,
        config: GatewayConfig,
        array: SensorArray,
        *,
        config_given: bool,
    ) -> ReplaySetup:
        """The setup of the daemon ``config`` describes (its ``[source]`` and ``[fdir]``).

        Raises
        ------
        ReplayError
            The node IDs do not match the layout's sensors, or the source settings are refused.
        """
        cfg = config.source
        if len(cfg.node_ids) != array.n:
            raise ReplayError(
                f"source.node_ids: {len(cfg.node_ids)} nodes for the {array.n} sensors of "
                f"layout {array.name}"
            )
        try:
            source = SourceConfig(
                node_ids=tuple(cfg.node_ids),
                sync_rate_hz=cfg.sync_rate_hz,
                sync_producer=False,
                deadline_s=cfg.deadline_s or None,
                heartbeat_ms=cfg.heartbeat_ms or None,
            )
        except ValueError as error:
            raise ReplayError(f"source: {error}") from None
        fallback = tuple(float(k) for k in array.scale_factors) if config_given else None
        return cls(array, source, config.fdir, fallback)


# -- scale factors from the SDO traffic -----------------------------------------------------------


class ScaleFactorTraffic:
    """The scale factors (object 0x2100) that went over SDO, per channel, with their times.

    Seen: expedited upload responses of the node, and expedited download requests to it that
    the node confirmed (an abort drops the request).

    Parameters
    ----------
    node_ids : sequence of int
        Node ID of each channel.
    """

    def __init__(self, node_ids: Sequence[int]) -> None:
        self.node_ids = tuple(node_ids)
        self.seen: list[list[tuple[float, float, str]]] = [[] for _ in self.node_ids]
        self._server = {P.SDO_TX_BASE + n: k for k, n in enumerate(self.node_ids)}
        self._client = {P.SDO_RX_BASE + n: k for k, n in enumerate(self.node_ids)}
        self._pending: dict[int, float] = {}

    def is_sdo(self, can_id: int) -> bool:
        """True for an SDO frame of one of the nodes."""
        return can_id in self._server or can_id in self._client

    def observe(self, can_id: int, data: bytes, t: float) -> None:
        """One SDO frame of the log."""
        if len(data) != 8 or (data[1] | data[2] << 8) != P.IDX_SCALE_FACTOR or data[3] != 0:
            return
        command = data[0]
        channel = self._client.get(can_id)
        if channel is not None:
            if command & 0xE0 == _SDO_DOWNLOAD_REQUEST and self._four_bytes(command):
                self._pending[channel] = _REAL32.unpack_from(data, 4)[0]
            return
        channel = self._server[can_id]
        if command & 0xE0 == _SDO_UPLOAD_RESPONSE and self._four_bytes(command):
            self._note(channel, t, _REAL32.unpack_from(data, 4)[0], "upload")
        elif command == _SDO_DOWNLOAD_RESPONSE and channel in self._pending:
            self._note(channel, t, self._pending.pop(channel), "download")
        elif command == _SDO_ABORT:
            self._pending.pop(channel, None)

    @staticmethod
    def _four_bytes(command: int) -> bool:
        if not command & _SDO_EXPEDITED:
            return False
        return not command & _SDO_SIZE_GIVEN or 4 - (command >> 2 & 0x3) == 4

    def _note(self, channel: int, t: float, value: float, how: str) -> None:
        if math.isfinite(value) and value > 0.0:
            self.seen[channel].append((t, value, how))

    def initial(self, first_sync_t: float) -> list[float | None]:
        """Per channel: the last value before ``first_sync_t``, else the first after, else None."""
        out: list[float | None] = []
        for transfers in self.seen:
            before = [value for t, value, _ in transfers if t <= first_sync_t]
            if before:
                out.append(before[-1])
            else:
                out.append(transfers[0][1] if transfers else None)
        return out


# -- the live run's Health frames -----------------------------------------------------------------


class LiveHealth:
    """The gateway's Health frames in the log: each sample's sensor statuses and module mode."""

    def __init__(self, n: int) -> None:
        self.codec = Codec()
        self.frame_id = self.codec.frame_id(HEALTH)
        self.checker = E2EChecker(self.codec)
        self.n = n
        status_names = {code: name for name, code in self.codec.status_codes.items()}
        mode_names = {code: name for name, code in self.codec.mode_codes.items()}
        # codes of the DBC -> the pipeline's, by name (NOT_FITTED is not a pipeline status)
        self._status = {
            code: STATUS_NAMES.index(name)
            for code, name in status_names.items()
            if name in STATUS_NAMES
        }
        self._mode = {
            code: MODE_NAMES.index(name) for code, name in mode_names.items() if name in MODE_NAMES
        }
        self.status: list[tuple[int, ...]] = []
        self.mode: list[int] = []
        self.times: list[float] = []
        self.frames = 0
        self.unusable = 0
        self.lost = 0

    def observe(self, data: bytes, t: float) -> None:
        """One Health frame of the log."""
        self.frames += 1
        check = self.checker.check(self.frame_id, data)
        if check is None or not check.usable:
            self.unusable += 1
            return
        self.lost += check.lost
        values = self.codec.decode(self.frame_id, data, names=False, strict=False)
        status = tuple(self._status.get(int(values[f"Status{k}"]), -1) for k in range(self.n))
        mode = self._mode.get(int(values["Mode"]), -1)
        if mode < 0 or min(status) < 0:  # a code the pipeline has no name for: not ours
            self.unusable += 1
            return
        self.status.append(status)
        self.mode.append(mode)
        self.times.append(t)


@dataclass
class LiveComparison:
    """The live run's status and mode changes against the replay's, sample by sample."""

    health_frames: int
    unusable: int
    lost: int
    compared_samples: int
    live: list[dict[str, Any]]
    replay: list[dict[str, Any]]

    @property
    def equal(self) -> bool:
        """True when both runs changed the same sensors to the same states in the same cycle."""
        return self.live == self.replay and self.lost == 0 and self.unusable == 0

    def first_difference(self) -> dict[str, Any] | None:
        """The first change that only one run has (or that differs), None when equal."""
        for mine, theirs in zip(self.replay, self.live, strict=False):
            if mine != theirs:
                return {"replay": mine, "live": theirs}
        if len(self.replay) != len(self.live):
            k = min(len(self.replay), len(self.live))
            rest = self.replay[k:] or self.live[k:]
            side = "replay" if self.replay[k:] else "live"
            return {side: rest[0], "replay_only" if side == "replay" else "live_only": True}
        return None

    def as_dict(self) -> dict[str, Any]:
        """For the JSON summary."""
        return {
            "health_frames": self.health_frames,
            "unusable_frames": self.unusable,
            "lost_frames": self.lost,
            "compared_samples": self.compared_samples,
            "equal": self.equal,
            "first_difference": self.first_difference(),
            "live_transitions": self.live,
            "replay_transitions": self.replay,
        }


def status_transitions(
    status: npt.NDArray[np.integer[Any]],
    mode: npt.NDArray[np.integer[Any]],
    labels: Sequence[str],
    t: FloatArray,
) -> list[dict[str, Any]]:
    """Every change of a sensor's status or of the module's mode, in order.

    Parameters
    ----------
    status : ndarray, shape (N, n)
        Status codes into `fdir.estimate.STATUS_NAMES` per sample.
    mode : ndarray, shape (N,)
        Mode codes into `fdir.estimate.MODE_NAMES`.
    labels : sequence of str
        Sensor labels.
    t : ndarray, shape (N,)
        Sample times (seconds from the first SYNC).

    Returns
    -------
    list of dict
        ``{"cycle", "t", "sensor", "from", "to"}``; ``sensor`` null for the mode. Before the
        first sample every sensor is taken to be OK and the module NOMINAL.
    """
    count = len(mode)
    out: list[dict[str, Any]] = []
    if not count:
        return out
    before_status = np.vstack([np.zeros((1, status.shape[1]), dtype=status.dtype), status])
    before_mode = np.concatenate([np.zeros(1, dtype=mode.dtype), mode])
    changed_status = before_status[1:] != before_status[:-1]
    changed_mode = before_mode[1:] != before_mode[:-1]
    cycles = np.flatnonzero(changed_status.any(axis=1) | changed_mode)
    for i in cycles.tolist():
        ti = round(float(t[i]), 6)
        if changed_mode[i]:
            out.append(
                {
                    "cycle": i,
                    "t": ti,
                    "sensor": None,
                    "from": MODE_NAMES[int(before_mode[i])],
                    "to": MODE_NAMES[int(mode[i])],
                }
            )
        for j in np.flatnonzero(changed_status[i]).tolist():
            out.append(
                {
                    "cycle": i,
                    "t": ti,
                    "sensor": labels[j],
                    "from": STATUS_NAMES[int(before_status[i, j])],
                    "to": STATUS_NAMES[int(status[i, j])],
                }
            )
    return out


# -- the replay -----------------------------------------------------------------------------------


@dataclass
class ReplayResult:
    """What a replay produced.

    Attributes
    ----------
    setup : ReplaySetup
    log : pathlib.Path
    t : ndarray, shape (N,)
        Sample times, seconds from the first SYNC.
    raw : ndarray, shape (N, n)
    present : ndarray of bool, shape (N, n)
    run : fdir.estimate.RunResult
        The pipeline's output.
    scale_factors : list of float
        The initial scale factors, per sensor.
    scale_sources : list of str
        Where each came from: "sdo", "config" or "default".
    scale_traffic : ScaleFactorTraffic
    assembly : drivers.assembly.AssemblyCounters
    log_counts : gateway.replay_log.LogCounts
    frames : dict of str to int
        Frames by kind: "sync", "tpdo", "sdo", "health", "other".
    live : LiveComparison or None
        When the log holds the gateway's Health frames.
    """

    setup: ReplaySetup
    log: Path
    t: FloatArray
    raw: FloatArray
    present: npt.NDArray[np.bool_]
    run: RunResult
    scale_factors: list[float]
    scale_sources: list[str]
    scale_traffic: ScaleFactorTraffic
    assembly: AssemblyCounters
    log_counts: LogCounts
    frames: dict[str, int] = field(default_factory=dict)
    live: LiveComparison | None = None

    @property
    def labels(self) -> tuple[str, ...]:
        """Sensor labels of the layout."""
        return tuple(self.setup.array.labels)

    @property
    def samples(self) -> int:
        """Samples replayed."""
        return int(self.t.shape[0])

    def cycle_of(self, t: float) -> int:
        """The sample index of an event's time."""
        return int(np.searchsorted(self.t, t - 1e-9))

    def events(self) -> list[dict[str, Any]]:
        """The pipeline's events: ``{"t", "cycle", "sensor", "kind", "fault"}``."""
        return [self._event(e) for e in self.run.events]

    def _event(self, event: Event) -> dict[str, Any]:
        return {
            "t": round(float(event.t), 6) if math.isfinite(event.t) else None,
            "cycle": self.cycle_of(event.t) if math.isfinite(event.t) else None,
            "sensor": self.labels[event.sensor] if event.sensor >= 0 else None,
            "kind": event.kind,
            "fault": event.fault or None,
        }

    def final_status(self) -> dict[str, str]:
        """Each sensor's status after the last sample."""
        if not self.samples:
            return dict.fromkeys(self.labels, "OK")
        last = self.run.status[-1]
        return {
            label: STATUS_NAMES[int(code)] for label, code in zip(self.labels, last, strict=True)
        }

    def final_mode(self) -> str:
        """The module's mode after the last sample."""
        return MODE_NAMES[int(self.run.mode[-1])] if self.samples else MODE_NAMES[0]

    def counters(self) -> dict[str, Any]:
        """The counters of the summary: the assembly's per sensor, the log's, the frames'."""
        a = self.assembly
        # the assembly's own counters, as it defines them: per sensor (tuples), then totals
        assembly = dataclasses.asdict(a)
        per_sensor = {
            name: dict(zip(self.labels, value, strict=True))
            for name, value in assembly.items()
            if isinstance(value, tuple)
        }
        totals = {name: value for name, value in assembly.items() if not isinstance(value, tuple)}
        return {
            **per_sensor,
            **totals,
            "valid": int(np.count_nonzero(self.run.valid)),
            "frames": self.log_counts.frames,
            "ignored_frames": self.log_counts.ignored,
            "bad_frames": self.log_counts.bad,
            "bad_positions": list(self.log_counts.bad_positions),
            "truncated": self.log_counts.truncated,
            "reordered_frames": self.log_counts.reordered,
            "frames_by_kind": dict(self.frames),
        }

    def summary(self) -> dict[str, Any]:
        """The JSON summary (``--json``)."""
        return {
            "log": self.log.name,
            "layout": self.setup.array.name,
            "labels": list(self.labels),
            "samples": self.samples,
            "duration_s": round(float(self.t[-1]), 6) if self.samples else 0.0,
            "rate_hz": self.setup.source.sync_rate_hz,
            "scale_factors": {
                label: {"value": k, "from": how}
                for label, k, how in zip(
                    self.labels, self.scale_factors, self.scale_sources, strict=True
                )
            },
            "counters": self.counters(),
            "events": self.events(),
            "final_status": self.final_status(),
            "final_mode": self.final_mode(),
            "live": self.live.as_dict() if self.live is not None else None,
        }


def replay_log(
    path: Path,
    setup: ReplaySetup,
    *,
    skip_bad: bool = False,
    progress: Callable[[str, float | None, int], None] | None = None,
) -> ReplayResult:
    """Replay one log: assemble its samples, run the pipeline, compare with the live run.

    Parameters
    ----------
    path : pathlib.Path
        The log (``.log``, ``.asc``, ``.blf``, ``.csv``, ``.db``).
    setup : ReplaySetup
        Layout, source and pipeline settings of the gateway that made it.
    skip_bad : bool
        Count bad lines or records and go on (otherwise the first one is an error).
    progress : callable, optional
        ``progress(stage, fraction or None, count)`` now and then ("read", "run").

    Raises
    ------
    ReplayError
        The log cannot be read or holds nothing to replay (empty, another bus, no SYNC); the
        message names the file and, for a bad frame, its position.
    """
    layout = setup.array
    cfg = setup.source
    n = layout.n
    assembler = CycleAssembler(
        cfg.node_ids,
        deadline_s=cfg.deadline,
        offline_after_misses=cfg.offline_after_misses,
        max_open_cycles=cfg.max_open_cycles,
        counter_max=cfg.sync_counter_max,
    )
    traffic = ScaleFactorTraffic(cfg.node_ids)
    health = LiveHealth(n) if n <= 9 else None  # the Health frame holds nine sensors
    counts = LogCounts()
    read_progress: Progress | None = None
    if progress is not None:
        report = progress

        def read_progress(fraction: float | None, frames: int) -> None:
            report("read", fraction, frames)

    times: array[float] = array("d")
    raw: array[float] = array("d")
    present: array[int] = array("b")
    health_id = health.frame_id if health is not None else -1
    sync_id = P.SYNC_COB_ID
    # the per-frame methods straight away (feed's notices are not needed here)
    answer = assembler.answer
    sync = assembler.sync
    channel_of = {P.TPDO1_BASE + node: k for k, node in enumerate(cfg.node_ids)}
    closed: list[ClosedCycle] = []
    frames = {"sync": 0, "tpdo": 0, "sdo": 0, "health": 0, "other": 0}
    first_sync = math.nan
    syncs = tpdos = 0
    try:
        for can_id, data, t in log_frames(path, counts, skip_bad=skip_bad, progress=read_progress):
            channel = channel_of.get(can_id)
            if channel is not None:
                tpdos += 1
                answer(channel, data, t, closed)
            elif can_id == sync_id:
                if not syncs:
                    first_sync = t
                syncs += 1
                sync(data, t, closed)
            elif traffic.is_sdo(can_id):
                frames["sdo"] += 1
                traffic.observe(can_id, data, t)
                continue
            elif can_id == health_id:
                frames["health"] += 1
                assert health is not None
                health.observe(data, t)
                continue
            else:
                frames["other"] += 1
                continue
            if closed:
                for sample, _ in closed:
                    times.append(sample.t)
                    raw.extend(sample.raw)
                    present.extend(sample.present)
                closed.clear()
    except LogError as error:
        raise ReplayError(str(error)) from None
    for sample in assembler.finish():
        times.append(sample.t)
        raw.extend(sample.raw)
        present.extend(sample.present)
    frames["sync"], frames["tpdo"] = syncs, tpdos
    _check_contents(path, counts, syncs, tpdos, cfg.node_ids)

    sample_t = np.frombuffer(times, dtype=np.float64) - first_sync
    raw_array = np.frombuffer(raw, dtype=np.float64).reshape(-1, n)
    present_array = np.frombuffer(present, dtype=np.int8).reshape(-1, n).astype(bool)
    scale, sources = _initial_scale(traffic, first_sync, setup)
    pipeline = build_pipeline(layout, scale, setup.fdir, cfg.sync_rate_hz)
    run = _run(pipeline, sample_t, raw_array, present_array, progress)
    result = ReplayResult(
        setup=setup,
        log=path,
        t=sample_t,
        raw=raw_array,
        present=present_array,
        run=run,
        scale_factors=scale,
        scale_sources=sources,
        scale_traffic=traffic,
        assembly=assembler.counters(),
        log_counts=counts,
        frames=frames,
    )
    if health is not None and health.frames:
        result.live = _compare(health, result)
    return result


def build_pipeline(
    array: SensorArray, scale_factors: Sequence[float], fdir: FdirConfig, rate_hz: float
) -> Pipeline:
    """The pipeline the daemon builds from its ``[fdir]`` table (`gateway.pipeline_setup`)."""
    try:
        return pipeline_from_config(array, scale_factors, fdir, rate_hz)
    except FdirError as error:
        raise ReplayError(f"fdir: {error}") from None


def _check_contents(
    path: Path, counts: LogCounts, syncs: int, tpdos: int, node_ids: Sequence[int]
) -> None:
    """Refuse a log with nothing to replay, saying what it holds."""
    read = counts.frames + counts.ignored + counts.bad
    bad = f" ({counts.bad} bad lines or records skipped)" if counts.bad else ""
    if not counts.frames:
        raise ReplayError(f"LOG {path.name}: no CAN data frames in it ({read} read){bad}")
    nodes = f"{node_ids[0]}..{node_ids[-1]}" if len(node_ids) > 1 else str(node_ids[0])
    if not tpdos:
        raise ReplayError(
            f"LOG {path.name}: none of its {counts.frames} frames is a TPDO1 of nodes {nodes} "
            f"(IDs 0x{P.TPDO1_BASE + node_ids[0]:03X}..): a log of another bus?{bad}"
        )
    if not syncs:
        raise ReplayError(
            f"LOG {path.name}: no SYNC (0x{P.SYNC_COB_ID:03X}) in its {counts.frames} frames "
            f"({tpdos} TPDO1 answers): the cycles cannot be rebuilt{bad}"
        )


def _initial_scale(
    traffic: ScaleFactorTraffic, first_sync: float, setup: ReplaySetup
) -> tuple[list[float], list[str]]:
    scale: list[float] = []
    sources: list[str] = []
    for j, value in enumerate(traffic.initial(first_sync)):
        if value is not None:
            scale.append(float(value))
            sources.append("sdo")
        elif setup.fallback_scale is not None:
            scale.append(float(setup.fallback_scale[j]))
            sources.append("config")
        else:
            scale.append(DEFAULT_SCALE_FACTOR)
            sources.append("default")
    return scale, sources


def _run(
    pipeline: Pipeline,
    t: FloatArray,
    raw: FloatArray,
    present: npt.NDArray[np.bool_],
    progress: Callable[[str, float | None, int], None] | None,
) -> RunResult:
    """`Pipeline.run` over all samples, in blocks so that progress can be shown."""
    count = t.shape[0]
    if progress is None or count <= _RUN_BLOCK:
        return pipeline.run(t, raw, present)
    parts: list[RunResult] = []
    for start in range(0, count, _RUN_BLOCK):
        stop = min(start + _RUN_BLOCK, count)
        parts.append(pipeline.run(t[start:stop], raw[start:stop], present[start:stop]))
        progress("run", stop / count, stop)
    return _joined(parts, pipeline.n)


def _joined(parts: list[RunResult], n: int) -> RunResult:
    total = sum(len(p) for p in parts)
    out = RunResult(total, n)
    start = 0
    for part in parts:
        stop = start + len(part)
        for name, column in vars(part).items():
            if isinstance(column, np.ndarray):
                getattr(out, name)[start:stop] = column
        out.events.extend(part.events)
        start = stop
    return out


def _compare(health: LiveHealth, result: ReplayResult) -> LiveComparison:
    m = min(len(health.status), result.samples)
    labels = result.labels
    live_status = np.array(health.status[:m], dtype=np.int8).reshape(m, len(labels))
    live_mode = np.array(health.mode[:m], dtype=np.int8)
    live = status_transitions(live_status, live_mode, labels, result.t[:m])
    mine = status_transitions(result.run.status[:m], result.run.mode[:m], labels, result.t[:m])
    return LiveComparison(
        health_frames=health.frames,
        unusable=health.unusable,
        lost=health.lost,
        compared_samples=m,
        live=live,
        replay=mine,
    )
