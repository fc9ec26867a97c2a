"""The write-back journal: an append-only JSON-lines file, durable record by record.

Every record is one line holding one JSON object with at least ``seq`` (an integer that grows
by one per record, across restarts), ``time`` (UTC, ISO-8601) and ``kind``. An append is a
single ``write`` of the whole line followed by ``fsync``; when the file is created its
directory is fsync'd too, so the file itself survives a power cut. The file is never
rewritten or truncated.

A process killed in the middle of an append can leave a last line without its newline (a torn
line). Readers tolerate it and report it; the next :class:`Journal` opened on the file first
appends a ``torn`` record naming that line, on a fresh line, so the fragment stays alone on its
line and later readers know it was a torn append and not damage.

One process at a time: :class:`Journal` holds an exclusive ``flock`` on the file while open.
The record kinds written by the write-back are described in :mod:`gateway.writeback` and in
``docs/writeback.md``.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import logging
import math
import os
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["JOURNAL_KIND_TORN", "Journal", "JournalContents", "JournalError", "read_journal"]

logger = logging.getLogger(__name__)

#: Kind of the record that names a torn line left by a crash mid-append.
JOURNAL_KIND_TORN = "torn"
#: Fields every record carries; the journal adds them, callers must not give them.
_RESERVED = ("seq", "time")
#: Permissions of a new journal: the daemon and its group may read it.
_FILE_MODE = 0o640


class JournalError(Exception):
    """A journal that cannot be read, parsed or written; the message names the path (and line)."""


@dataclass
class JournalContents:
    """What :func:`read_journal` found in a journal file.

    Attributes
    ----------
    records : list of dict
        Every well-formed record, in file order.
    torn_lines : int
        Lines left incomplete by a crash mid-append (the last line of a file that ends without
        a newline, and earlier fragments that a later ``torn`` record names).
    errors : list of str
        One line per damaged line that is not a torn append, each starting ``line N:``.
    ends_torn : bool
        The file ends without a newline (the next append must start a fresh line).
    tail_torn : bool
        That unfinished last line is not a complete record (a torn append).
    """

    records: list[dict[str, Any]] = field(default_factory=list)
    torn_lines: int = 0
    errors: list[str] = field(default_factory=list)
    ends_torn: bool = False
    tail_torn: bool = False

    @property
    def last_seq(self) -> int:
        """The highest ``seq`` in the file, 0 when there is no record."""
        return int(self.records[-1]["seq"]) if self.records else 0


def read_journal(path: str | os.PathLike[str]) -> JournalContents:
    """Parse a journal file, tolerating a torn last line.

    Parameters
    ----------
    path : path-like
        The journal.

    Returns
    -------
    JournalContents
        The records, the number of torn lines and the damaged lines (never raised).

    Raises
    ------
    JournalError
        The file cannot be opened or read.
    """
    where = Path(path)
    try:
        data = where.read_bytes()
    except OSError as error:
        raise JournalError(f"journal {where}: cannot read: {error.strerror or error}") from error
    return _parse(data)


def _parse(data: bytes) -> JournalContents:
    contents = JournalContents()
    lines = data.split(b"\n")
    # a file ending with a newline splits into a last empty piece; anything else is unfinished
    tail = lines.pop()
    contents.ends_torn = bool(tail)
    bad: dict[int, str] = {}
    named_torn: set[int] = set()
    previous_seq = 0
    pieces = [(number, line, True) for number, line in enumerate(lines, start=1)]
    if tail:
        pieces.append((len(lines) + 1, tail, False))
    for number, line, complete in pieces:
        record, problem = _parse_line(line)
        if record is not None and record["seq"] <= previous_seq:
            problem = f"seq {record['seq']} does not follow seq {previous_seq}"
            record = None
        if record is None:
            if not complete:
                contents.torn_lines += 1
                contents.tail_torn = True
            else:
                bad[number] = problem
            continue
        previous_seq = record["seq"]
        if record["kind"] == JOURNAL_KIND_TORN and isinstance(record.get("line"), int):
            named_torn.add(record["line"])
        contents.records.append(record)
    for number in sorted(bad):
        if number in named_torn:
            contents.torn_lines += 1
        else:
            contents.errors.append(f"line {number}: {bad[number]}")
    return contents


def _parse_line(line: bytes) -> tuple[dict[str, Any] | None, str]:
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    if not text.strip():
        return None, "empty line"
    try:
        record = json.loads(text)
    except json.JSONDecodeError as error:
        return None, f"not JSON ({error.msg} at column {error.colno})"
    if not isinstance(record, dict):
        return None, f"expected a JSON object, got {type(record).__name__}"
    seq = record.get("seq")
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 1:
        return None, f"seq: {seq!r} is not a positive integer"
    if not isinstance(record.get("kind"), str):
        return None, f"kind: {record.get('kind')!r} is not a string"
    return record, ""


def _utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def _fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class Journal:
    """Append-only JSON-lines file; every append is flushed and fsync'd, never rewritten.

    Parameters
    ----------
    path : path-like
        The journal file; created (with its directory entry fsync'd) if missing. Its parent
        directory must exist.
    strict : bool
        Refuse a file with damaged lines other than torn appends (default). With False they
        are logged and skipped.

    Raises
    ------
    JournalError
        The file cannot be created, read, locked or (when strict) has damaged lines.

    Notes
    -----
    Thread-safe: appends from several threads are serialised.
    """

    def __init__(self, path: str | os.PathLike[str], *, strict: bool = True) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._fd: int | None = None
        created = not self.path.exists()
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT, _FILE_MODE)
        except OSError as error:
            raise JournalError(
                f"journal {self.path}: cannot open for appending: {error.strerror or error}"
            ) from error
        try:
            self._open(fd, created, strict)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd

    def _open(self, fd: int, created: bool, strict: bool) -> None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            raise JournalError(
                f"journal {self.path}: in use by another process (cannot lock it: "
                f"{error.strerror or error})"
            ) from error
        if created:
            try:
                _fsync_directory(self.path.parent)
            except OSError as error:
                raise JournalError(
                    f"journal {self.path}: cannot sync its directory: {error.strerror or error}"
                ) from error
        contents = read_journal(self.path)
        if contents.errors:
            if strict:
                raise JournalError(
                    f"journal {self.path}: {contents.errors[0]} ({len(contents.errors)} damaged "
                    "line(s)); the journal is never rewritten: move it aside to start a new one"
                )
            for problem in contents.errors:
                logger.warning("journal %s: skipping %s", self.path, problem)
        self.contents_at_open = contents
        self._seq = contents.last_seq
        self._fresh_line_needed = contents.ends_torn
        if contents.tail_torn:
            torn_line = self._count_lines(fd) + 1
            logger.warning(
                "journal %s: line %d is a torn append (crash mid-write); kept as is",
                self.path,
                torn_line,
            )
            self._write({"kind": JOURNAL_KIND_TORN, "line": torn_line}, fd)

    @staticmethod
    def _count_lines(fd: int) -> int:
        count = 0
        offset = 0
        while chunk := os.pread(fd, 1 << 16, offset):
            count += chunk.count(b"\n")
            offset += len(chunk)
        return count

    @property
    def last_seq(self) -> int:
        """The ``seq`` of the last record written (0 for an empty journal)."""
        return self._seq

    def append(self, record: Mapping[str, Any]) -> dict[str, Any]:
        """Write one record durably and return it as written.

        Parameters
        ----------
        record : mapping
            JSON-serialisable fields with string keys, a string ``kind`` among them, no
            ``seq`` or ``time`` (added here), no NaN or infinity (JSON has none).

        Returns
        -------
        dict
            The record with ``seq`` (one more than the last one, across restarts) and
            ``time`` (UTC ISO-8601), after it reached the disk (fsync returned).

        Raises
        ------
        JournalError
            A malformed record, a closed journal or a failed write.
        """
        if not isinstance(record, Mapping):
            raise JournalError(
                f"journal {self.path}: record: expected a mapping, got {type(record).__name__}"
            )
        for key in _RESERVED:
            if key in record:
                raise JournalError(f"journal {self.path}: record: field {key!r} is set by append")
        if not isinstance(record.get("kind"), str) or not record["kind"]:
            raise JournalError(
                f"journal {self.path}: record: kind {record.get('kind')!r} is not a string"
            )
        with self._lock:
            if self._fd is None:
                raise JournalError(f"journal {self.path}: closed")
            return self._write(record, self._fd)

    def _write(self, record: Mapping[str, Any], fd: int) -> dict[str, Any]:
        written = {"seq": self._seq + 1, "time": _utc_now(), **record}
        try:
            line = json.dumps(written, allow_nan=False, separators=(",", ":"))
        except (TypeError, ValueError) as error:
            raise JournalError(
                f"journal {self.path}: record kind {record['kind']!r}: not writable as JSON: "
                f"{error}; {_non_finite_fields(record)}"
            ) from error
        data = ("\n" if self._fresh_line_needed else "") + line + "\n"
        payload = data.encode("utf-8")
        try:
            # one write call: a crash leaves the whole line or a prefix of it, never two halves
            view = memoryview(payload)
            while view:
                done = os.write(fd, view)
                view = view[done:]
            os.fsync(fd)
        except OSError as error:
            # what reached the file is a prefix of the line: the next append must start afresh
            self._fresh_line_needed = True
            raise JournalError(
                f"journal {self.path}: cannot append record seq {written['seq']}: "
                f"{error.strerror or error}"
            ) from error
        self._fresh_line_needed = False
        self._seq += 1
        return written

    def close(self) -> None:
        """Release the file (and its lock). Safe to call twice."""
        with self._lock:
            fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._fd is None

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _non_finite_fields(record: Mapping[str, Any]) -> str:
    names = [
        key
        for key, value in record.items()
        if isinstance(value, float) and not math.isfinite(value)
    ]
    return f"non-finite field(s) {', '.join(names)}" if names else "fields must be JSON values"
