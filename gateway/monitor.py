"""What ``accelgw monitor`` shows, drawn as text: pure functions and a model of the bus, no I/O.

The monitor has two sources, one picture. A running daemon's ``watch`` stream gives reports of
the form of a ``status`` reply (docs/control.md). The bus gives the gateway's own frames, which
`BusModel` decodes (`dbc.Codec`), checks (`dbc.e2e.E2EChecker`) and folds into a report of the
same form, with an ``e2e`` entry added. `render` draws one report as the lines of a screen of
any size; `plain_line` writes it as one line for a pipe or a file.

```python
lines = render(report, width=80, height=24, title="daemon /run/accelgw/control.sock")
print("\\n".join(lines))
```

Everything drawn is ASCII, so the screen reads the same in any terminal and locale over ssh;
names that came from outside (sensor labels, layout names) pass through
`gateway.terminal.printable` so that they cannot move the cursor.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

from dbc import DIAGNOSIS, FORCE_AXES, HEALTH, SCALE_EVENT, SCALE_OLD, Codec
from dbc.e2e import E2EChecker
from dbc.errors import DecodeError
from gateway.terminal import printable

__all__ = [
    "ADOPTED_REASONS",
    "BAR_FULL_SCALE",
    "MAX_EVENTS",
    "BusModel",
    "evidence_bar",
    "plain_line",
    "render",
]

#: Evidence at the right end of a bar; the threshold (evidence 1.0) sits at two thirds of it,
#: so that a sensor near its threshold is seen coming before it gets there.
BAR_FULL_SCALE = 1.5
#: Events kept and shown (the daemon's report holds its last ten).
MAX_EVENTS = 10
#: Scale-factor event reasons after which the gateway uses the frame's ScaleFactor (for
#: WRITE_REFUSED it is what the device holds, which the pipeline went back to).
ADOPTED_REASONS = frozenset({"RECALIBRATED", "MANUAL", "CONTINUOUS", "WRITE_REFUSED"})

_STATUS_WIDTH = len("CALIBRATING")
_LABEL_WIDTH = (len("sensor"), 8)  # narrowest and widest sensor column
_BAR_WIDTH = (10, 52)
_SENSORS_IN_HEALTH = 9  # Status0..Status8 of the Health frame


# -- formatting ----------------------------------------------------------------------------------


def _number(value: Any, digits: int = 4) -> str:
    """A finite number with ``digits`` decimals; ``-`` for null, a NaN or a non-number."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "-"
    if math.isinf(value):
        return "high" if value > 0 else "low"
    if math.isnan(value):
        return "-"
    return f"{value:.{digits}f}"


def _text(value: Any, limit: int = 24) -> str:
    """A name from outside as safe, bounded text (``-`` for null or empty)."""
    if value is None or value == "":
        return "-"
    return printable(str(value))[:limit]


def _yes_no(value: Any) -> str:
    return "yes" if value is True else "no" if value is False else "-"


def evidence_bar(evidence: Any, width: int) -> str:
    """A bar of ``width`` characters for one evidence value (1.0 = its threshold).

    ``[####......|.....]``: ``#`` up to the value, ``|`` at the threshold, ``>`` in the last
    place when the value is beyond `BAR_FULL_SCALE`; blank inside when the value is unknown.

    Parameters
    ----------
    evidence : float or None
        The statistic divided by its threshold.
    width : int
        Characters of the whole bar, brackets included (at least 4).
    """
    inner = max(width - 2, 2)
    threshold_at = min(round(inner / BAR_FULL_SCALE), inner - 1)
    if isinstance(evidence, bool) or not isinstance(evidence, int | float) or math.isnan(evidence):
        cells = [" "] * inner
        cells[threshold_at] = "|"
        return "[" + "".join(cells) + "]"
    shown = min(max(float(evidence), 0.0), BAR_FULL_SCALE)
    filled = round(shown / BAR_FULL_SCALE * inner)
    cells = ["#" if i < filled else "." for i in range(inner)]
    cells[threshold_at] = "|"
    if evidence > BAR_FULL_SCALE:
        cells[-1] = ">"
    return "[" + "".join(cells) + "]"


