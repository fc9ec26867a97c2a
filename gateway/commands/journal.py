"""``accelgw journal PATH [--tail N] [--json]``: print the write-back journal.

One line per record (seq, time, kind, then what the record says), or with ``--json`` one JSON
object ``{"path", "total", "records", "torn_lines", "errors"}``. Torn lines left by a crash
are counted; damaged lines are listed on stderr and make the exit code 1. A journal that
cannot be read is a usage error (exit 2).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from gateway.cli import UsageError
from gateway.journal import JournalError, read_journal

__all__ = ["format_record", "journal_path_from_args", "register", "run"]

#: Exit code when the journal has damaged lines (its records are still printed).
EXIT_DAMAGED = 1


def _tail_count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"N: value {text!r} is not an integer >= 1") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"N: value {value} must be >= 1")
    return value


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "journal",
        help="print the journal of device writes (intents, results, reconciliations)",
        description=(
            "Print the write-back journal: every scale-factor write's intent and result, the "
            "start-up reconciliations, operator exclusions and refused requests."
        ),
    )
    parser.add_argument("path", nargs="?", metavar="PATH", help="the journal file")
    parser.add_argument(
        "--tail", type=_tail_count, metavar="N", default=None, help="only the last N records"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def journal_path_from_args(args: argparse.Namespace) -> Path:
    """The journal to read: PATH when given (the one source of the path for now)."""
    path = getattr(args, "path", None)
    if not path:
        raise UsageError("PATH: no journal file given")
    return Path(path)


def _k(value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "?"
    return f"{value:.6f}" if math.isfinite(value) else str(value)


def _caller(caller: Any) -> str:
    if not isinstance(caller, Mapping):
        return ""
    name = f" ({caller['name']})" if caller.get("name") else ""
    return f" by uid {caller.get('uid', '?')} pid {caller.get('pid', '?')}{name}"


def _intent(r: Mapping[str, Any]) -> str:
    flags = ", forced" if r.get("forced") else ""
    detail = f": {r['detail']}" if r.get("detail") else ""
    return (
        f"#{r.get('id')} {r.get('label')}: K {_k(r.get('old'))} -> {_k(r.get('new'))} "
        f"({r.get('reason')}{flags}){_caller(r.get('caller'))}{detail}"
    )


def _result(r: Mapping[str, Any]) -> str:
    stored = {True: "stored", False: "not stored", None: "storage unknown"}.get(
        r.get("stored"), "?"
    )
    text = f"#{r.get('id')} {r.get('label')}: {r.get('outcome')}, device K {_k(r.get('device'))}"
    text += f", {stored}"
    if r.get("resolved"):
        text += f" [{r['resolved']}]"
    if r.get("error"):
        text += f": {r['error']}"
    return text


def _reconcile(r: Mapping[str, Any]) -> str:
    text = (
        f"{r.get('label')}: device K {_k(r.get('device'))}, journal K {_k(r.get('journal'))}: "
        f"{r.get('action')}"
    )
    if r.get("resolved"):
        text += f", settled {', '.join(f'#{i}' for i in r['resolved'])}"
    if r.get("error"):
        text += f": {r['error']}"
    return text


def _exclusion(r: Mapping[str, Any]) -> str:
    detail = f": {r['detail']}" if r.get("detail") else ""
    return f"{r.get('label')}{_caller(r.get('caller'))}{detail}"


def _policy(r: Mapping[str, Any]) -> str:
    # the refusal names the sensor itself
    return f"K {_k(r.get('value'))} refused: {r.get('refusal')}"


def _torn(r: Mapping[str, Any]) -> str:
    return f"line {r.get('line')} is a torn append (crash mid-write)"


_FORMATTERS: dict[str, Callable[[Mapping[str, Any]], str]] = {
    "intent": _intent,
    "result": _result,
    "reconcile": _reconcile,
    "exclude": _exclusion,
    "include": _exclusion,
    "policy": _policy,
    "torn": _torn,
}


def format_record(record: Mapping[str, Any]) -> str:
    """One readable line for a journal record (unknown kinds show their fields as JSON)."""
    kind = str(record.get("kind"))
    formatter = _FORMATTERS.get(kind)
    if formatter is None:
        rest = {k: v for k, v in record.items() if k not in ("seq", "time", "kind")}
        body = json.dumps(rest, separators=(", ", ": "))
    else:
        body = formatter(record)
    return f"{record.get('seq'):>6}  {record.get('time', '')}  {kind:<9}  {body}"


def run(args: argparse.Namespace) -> int:
    path = journal_path_from_args(args)
    try:
        contents = read_journal(path)
    except JournalError as error:
        raise UsageError(str(error)) from error
    shown = contents.records if args.tail is None else contents.records[-args.tail :]
    if args.json:
        document = {
            "path": str(path),
            "total": len(contents.records),
            "records": shown,
            "torn_lines": contents.torn_lines,
            "errors": contents.errors,
        }
        print(json.dumps(document, indent=1))
    else:
        for record in shown:
            print(format_record(record))
        if contents.torn_lines:
            print(
                f"accelgw journal: note: {contents.torn_lines} torn line(s) from crashes "
                "mid-append (tolerated)",
                file=sys.stderr,
            )
    for problem in contents.errors:
        print(f"accelgw journal: error: {path}: {problem}", file=sys.stderr)
    return EXIT_DAMAGED if contents.errors else 0
