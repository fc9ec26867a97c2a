"""The operator's commands: ``status``, ``recalibrate``, ``scale``, ``exclude``, ``include`` and
``reset-faults``, each one request to the running daemon over its control socket.

Exit codes: 0 done; 1 refused, or failed inside the daemon (one line on stderr says why);
2 usage or configuration error; 3 daemon unreachable. The protocol is in docs/control.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, TextIO

from gateway.cli import EXIT_USAGE, UsageError
from gateway.client import DEFAULT_SOCKET, ControlClient, ControlFailed, DaemonUnreachable
from gateway.control import MAX_WATCH_EVERY, ControlRefused, ControlUsage

EXIT_OK = 0
EXIT_REFUSED = 1
EXIT_UNREACHABLE = 3

#: Environment variable naming the control socket when ``--socket`` is not given.
ENV_SOCKET = "ACCELGW_SOCKET"

#: Seconds to wait for a reply; a recalibration also waits for its window.
REPLY_TIMEOUT_S = 10.0
#: Reply wait of a recalibration whose window is the daemon's default, unknown here.
RECALIBRATE_TIMEOUT_S = 120.0
#: Longest window the CLI waits for (a day); the daemon applies its own, tighter limits.
MAX_WINDOW_S = 86400.0

#: Column headings of the sensor tables, by reply key; other keys head their own column.
_HEADINGS = {"label": "sensor", "scale_factor": "K", "evidence": "statistic"}
_STATUS_COLUMNS = ("label", "status", "fault", "scale_factor", "evidence")
_STATUS_HEAD = ("mode", "valid", "monitored", "samples", "t")
_WATCH_HEAD = ("t", "mode", "valid", "samples")

Show = Callable[[Mapping[str, Any], TextIO], None]


def socket_path(args: argparse.Namespace) -> str:
    """The control socket to talk to: ``--socket``, else $ACCELGW_SOCKET, else the default."""
    given: str | None = getattr(args, "socket", None)
    if given:
        return given
    return os.environ.get(ENV_SOCKET) or DEFAULT_SOCKET


# -- the parsers ---------------------------------------------------------------------------------


#: Reports a ``status --watch`` asks for by default: one in 20 samples (10 a second at 200 Hz),
#: few enough for a terminal over ssh on a busy machine; the daemon drops a client that falls
#: behind.
DEFAULT_WATCH_EVERY = 20


def register(sub: Any) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--socket",
        metavar="PATH",
        default=None,
        help=f"the daemon's control socket (default: ${ENV_SOCKET}, else {DEFAULT_SOCKET})",
    )
    common.add_argument("--json", action="store_true", help="print the daemon's reply as JSON")

    status = sub.add_parser(
        "status",
        parents=[common],
        help="the running daemon's mode and sensors",
        description="Mode, validity and one line per sensor (status, fault, K, statistic).",
    )
    status.add_argument(
        "--watch", action="store_true", help="one line per report until interrupted"
    )
    status.add_argument(
        "--every",
        type=int,
        metavar="N",
        help="with --watch: every N-th report (default 20: 10 a second at 200 Hz)",
    )
    status.set_defaults(func=_status, label="status")

    recalibrate = sub.add_parser(
        "recalibrate",
        parents=[common],
        help="estimate a sensor's scale factor now (eq. 6 window); write it with --apply",
        description="Open an eq. 6 window on SENSOR and print K, its uncertainty and the "
        "refusal reason, if any, before anything is written.",
    )
    recalibrate.add_argument("sensor", metavar="SENSOR", help="label (S1) or index (3)")
    recalibrate.add_argument(
        "--window", type=float, metavar="S", help="window length in seconds (daemon's default)"
    )
    recalibrate.add_argument(
        "--apply", action="store_true", help="write the scale factor once accepted"
    )
    recalibrate.set_defaults(func=_recalibrate, label="recalibrate")

    scale = sub.add_parser(
        "scale", help="read or set scale factors", description="Read or set scale factors."
    )
    actions = scale.add_subparsers(dest="action", metavar="ACTION", parser_class=type(scale))
    actions.required = True
    get = actions.add_parser(
        "get", parents=[common], help="every sensor's K, or one sensor's", description=None
    )
    get.add_argument("sensor", metavar="SENSOR", nargs="?", help="label or index (all)")
    get.set_defaults(func=_scale_get, label="scale get")
    put = actions.add_parser(
        "set",
        parents=[common],
        help="write a sensor's K (limits enforced unless --force)",
        description="Write VALUE as SENSOR's scale factor; the daemon enforces its limits "
        "unless --force, and journals the write.",
    )
    put.add_argument("sensor", metavar="SENSOR", help="label or index")
    put.add_argument("value", type=float, metavar="VALUE", help="the new scale factor")
    put.add_argument("--force", action="store_true", help="write beyond the plausibility limit")
    put.add_argument("--reason", metavar="TEXT", help="why, for the journal")
    put.set_defaults(func=_scale_set, label="scale set")

    for name, help_text in (
        ("exclude", "take a sensor out of the solution"),
        ("include", "give an excluded sensor back to the solution"),
    ):
        parser = sub.add_parser(name, parents=[common], help=help_text, description=help_text)
        parser.add_argument("sensor", metavar="SENSOR", help="label or index")
        parser.set_defaults(func=_sensor_command, label=name)

    reset = sub.add_parser(
        "reset-faults",
        parents=[common],
        help="clear the fault verdicts of one sensor or all",
        description="Clear the fault verdicts of SENSOR, or of every sensor.",
    )
    reset.add_argument("sensor", metavar="SENSOR", nargs="?", help="label or index (all)")
    reset.set_defaults(func=_reset_faults, label="reset-faults")


# -- the commands --------------------------------------------------------------------------------


def _status(args: argparse.Namespace) -> int:
    if not args.watch:
        if args.every is not None:
            raise UsageError(f"--every: {args.every} given without --watch")
        return _call(args, "status", {}, _show_status)
    every = DEFAULT_WATCH_EVERY if args.every is None else args.every
    if not 1 <= every <= MAX_WATCH_EVERY:
        raise UsageError(f"--every: {every} is not allowed (an integer in [1, {MAX_WATCH_EVERY}])")
    return _watch(args, every)


def _recalibrate(args: argparse.Namespace) -> int:
    window: float | None = args.window
    if window is not None and not 0 < window <= MAX_WINDOW_S:
        raise UsageError(
            f"--window: {window:g} s is not allowed (seconds in (0, {MAX_WINDOW_S:g}])"
        )
    timeout = RECALIBRATE_TIMEOUT_S if window is None else window + REPLY_TIMEOUT_S
    request = {"sensor": args.sensor, "window_s": window, "apply": args.apply}
    return _call(args, "recalibrate", request, _show_block, timeout=timeout)


def _scale_get(args: argparse.Namespace) -> int:
    return _call(args, "scale-get", {"sensor": args.sensor}, _show_scales)


def _scale_set(args: argparse.Namespace) -> int:
    value: float = args.value
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"VALUE: {value:g} is not allowed (a scale factor, finite and > 0)")
    request = {"sensor": args.sensor, "value": value, "force": args.force, "reason": args.reason}
    return _call(args, "scale-set", request, _show_block)


def _sensor_command(args: argparse.Namespace) -> int:
    return _call(args, args.command, {"sensor": args.sensor}, _show_block)


def _reset_faults(args: argparse.Namespace) -> int:
    return _call(args, "reset-faults", {"sensor": args.sensor}, _show_block)


def _call(
    args: argparse.Namespace,
    cmd: str,
    fields: Mapping[str, Any],
    show: Show,
    *,
    timeout: float = REPLY_TIMEOUT_S,
) -> int:
    """Send one request, print its reply (human or ``--json``), return the exit code."""
    client = ControlClient(socket_path(args), timeout=timeout)
    try:
        reply = client.request(cmd, **fields)
    except Exception as error:
        code = _failure(args.label, error)
        if code is None:
            raise
        return code
    reply.pop("ok", None)
    if args.json:
        print(json.dumps(reply))
    else:
        show(reply, sys.stdout)
    if cmd == "recalibrate" and fields.get("apply") and reply.get("applied") is False:
        reason = reply.get("reason") or "the daemon did not write it"
        print(f"accelgw {args.label}: not applied: {reason}", file=sys.stderr)
        return EXIT_REFUSED
    return EXIT_OK


def _watch(args: argparse.Namespace, every: int) -> int:
    client = ControlClient(socket_path(args), timeout=REPLY_TIMEOUT_S)
    try:
        for report in client.watch(every):
            report.pop("ok", None)
            print(json.dumps(report) if args.json else _status_line(report), flush=True)
    except Exception as error:
        code = _failure(args.label, error)
        if code is None:
            raise
        return code
    print(
        f"accelgw {args.label}: the daemon closed the stream (it stopped, or this client "
        "read too slowly)",
        file=sys.stderr,
    )
    return EXIT_UNREACHABLE


def _failure(label: str, error: Exception) -> int | None:
    """Print the one line of a failed request and give its exit code (None: not ours)."""
    if isinstance(error, DaemonUnreachable):
        kind, code = "daemon unreachable", EXIT_UNREACHABLE
    elif isinstance(error, ControlRefused):
        kind, code = "refused", EXIT_REFUSED
    elif isinstance(error, ControlUsage):
        kind, code = "error", EXIT_USAGE
    elif isinstance(error, ControlFailed):
        kind, code = "daemon error", EXIT_REFUSED
    else:
        return None
    print(f"accelgw {label}: {kind}: {error}", file=sys.stderr)
    return code


# -- human output --------------------------------------------------------------------------------


def _fmt(value: Any, key: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if key in ("scale_factor", "value", "old", "new", "factory"):
            return f"{value:.6f}"
        return f"{value:.6g}"
    if isinstance(value, Mapping):
        return " ".join(f"{k}={_fmt_item(v, k)}" for k, v in value.items()) or "-"
    if isinstance(value, list | tuple):
        return ", ".join(_fmt(item) for item in value) or "-"
    return str(value)


def _fmt_item(value: Any, key: str) -> str:
    """A value inside ``key=value`` pairs: a per-node list as ``0/0/1/...`` (no spaces)."""
    if isinstance(value, list | tuple) and all(isinstance(v, int) for v in value):
        return "/".join(str(v) for v in value) or "-"
    return _fmt(value, key)


def _table(rows: Sequence[Any], preferred: Iterable[str], out: TextIO) -> None:
    """Rows of dicts as aligned columns: ``preferred`` keys first, then any others they have."""
    records = [row if isinstance(row, Mapping) else {"value": row} for row in rows]
    columns = list(preferred)
    for record in records:
        columns += [key for key in record if key not in columns]
    cells = [[_HEADINGS.get(c, c) for c in columns]]
    cells += [[_fmt(record.get(c), c) for c in columns] for record in records]
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    for row in cells:
        print(
            "  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)).rstrip(),
            file=out,
        )


def _show_block(reply: Mapping[str, Any], out: TextIO, first: Sequence[str] = ()) -> None:
    """``key: value`` lines (``first`` keys first), a table for a list of sensors."""
    keys = [k for k in first if k in reply] + [k for k in reply if k not in first]
    scalars = [k for k in keys if k != "sensors"]
    width = max((len(k) for k in scalars), default=0)
    for key in scalars:
        print(f"{key.ljust(width)}  {_fmt(reply[key], key)}", file=out)
    sensors = reply.get("sensors")
    if isinstance(sensors, list):
        _table(sensors, (), out)
    if not reply:
        print("done", file=out)


def _show_status(reply: Mapping[str, Any], out: TextIO) -> None:
    sensors = reply.get("sensors")
    _show_block({k: v for k, v in reply.items() if k != "sensors"}, out, _STATUS_HEAD)
    if isinstance(sensors, list):
        _table(sensors, _STATUS_COLUMNS, out)


def _show_scales(reply: Mapping[str, Any], out: TextIO) -> None:
    sensors = reply.get("sensors")
    rest = {k: v for k, v in reply.items() if k != "sensors"}
    if rest:
        _show_block(rest, out, ("sensor", "scale_factor"))
    if isinstance(sensors, list):
        _table(sensors, ("label", "scale_factor"), out)


def _status_line(report: Mapping[str, Any]) -> str:
    """One report of a watch as one line: time, mode, validity, then label=status per sensor."""
    parts = [f"{key}={_fmt(report[key], key)}" for key in _WATCH_HEAD if key in report]
    sensors = report.get("sensors")
    if isinstance(sensors, list):
        for index, sensor in enumerate(sensors):
            if isinstance(sensor, Mapping):
                name = sensor.get("label", index)
                parts.append(f"{name}={_fmt(sensor.get('status'))}")
    parts += [
        f"{key}={_fmt(value, key)}"
        for key, value in report.items()
        if key not in _WATCH_HEAD and key not in ("sensors", "counters")
    ]
    return " ".join(parts)