def _ratio(statistic: Any, threshold: Any) -> float | None:
    """The statistic as a multiple of its threshold, when both are known."""
    if not isinstance(statistic, int | float) or not isinstance(threshold, int | float):
        return None
    if not (math.isfinite(statistic) and math.isfinite(threshold)) or threshold <= 0:
        return None
    return float(statistic) / float(threshold)


def _objects(report: Mapping[str, Any], key: str) -> list[Mapping[str, Any]]:
    """The objects of the report's list ``key``; nothing when it is not a list (what answers
    on the socket may not be the daemon)."""
    items = report.get(key)
    if not isinstance(items, list | tuple):
        return []
    return [item for item in items if isinstance(item, Mapping)]


def _three_axes(report: Mapping[str, Any]) -> list[Any]:
    """The report's specific force as three entries x, y, z (null where it says nothing)."""
    force = report.get("specific_force")
    axes = list(force) if isinstance(force, Sequence) and not isinstance(force, str) else []
    return [*axes, None, None, None][:3]


def _event_line(event: Mapping[str, Any]) -> str:
    parts = [
        f"{_number(event.get('t'), 3):>9}",
        f"{_text(event.get('kind'), 14):<14}",
        f"{_text(event.get('sensor'), 8):<6}",
    ]
    if event.get("fault"):
        parts.append(f"fault {_text(event.get('fault'))}")
    old, new = event.get("old"), event.get("new")
    if isinstance(new, int | float) and not isinstance(new, bool):
        parts.append(f"K {_number(old, 6)} -> {_number(new, 6)}")
    if event.get("detail"):
        parts.append(_text(event.get("detail"), 48))
    return " ".join(parts)


def _sensor_line(sensor: Mapping[str, Any], label_width: int, bar_width: int) -> str:
    k = _number(sensor.get("scale_factor"), 6)
    device = sensor.get("device_scale_factor")
    believed = sensor.get("scale_factor")
    # the device holds another K than the pipeline believes: a write is pending or failed
    differs = (
        isinstance(device, int | float)
        and isinstance(believed, int | float)
        and abs(float(device) - float(believed)) > 1e-6
    )
    used = sensor.get("used")
    return (
        f"{_text(sensor.get('label'), label_width):<{label_width}} "
        f"{_text(sensor.get('status'), _STATUS_WIDTH):<{_STATUS_WIDTH}} "
        f"{k:>9}{'!' if differs else ' '} "
        f"{evidence_bar(sensor.get('evidence'), bar_width)} "
        f"{_number(sensor.get('evidence'), 2):>5} "
        f"{'yes' if used is True else 'no' if used is False else '-'}"
    )


def _e2e_line(e2e: Mapping[str, Any]) -> str:
    return (
        f"E2E ok {e2e.get('ok', 0)}  corrupted {e2e.get('corrupted', 0)}  "
        f"repeated {e2e.get('repeated', 0)}  lost {e2e.get('lost', 0)} "
        f"({e2e.get('lost_frames', 0)} frames)  undecodable {e2e.get('undecodable', 0)}"
    )


# -- the screen ----------------------------------------------------------------------------------


