"""Recorded bus logs as a stream of frames, for ``accelgw replay``: one reader per format.

``.log`` is candump's ``-L`` format (what ``candump -L can0`` and python-can's
``CanutilsLogWriter`` write), read here line by line: python-can's own reader of it stops at the
first bad line without saying which, and builds a ``can.Message`` per line, which costs more per
frame than an hour at 200 Hz can afford. ``.asc``, ``.blf``, ``.csv`` and ``.db`` go through
python-can's readers, the ones ``can.LogReader`` chooses by suffix; a frame they cannot read ends
that file's reading (those formats cannot be resynchronised after a damaged record).

Every reader yields ``(can_id, data, t)`` for classic data frames with 11-bit IDs only, in file
order, and counts the rest in a `LogCounts`: remote, error, extended-ID and CAN FD frames are
``ignored``; a line or record that cannot be read is ``bad``. Frames are kept in file order,
also where a time stamp is before the previous one (``reordered``: senders that stamp their
frames themselves, as python-can's virtual bus does, can be logged a little out of time order;
the live gateway received them in that order too).
A bad frame raises `LogError` naming its position (line of a text log, frame number of the
others), unless ``skip_bad``: then it is counted, its position kept, and reading goes on.

```python
counts = LogCounts()
for can_id, data, t in log_frames(Path("run.log"), counts, skip_bad=True):
    ...
counts.frames, counts.bad, counts.bad_positions
```
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

__all__ = [
    "LOG_SUFFIXES",
    "LogCounts",
    "LogError",
    "log_frames",
]

#: File suffixes replay reads, each with its reader.
LOG_SUFFIXES: tuple[str, ...] = (".log", ".asc", ".blf", ".csv", ".db")
#: Bad positions kept for the summary (the count goes on beyond).
KEPT_POSITIONS = 20
#: Lines between two progress reports.
_PROGRESS_EVERY = 1 << 15
_CLASSIC_MAX_DATA = 8

Frame = tuple[int, bytes, float]
#: progress(fraction of the file read, or None when unknown; frames so far)
Progress = Callable[[float | None, int], None]


class LogError(ValueError):
    """A log that cannot be replayed: one line naming the file, the position and the problem."""


@dataclass
class LogCounts:
    """What the reader saw, filled in while it reads.

    Attributes
    ----------
    frames : int
        Classic 11-bit data frames yielded.
    ignored : int
        Remote, error, extended-ID and CAN FD frames (not the accelerometers' traffic).
    bad : int
        Lines or records that could not be read (only with ``skip_bad``; otherwise the first
        raises).
    bad_positions : list of str
        Where the first `KEPT_POSITIONS` bad ones were ("line 12: ...", "frame 3: ...").
    truncated : bool
        A reader of the binary formats gave up before the end of the file.
    reordered : int
        Frames whose time stamp is before the previous frame's (kept, in file order).
    """

    frames: int = 0
    ignored: int = 0
    bad: int = 0
    bad_positions: list[str] = field(default_factory=list)
    truncated: bool = False
    reordered: int = 0

    def note_bad(self, where: str) -> None:
        """Count one bad line or record at ``where``."""
        self.bad += 1
        if len(self.bad_positions) < KEPT_POSITIONS:
            self.bad_positions.append(where)


def log_frames(
    path: Path,
    counts: LogCounts,
    *,
    skip_bad: bool = False,
    progress: Progress | None = None,
) -> Iterator[Frame]:
    """The classic data frames of a log file, in file order.

    Parameters
    ----------
    path : pathlib.Path
        The log; its suffix (`LOG_SUFFIXES`) chooses the reader.
    counts : LogCounts
        Filled in while reading.
    skip_bad : bool
        Count bad lines or records and go on, instead of raising at the first.
    progress : callable, optional
        Called now and then while reading.

    Raises
    ------
    LogError
        The file cannot be opened, its suffix has no reader, or (without ``skip_bad``) a line
        or record is bad: the message names the file and the position.
    """
    suffix = path.suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise LogError(
            f"LOG: {str(path)!r} has suffix {path.suffix or 'none'!r}, not one of "
            f"{', '.join(LOG_SUFFIXES)}"
        )
    if not path.is_file():
        raise LogError(f"LOG: {str(path)!r} is not a file")
    if suffix == ".log":
        return _candump_frames(path, counts, skip_bad, progress)
    return _python_can_frames(path, counts, skip_bad, progress)


def _candump_frames(
    path: Path, counts: LogCounts, skip_bad: bool, progress: Progress | None
) -> Iterator[Frame]:
    """candump ``-L`` lines: ``(seconds) interface ID#HEX`` with an optional `` R``/`` T``."""
    try:
        handle = open(path, encoding="ascii", errors="replace", newline=None)  # noqa: SIM115
    except OSError as error:
        raise LogError(f"LOG: cannot open {str(path)!r}: {error.strerror or error}") from None
    size = os.fstat(handle.fileno()).st_size or 1
    fromhex = bytes.fromhex
    last_t = -math.inf
    frames = 0
    with handle:
        for number, line in enumerate(handle, 1):
            if progress is not None and not number % _PROGRESS_EVERY:
                # the position read ahead to: near enough for a progress line
                progress(min(os.lseek(handle.fileno(), 0, os.SEEK_CUR) / size, 1.0), frames)
            parts = line.split()
            if not parts:
                continue
            try:
                if len(parts) == 4 and parts[3] in ("R", "T", "r", "t"):
                    del parts[3]
                if len(parts) != 3:
                    raise ValueError(f"{len(parts)} fields, expected (time) interface ID#DATA")
                stamp, _, frame = parts
                if stamp[0] != "(" or stamp[-1] != ")":
                    raise ValueError(f"time stamp {stamp[:24]!r} is not in parentheses")
                t = float(stamp[1:-1])
                if not math.isfinite(t):
                    raise ValueError(f"time stamp {stamp[:24]!r} is not finite")
                ident, sep, payload = frame.partition("#")
                if not sep:
                    raise ValueError(f"frame {frame[:24]!r} has no '#'")
                if len(ident) == 8:  # extended ID (or an error frame): not CANopen's
                    int(ident, 16)
                    counts.ignored += 1
                    continue
                if len(ident) != 3:
                    raise ValueError(f"CAN ID {ident[:12]!r} has {len(ident)} digits, not 3 or 8")
                can_id = int(ident, 16)
                if payload[:1] in ("#", "R", "r"):  # CAN FD or remote frame
                    counts.ignored += 1
                    continue
                data = fromhex(payload)
                if len(data) > _CLASSIC_MAX_DATA:
                    raise ValueError(f"{len(data)} data bytes, a classic frame has at most 8")
            except ValueError as error:
                where = f"line {number}: {error}"
                if not skip_bad:
                    raise LogError(f"LOG {path.name}: {where}") from None
                counts.note_bad(where)
                continue
            if t < last_t:
                counts.reordered += 1
            else:
                last_t = t
            frames += 1
            yield can_id, data, t
    counts.frames = frames


def _python_can_frames(
    path: Path, counts: LogCounts, skip_bad: bool, progress: Progress | None
) -> Iterator[Frame]:
    """Frames through python-can's readers (ASC, BLF, CSV, SQLite), as ``can.LogReader``
    picks them by suffix; the file is opened here, so that it is closed also when a reader
    refuses it in its constructor."""
    number = 0
    last_t = -math.inf
    suffix = path.suffix.lower()
    handle: Any = None
    try:
        if suffix == ".db":
            reader: Any = can.SqliteReader(os.fspath(path))
        elif suffix == ".blf":
            handle = open(path, "rb")  # noqa: SIM115 (closed in the finally below)
            reader = can.BLFReader(handle)
        else:
            handle = open(path, encoding="utf-8", errors="replace")  # noqa: SIM115
            reader = (can.ASCReader if suffix == ".asc" else can.CSVReader)(handle)
    except Exception as error:  # each reader has its own exceptions for a bad header
        if handle is not None:
            handle.close()
        raise LogError(f"LOG {path.name}: cannot be read: {_one_line(error)}") from None
    messages = iter(reader)
    try:
        while True:
            try:
                message = next(messages)
            except StopIteration:
                break
            except Exception as error:  # a damaged record: the reader cannot go on after it
                where = f"frame {number + 1}: {_one_line(error)}"
                if not skip_bad:
                    raise LogError(f"LOG {path.name}: {where}") from None
                counts.note_bad(where)
                counts.truncated = True
                break
            number += 1
            if progress is not None and not number % _PROGRESS_EVERY:
                progress(None, counts.frames)
            if (
                message.is_error_frame
                or message.is_remote_frame
                or message.is_extended_id
                or message.is_fd
            ):
                counts.ignored += 1
                continue
            t = float(message.timestamp)
            if not math.isfinite(t):
                where = f"frame {number}: time stamp {t!r} is not finite"
                if not skip_bad:
                    raise LogError(f"LOG {path.name}: {where}")
                counts.note_bad(where)
                continue
            if t < last_t:
                counts.reordered += 1
            else:
                last_t = t
            counts.frames += 1
            yield message.arbitration_id, bytes(message.data), t
        declared = getattr(reader, "file_size", None) if suffix == ".blf" else None
        actual = path.stat().st_size
        if isinstance(declared, int) and declared > actual:  # BLF says how long it is
            where = (
                f"frame {number + 1}: the file ends at byte {actual} of the {declared} its "
                "header declares (truncated)"
            )
            if not skip_bad:
                raise LogError(f"LOG {path.name}: {where}")
            counts.note_bad(where)
            counts.truncated = True
    finally:
        stop = getattr(reader, "stop", None)
        if callable(stop):
            stop()
        if handle is not None:
            handle.close()


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return text if len(text) <= 160 else f"{text[:157]}..."
