"""``accelgw replay LOG``: a recorded bus log through the live cycle assembly and the pipeline.

The logic is `gateway.replay` (and `gateway.replay_log` for the formats); this module parses
the options, checks them before the log is read, shows progress on stderr when it is a
terminal, and writes the summary (stdout), ``--json`` and ``--report``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from gateway.cli import UsageError
from gateway.terminal import printable

HELP = "replay a recorded bus log (.log candump -L, .asc, .blf, .csv, .db) through the pipeline"
DESCRIPTION = (
    "Rebuild the samples of LOG from its SYNC and TPDO1 frames with the live source's cycle "
    "assembly, take the initial scale factors from its SDO traffic, run the FDIR pipeline over "
    "them in one batch, and say what happened. When LOG holds the gateway's own Health "
    "frames, the live run's status changes are compared with the replay's. A bad line or "
    "record is an error naming its position (exit code 2) unless --skip-bad."
)
#: Seconds between two progress redraws.
PROGRESS_EVERY_S = 0.2


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser("replay", help=HELP, description=DESCRIPTION)
    parser.add_argument("log", metavar="LOG", help="the log: .log, .asc, .blf, .csv or .db")
    parser.add_argument(
        "--layout",
        metavar="NAME|FILE",
        default=None,
        help="preset layout or JSON layout file (default: the configuration's, else seed-9)",
    )
    parser.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="the gateway's configuration (node IDs, SYNC rate, deadline, [fdir]); "
        "default: the built-in defaults",
    )
    parser.add_argument(
        "--report", metavar="DIR", default=None, help="write index.html and PNG plots to DIR"
    )
    parser.add_argument("--json", metavar="FILE", default=None, help="write the summary as JSON")
    parser.add_argument(
        "--skip-bad",
        action="store_true",
        help="skip and count bad lines or records instead of stopping at the first",
    )
    parser.set_defaults(func=run)


def _check_output_options(args: argparse.Namespace) -> None:
    """Refuse outputs that cannot be written, before the (possibly long) replay."""
    if args.json is not None:
        parent = Path(args.json).parent
        if not parent.is_dir():
            raise UsageError(f"--json: {args.json!r} is in {str(parent)!r}, not a directory")
    if args.report is not None:
        if importlib.util.find_spec("matplotlib") is None:
            raise UsageError("--report: matplotlib is not installed (pip install 'accelgw[plots]')")
        report = Path(args.report)
        if report.exists() and not report.is_dir():
            raise UsageError(f"--report: {args.report!r} exists and is not a directory")
        if not report.parent.is_dir():
            raise UsageError(
                f"--report: {args.report!r} is in {str(report.parent)!r}, not a directory"
            )


class _TerminalProgress:
    """One line on a terminal, redrawn in place: the stage and how far it is."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self._next = 0.0
        self._shown = False

    def __call__(self, stage: str, fraction: float | None, count: int) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + PROGRESS_EVERY_S
        done = f"{fraction:4.0%}" if fraction is not None else f"{count} frames"
        what = "reading the log" if stage == "read" else "running the pipeline"
        self.stream.write(f"\raccelgw replay: {what} {done}".ljust(60))
        self.stream.flush()
        self._shown = True

    def clear(self) -> None:
        if self._shown:
            self.stream.write("\r" + " " * 60 + "\r")
            self.stream.flush()


def run(args: argparse.Namespace) -> int:
    from gateway.config import ConfigError, GatewayConfig, load_config
    from gateway.layout_file import load_layout as load_layout_spec
    from gateway.replay import ReplayError, ReplaySetup, replay_log
    from gateway.service import ServiceError, load_layout

    _check_output_options(args)
    if args.config is not None:
        try:
            config = load_config(args.config)
        except (ConfigError, OSError) as error:
            raise UsageError(f"--config: {args.config!r}: {error}") from None
    else:
        config = GatewayConfig()
    if args.layout is not None:
        array = load_layout_spec(args.layout)
    else:
        try:
            array = load_layout(config)
        except ServiceError as error:
            raise UsageError(str(error)) from None
    try:
        setup = ReplaySetup.from_config(config, array, config_given=args.config is not None)
    except ReplayError as error:
        raise UsageError(str(error)) from None
    progress = _TerminalProgress(sys.stderr) if sys.stderr.isatty() else None
    started = time.perf_counter()
    try:
        result = replay_log(Path(args.log), setup, skip_bad=args.skip_bad, progress=progress)
    except ReplayError as error:
        raise UsageError(str(error)) from None
    finally:
        if progress is not None:
            progress.clear()
    seconds = time.perf_counter() - started
    defaulted = [
        label
        for label, how in zip(result.labels, result.scale_sources, strict=True)
        if how == "default"
    ]
    if defaulted:
        print(
            f"accelgw replay: no scale factor of {', '.join(map(printable, defaulted))} in the "
            "log's SDO traffic and no --config: the EDS default 1.0",
            file=sys.stderr,
        )
    summary = result.summary()
    _print_summary(summary, args.log, seconds)
    if args.json is not None:
        try:
            with open(args.json, "w", encoding="utf-8") as handle:
                json.dump(summary, handle, indent=1, allow_nan=False)
                handle.write("\n")
        except OSError as error:
            raise UsageError(f"--json: cannot write {args.json!r}: {error.strerror}") from None
    if args.report is not None:
        from gateway.replay_report import write_report

        try:
            index = write_report(result, Path(args.report))
        except OSError as error:
            raise UsageError(f"--report: cannot write {args.report!r}: {error.strerror}") from None
        print(f"report: {index}")
    return 0


def _print_summary(summary: dict[str, Any], log: str, seconds: float) -> None:
    counters = summary["counters"]
    duration = summary["duration_s"]
    speed = f", {duration / seconds:.3g}x real time" if seconds > 0 and duration > 0 else ""
    print(
        f"replay {printable(log)}: {summary['samples']} samples ({duration:.1f} s, "
        f"{counters['complete']} complete, {counters['valid']} valid) from "
        f"{counters['frames']} frames in {seconds:.1f} s{speed}; layout {summary['layout']}"
    )
    if counters["bad_frames"]:
        shown = "; ".join(counters["bad_positions"][:3])
        print(f"skipped {counters['bad_frames']} bad lines or records ({shown})")
    missing = sum(counters["missing"].values())
    late = sum(counters["late"].values())
    if missing or late:
        print(f"answers missing {missing}, late {late}")
    for event in summary["events"]:
        who = event["sensor"] if event["sensor"] is not None else "module"
        fault = f" ({event['fault']})" if event["fault"] else ""
        t = event["t"] if event["t"] is not None else math.nan
        print(f"  {t:9.3f} s  cycle {event['cycle']:>7}  {event['kind']:<12} {who}{fault}")
    final = " ".join(f"{label}={status}" for label, status in summary["final_status"].items())
    print(f"final mode {summary['final_mode']}: {final}")
    live = summary["live"]
    if live is not None:
        if live["equal"]:
            print(
                f"live run (its {live['health_frames']} Health frames): the same "
                f"{len(live['live_transitions'])} status changes in the same cycles"
            )
        else:
            print(
                f"live run (its {live['health_frames']} Health frames, {live['lost_frames']} "
                f"lost): DIFFERS, first at {json.dumps(live['first_difference'])}"
            )