def render(
    report: Mapping[str, Any] | None,
    width: int,
    height: int,
    *,
    title: str,
    footer: str = "q quit",
) -> list[str]:
    """One report as the lines of a ``width`` x ``height`` screen.

    The head (title, mode, specific force, statistic) and the sensors come first; the events,
    newest first, fill what is left. A screen too short for every sensor says how many it
    leaves out; a screen too narrow cuts its lines.

    Parameters
    ----------
    report : mapping or None
        A watch report (docs/control.md, "Reply fields"), or a `BusModel` report (which adds
        ``e2e``); None before the first one (the screen says it is waiting).
    width, height : int
        The terminal's columns and rows.
    title : str
        Where the reports come from, after "accelgw monitor".
    footer : str
        The last line (keys, the age of the report).

    Returns
    -------
    list of str
        Exactly ``height`` lines (at least 1), each at most ``width`` characters, none with
        a trailing newline.
    """
    width, height = max(int(width), 1), max(int(height), 1)
    head = [f"accelgw monitor  {printable(title)}"]
    body: list[str] = []
    if report is None:
        body.append("waiting for the first report ...")
        return _fit(head, body, [footer], width, height)
    head[0] = _title_line(head[0], report, width)
    # an estimate nothing checks any more says so beside its validity
    unchecked = "  UNMONITORED" if report.get("monitored") is False else ""
    head.append(
        f"mode {_text(report.get('mode'), 12)}  valid {_yes_no(report.get('valid'))}"
        f"{unchecked}  tolerance {_text(report.get('fault_tolerance'), 4)}  "
        f"layout {_text(report.get('layout'))}  policy {_text(report.get('policy'), 12)}"
    )
    axes = _three_axes(report)
    head.append(
        "force m/s^2  "
        + "  ".join(f"{name} {_number(v):>9}" for name, v in zip("xyz", axes, strict=True))
    )
    statistic, threshold = report.get("statistic"), report.get("threshold")
    stat_text = f"statistic {_number(statistic, 2)} / threshold {_number(threshold, 2)} "
    head.append(
        stat_text
        + evidence_bar(_ratio(statistic, threshold), max(width - len(stat_text), _BAR_WIDTH[0]))
    )
    sensors = _objects(report, "sensors")
    labels = [_text(s.get("label"), _LABEL_WIDTH[1]) for s in sensors]
    label_width = min(max([_LABEL_WIDTH[0], *map(len, labels)]), _LABEL_WIDTH[1])
    # the sensor line without its bar: label, status, K and its mark, value, used
    fixed = label_width + 1 + _STATUS_WIDTH + 1 + 10 + 1 + 1 + 5 + 1 + 4
    bar_width = min(max(width - fixed, _BAR_WIDTH[0]), _BAR_WIDTH[1])
    head.append(
        f"{'sensor':<{label_width}} {'status':<{_STATUS_WIDTH}} {'K':>9}  "
        f"{'evidence (| = threshold)':<{bar_width}} {'':>5} used"
    )
    tail = [footer]
    e2e = report.get("e2e")
    if isinstance(e2e, Mapping):
        tail.insert(0, _e2e_line(e2e))
    room = height - len(head) - len(tail)
    rows = [_sensor_line(s, label_width, bar_width) for s in sensors]
    if len(rows) > room:  # keep a line to say how many are not shown
        keep = max(room - 1, 0)
        rows = [*rows[:keep], f"... {len(rows) - keep} more sensors (a taller terminal shows them)"]
    body += rows
    events = _objects(report, "events")
    room -= len(rows)
    if room >= 2:
        shown = list(reversed(events))[: room - 1]
        body.append(f"events (newest first, {len(shown)} of {len(events)})")
        body += [_event_line(e) for e in shown]
    return _fit(head, body, tail, width, height)


def _title_line(title: str, report: Mapping[str, Any], width: int) -> str:
    """The title with the flight time and sample count on the right when there is room."""
    right = f"t {_number(report.get('t'), 2)} s  samples {_text(report.get('samples'), 12)}"
    room = width - len(right) - 2
    if len(title) > room:  # a narrow screen: the source is cut, the time stays
        title = title[: max(room - 1, 0)] + "~"
    return title + " " * (width - len(title) - len(right)) + right


def _fit(head: list[str], body: list[str], tail: list[str], width: int, height: int) -> list[str]:
    """Head, body and tail cut to ``height`` lines (the tail at the bottom) and ``width``."""
    if height <= len(tail):
        lines = (head + body + tail)[:height]
    else:
        upper = (head + body)[: height - len(tail)]
        lines = upper + [""] * (height - len(tail) - len(upper)) + tail
    return [line[:width].rstrip() for line in lines]


