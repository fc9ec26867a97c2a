"""The logging of every ``accelgw`` command: one handler on stderr, one format, one level.

Records carry the time, the level and the logger's name, so a line on stderr says when and
where it came from. The libraries under the drivers report failures that the drivers catch and
report again in their own words (canopen logs "Transfer aborted by client ..." at ERROR for
every SDO attempt the scale-factor store retries; its dispatcher logs the exception of any
frame a node callback could not handle). Their records are therefore capped at a lower level
(`THIRD_PARTY_CAPS`): they show with ``--log-level debug`` (canopen) or ``info`` (python-can)
and stay out of the way otherwise. Python warnings go to the same handler.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections import deque
from collections.abc import Iterator, Mapping
from typing import TextIO

#: ``--log-level`` choices, most verbose first.
LEVEL_NAMES: tuple[str, ...] = ("debug", "info", "warning", "error", "critical")

#: The level when none is given.
DEFAULT_LEVEL = "warning"

#: One line per record: time (local, milliseconds), level, logger name, message.
LOG_FORMAT = "%(asctime)s.%(msecs)03d %(levelname)-8s %(name)s: %(message)s"
DATE_FORMAT = "%Y-%m-%d %H:%M:%S"

#: Third-party logger -> the highest level its records are shown at (see the module docstring).
THIRD_PARTY_CAPS: Mapping[str, int] = {
    "canopen": logging.DEBUG,
    "can": logging.INFO,
}


class CommandHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """The commands' handler: stderr, the threshold, and the libraries' caps.

    It writes to whatever ``sys.stderr`` is when a record comes (binding the stream at set-up
    would keep writing to a replaced stderr, a test's capture, after it changed). A record of
    a capped library is lowered to its cap on a copy (other handlers, a test's capture, keep
    the original), and only then compared with the threshold: the handler's own level stays
    NOTSET, since logging checks it before the cap could apply.
    """

    def __init__(self, threshold: int, caps: Mapping[str, int] = THIRD_PARTY_CAPS) -> None:
        super().__init__(sys.stderr)
        self.threshold = threshold
        self.caps = dict(caps)
        #: formatted records kept instead of written while a full-screen view owns the
        #: terminal (`held_on_terminal`); None: written at once
        self.held: deque[str] | None = None

    @property
    def stream(self) -> TextIO:
        return sys.stderr

    @stream.setter
    def stream(self, _value: TextIO) -> None:
        pass  # always the current sys.stderr

    def cap_of(self, name: str) -> int | None:
        """The cap of logger ``name`` (its own or a parent's), or None for no cap."""
        for prefix, cap in self.caps.items():
            if name == prefix or name.startswith(prefix + "."):
                return cap
        return None

    def handle(self, record: logging.LogRecord) -> bool:
        cap = self.cap_of(record.name)
        if cap is not None and record.levelno > cap:
            record = logging.makeLogRecord(record.__dict__)
            record.levelno, record.levelname = cap, logging.getLevelName(cap)
        if record.levelno < self.threshold:
            return False
        return bool(super().handle(record))

    def emit(self, record: logging.LogRecord) -> None:
        held = self.held
        if held is None:
            super().emit(record)
            return
        try:
            held.append(self.format(record))
        except Exception:  # a record that cannot be formatted: logging's own report
            self.handleError(record)


def level_number(name: str) -> int:
    """The logging level of a ``--log-level`` name (case-insensitive).

    Raises
    ------
    ValueError
        The name is not one of `LEVEL_NAMES` (the message lists them).
    """
    key = name.strip().lower()
    if key not in LEVEL_NAMES:
        raise ValueError(f"--log-level: {name!r} is not one of {', '.join(LEVEL_NAMES)}")
    number: int = logging.getLevelName(key.upper())
    return number


class LoggingSetup:
    """The command's logging, installed by `install` and taken back by `restore`.

    ``accelgw`` commands run in-process in the tests, one after another: the root logger's
    level and handlers are put back as they were when the command ends.
    """

    def __init__(self, level: str = DEFAULT_LEVEL) -> None:
        self.threshold = level_number(level)
        self.handler = CommandHandler(self.threshold)
        self.handler.setFormatter(logging.Formatter(LOG_FORMAT, DATE_FORMAT))
        self._saved_level: int | None = None
        self._captured_warnings = False

    def install(self) -> LoggingSetup:
        """Attach the handler to the root logger and set its level."""
        root = logging.getLogger()
        self._saved_level = root.level
        root.addHandler(self.handler)
        # the root level lets through what is shown; the capped libraries need their records
        # to reach the filter at the levels they are emitted with, which are higher anyway
        root.setLevel(self.threshold)
        logging.captureWarnings(True)
        self._captured_warnings = True
        return self

    def restore(self) -> None:
        """Detach the handler and give the root logger its level back."""
        root = logging.getLogger()
        root.removeHandler(self.handler)
        if self._saved_level is not None:
            root.setLevel(self._saved_level)
            self._saved_level = None
        if self._captured_warnings:
            logging.captureWarnings(False)
            self._captured_warnings = False

    def __enter__(self) -> LoggingSetup:
        return self.install()

    def __exit__(self, *exc: object) -> None:
        self.restore()


def set_level(level: str) -> None:
    """Change the running command's threshold (and the root level) to ``level``.

    The daemon uses it for the level of its configuration file, at start and on a reload.
    """
    number = level_number(level)
    root = logging.getLogger()
    for handler in root.handlers:
        if isinstance(handler, CommandHandler):
            handler.threshold = number
    root.setLevel(number)


#: Log lines a full-screen view keeps for after it (the oldest are dropped beyond).
HELD_LINES = 200


@contextlib.contextmanager
def held_on_terminal(limit: int = HELD_LINES) -> Iterator[None]:
    """Keep the commands' log lines while a full-screen view draws, when stderr is a terminal.

    A line written to the terminal in the middle of a redraw-in-place view would stay on the
    screen until the next full clear and shift what is drawn below it. The lines are kept (the
    last ``limit``) and written to stderr when the view has ended; with stderr redirected
    (a file, a pipe, the journal) they go there at once, as always.
    """
    try:
        terminal = sys.stderr.isatty()
    except (AttributeError, ValueError):
        terminal = False
    handlers = [h for h in logging.getLogger().handlers if isinstance(h, CommandHandler)]
    if not terminal or not handlers:
        yield
        return
    held: deque[str] = deque(maxlen=limit)
    for handler in handlers:
        handler.held = held
    try:
        yield
    finally:
        for handler in handlers:
            handler.held = None
        if held:
            sys.stderr.write("".join(line + "\n" for line in held))
            sys.stderr.flush()