def plain_line(report: Mapping[str, Any]) -> str:
    """One report as one line of ``key=value`` words, for a pipe or a log file.

    The time, mode and validity, the specific force, the statistic against its threshold,
    then ``label=STATUS`` for each sensor and, from the bus, the frames E2E refused.
    """
    parts = [
        f"t={_number(report.get('t'), 3)}",
        f"mode={_text(report.get('mode'))}",
        f"valid={_yes_no(report.get('valid'))}",
        f"samples={_text(report.get('samples'))}",
        "f=" + ",".join(_number(v) for v in _three_axes(report)),
        f"statistic={_number(report.get('statistic'), 2)}/{_number(report.get('threshold'), 2)}",
    ]
    for sensor in _objects(report, "sensors"):
        parts.append(f"{_text(sensor.get('label'))}={_text(sensor.get('status'))}")
    e2e = report.get("e2e")
    if isinstance(e2e, Mapping):
        bad = sum(int(e2e.get(k, 0)) for k in ("corrupted", "repeated", "lost"))
        parts.append(f"e2e_bad={bad}")
    return " ".join(parts)


# -- the bus as a source of reports ---------------------------------------------------------------


class BusModel:
    """The gateway's frames on a bus, folded into a report of the form the daemon sends.

    Feed it every received frame (`feed`); each Health frame completes a sample. What the bus
    does not carry stays null: the layout, the labels (sensors are named by index, ``0`` to
    ``8``), each sensor's evidence except the Diagnosis frame's suspect's, and a scale factor
    until a ScaleFactorEvent gives one.

    Parameters
    ----------
    codec : dbc.Codec, optional
        The database; default the packaged ``accelgw.dbc``.

    Attributes
    ----------
    samples : int
        Health frames decoded (one per sample).
    foreign_frames : int
        Frames that are not the gateway's (the CANopen nodes' traffic, SYNC).
    undecodable : int
        Gateway frames that passed E2E but did not decode (values outside their limits).
    """

    def __init__(self, codec: Codec | None = None) -> None:
        self.codec = codec or Codec()
        self.checker = E2EChecker(self.codec)
        self._names = {self.codec.frame_id(name): name for name in self.codec.names}
        self._extended = {
            self.codec.frame_id(n): self.codec.is_extended(n) for n in self._names.values()
        }
        self.samples = 0
        self.foreign_frames = 0
        self.undecodable = 0
        self._first_time: float | None = None
        self._t: float | None = None
        self._mode: str | None = None
        self._tolerance: int | None = None
        self._monitored: bool | None = None
        self._status: dict[int, str] = {}
        self._used: dict[int, bool] = {}
        self._force: dict[str, float | None] = {}
        self._valid: dict[str, bool] = {}
        self._statistic: float | None = None
        self._threshold: float | None = None
        self._suspect: tuple[int, float | None] | None = None
        self._scale: dict[int, float] = {}
        self._events: deque[dict[str, Any]] = deque(maxlen=MAX_EVENTS)

    def feed(
        self,
        frame_id: int,
        data: bytes | bytearray,
        timestamp: float,
        *,
        is_extended: bool = False,
    ) -> bool:
        """Take one received frame; True when it completed a sample (a Health frame).

        Parameters
        ----------
        frame_id : int
            The CAN identifier.
        data : bytes
            The payload.
        timestamp : float
            When it was received, seconds (the bus's clock); times shown count from the first
            gateway frame.
        is_extended : bool
            A 29-bit identifier: never one of the gateway's 11-bit messages, whatever its
            number.
        """
        if is_extended != self._extended.get(frame_id, False):
            self.foreign_frames += 1
            return False
        check = self.checker.check(frame_id, data)
        if check is None:
            self.foreign_frames += 1
            return False
        if not check.usable:  # corrupted or a stale repeat: counted by the checker, not used
            return False
        if self._first_time is None:
            self._first_time = timestamp
        self._t = timestamp - self._first_time
        try:
            values = self.codec.decode(frame_id, data)
        except DecodeError:
            self.undecodable += 1
            return False
        name = self._names[frame_id]
        if name == HEALTH:
            self._health(values)
            self.samples += 1
            return True
        if name in FORCE_AXES:
            axis = name[-1]
            force = values[f"Force{axis}"]
            self._force[axis] = float(force) if isinstance(force, int | float) else None
            self._valid[axis] = values["Valid"] == "VALID"
        elif name == DIAGNOSIS:
            self._diagnosis(values)
        elif name == SCALE_EVENT:
            self._scale_event(values)
        elif name == SCALE_OLD:
            self._scale_old(values)
        return False

    def _health(self, values: Mapping[str, Any]) -> None:
        in_estimate = int(values["InEstimate"])
        for j in range(_SENSORS_IN_HEALTH):
            status = str(values[f"Status{j}"])
            if status == "NOT_FITTED":
                self._status.pop(j, None)
                continue
            before = self._status.get(j)
            if before is not None and before != status:
                self._event("status", str(j), detail=f"{before} -> {status}")
            self._status[j] = status
            self._used[j] = bool(in_estimate >> j & 1)
        mode = str(values["Mode"])
        if self._mode is not None and mode != self._mode:
            self._event("mode", None, detail=mode)
        self._mode = mode
        self._tolerance = int(values["FaultTolerance"])
        self._monitored = values.get("FlagUnmonitored", 0) == 0

    def _diagnosis(self, values: Mapping[str, Any]) -> None:
        statistic, threshold = values["Statistic"], values["Threshold"]
        self._statistic = float(statistic) if math.isfinite(float(statistic)) else None
        self._threshold = float(threshold) if isinstance(threshold, int | float) else None
        suspect, evidence = values["Suspect"], values["SuspectEvidence"]
        if not isinstance(suspect, int):  # NONE: no evidence against any sensor
            self._suspect = None
            return
        # ABOVE_MAX: beyond what the frame can say, drawn past the end of the bar
        shown = float(evidence) if isinstance(evidence, int | float) else math.inf
        self._suspect = (suspect, shown)

    def _scale_event(self, values: Mapping[str, Any]) -> None:
        sensor, reason = int(values["Sensor"]), str(values["Reason"])
        k = float(values["ScaleFactor"])
        uncertainty = values["Uncertainty"]
        if reason in ADOPTED_REASONS:
            self._scale[sensor] = k
        detail = (
            f"+-{uncertainty:g} ppm"
            if isinstance(uncertainty, int | float)
            else f"uncertainty {str(uncertainty).lower().replace('_', ' ')}"
        )
        self._event(reason.lower(), str(sensor), new=k, detail=detail)

    def _scale_old(self, values: Mapping[str, Any]) -> None:
        """The old K completes the ScaleFactorEvent sent just before for the same sensor."""
        if self._events and self._events[-1].get("sensor") == str(int(values["Sensor"])):
            self._events[-1]["old"] = float(values["OldScaleFactor"])

    def _event(
        self,
        kind: str,
        sensor: str | None,
        *,
        new: float | None = None,
        detail: str | None = None,
    ) -> None:
        self._events.append(
            {
                "t": self._t,
                "kind": kind,
                "sensor": sensor,
                "fault": None,
                "old": None,
                "new": new,
                "detail": detail,
            }
        )

    def e2e(self) -> dict[str, int]:
        """The E2E verdicts over all the gateway's messages, and the undecodable frames."""
        totals = dict.fromkeys(("ok", "corrupted", "repeated", "lost", "lost_frames"), 0)
        for counts in self.checker.summary().values():
            for key in totals:
                totals[key] += counts[key]
        totals["undecodable"] = self.undecodable
        return totals

    def report(self) -> dict[str, Any] | None:
        """The state now as a report (docs/control.md's fields that the bus carries, plus
        ``e2e``); None before the first Health frame."""
        if self.samples == 0:
            return None
        suspect = self._suspect
        sensors = [
            {
                "label": str(j),
                "index": j,
                "status": status,
                "fault": None,
                "scale_factor": self._scale.get(j),
                "device_scale_factor": None,
                "evidence": suspect[1] if suspect is not None and suspect[0] == j else None,
                "used": self._used.get(j),
            }
            for j, status in sorted(self._status.items())
        ]
        axes = [self._force.get(axis) for axis in "XYZ"]
        return {
            "t": self._t,
            "mode": self._mode,
            "valid": len(self._valid) == 3 and all(self._valid.values()),
            "monitored": self._monitored,
            "specific_force": axes,
            "statistic": self._statistic,
            "threshold": self._threshold,
            "fault_tolerance": self._tolerance,
            "layout": None,
            "samples": self.samples,
            "sensors": sensors,
            "policy": None,
            "events": list(self._events),
            "e2e": self.e2e(),
        }
