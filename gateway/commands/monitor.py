"""``accelgw monitor``: a live view of a running daemon (its watch stream) or of the bus (DBC).

On a terminal the view takes the alternate screen and redraws in place (cursor home, each line
cleared to its end: no flicker), at most ten times a second, follows a resize, and gives the
terminal back as it was on ``q``, Ctrl-C or SIGTERM. When stdout is not a terminal it writes
one plain line per report instead (every N-th with ``--every N``).

Exit codes: 0 quit (``q`` or Ctrl-C); 1 the daemon refused the watch; 2 usage error; 3 the
daemon is unreachable, its stream ended (it stopped, or dropped this client for reading too
slowly), or the bus failed. The drawing is gateway.monitor's; this module runs the terminal
and the sources.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import queue
import select
import shutil
import signal
import sys
import termios
import threading
import time
import tty
from collections.abc import Iterator, Mapping
from types import FrameType
from typing import Any, Protocol, TextIO

import can

from gateway.cli import EXIT_USAGE, UsageError
from gateway.client import DEFAULT_SOCKET, ControlClient, ControlFailed, DaemonUnreachable
from gateway.commands.operator import ENV_SOCKET, REPLY_TIMEOUT_S, socket_path
from gateway.commands.record import add_bus_arguments, bus_description, open_bus_from
from gateway.control import MAX_WATCH_EVERY, ControlRefused, ControlUsage
from gateway.logsetup import held_on_terminal
from gateway.monitor import BusModel, plain_line, render

HELP = "live view of the daemon (control socket) or of the bus (DBC) in a terminal"
DESCRIPTION = (
    "A live view of the running daemon through its control socket (the default), or of the "
    "gateway's frames on a bus (--interface): mode, validity, specific force, each sensor's "
    "status, scale factor and evidence against its threshold, recent events, and on the bus "
    "the E2E counts. q or Ctrl-C quits. When stdout is not a terminal, one line per report. "
    "Exit codes: 0 quit; 1 the daemon refused the watch; 2 usage error; 3 the daemon is "
    "unreachable or its stream ended, or the bus failed."
)

EXIT_OK = 0
EXIT_REFUSED = 1
EXIT_GONE = 3

#: Reports asked for by default: every 20th sample is ten a second at 200 Hz, as often as the
#: screen redraws. Every sample (``--every 1``) is 200 reports of a few kilobytes a second,
#: which a busy machine may not read fast enough: the daemon then drops the watch (exit 3).
DEFAULT_EVERY = 20
#: Shortest time between two redraws: a 200 Hz stream is not redrawn 200 times a second.
REDRAW_S = 0.1
#: How long one wait for reports or keys lasts, so that keys and resizes are seen promptly.
TICK_S = 0.05
#: Size assumed when the terminal does not say (the plain terminal the view is made for).
FALLBACK_SIZE = (80, 24)

# ANSI / xterm control sequences (understood by every terminal emulator in use, ssh or not)
_ALT_SCREEN_ON = "\x1b[?1049h"
_ALT_SCREEN_OFF = "\x1b[?1049l"
_CURSOR_HIDE = "\x1b[?25l"
_CURSOR_SHOW = "\x1b[?25h"
_HOME = "\x1b[H"
_CLEAR_LINE_END = "\x1b[K"
_CLEAR_BELOW = "\x1b[J"
_CLEAR_ALL = "\x1b[2J"


class SourceEnded(Exception):
    """The reports stopped for good: the daemon went away, or the bus failed (exit 3)."""


class Source(Protocol):
    """Where reports come from."""

    title: str

    def reports(self, timeout: float) -> list[dict[str, Any]]:
        """The reports that arrived within ``timeout`` seconds (maybe none).

        Raises
        ------
        SourceEnded
            No report will come any more (the message says why, in one line).
        """
        ...

    def close(self) -> None:
        """Release the connection or the bus."""
        ...


class DaemonSource:
    """The daemon's watch stream, read by a thread of its own into a queue.

    The stream's reads block until the daemon sends, so a thread takes them and the screen
    keeps answering keys meanwhile.

    Parameters
    ----------
    client : gateway.client.ControlClient
        The daemon's control socket.
    every : int
        Every N-th report, asked of the daemon (``watch`` ``every``).
    """

    def __init__(self, client: ControlClient, every: int) -> None:
        self.title = f"daemon {client.path}"
        self._queue: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._stop = threading.Event()
        self._stream = client.watch(every)
        self._thread = threading.Thread(target=self._read, name="monitor-watch", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for report in self._stream:
                report.pop("ok", None)
                self._queue.put(("report", report))
                if self._stop.is_set():
                    break
        except Exception as error:  # passed on to the screen's thread, which reports it
            self._queue.put(("error", error))
            return
        finally:
            close = getattr(self._stream, "close", None)
            if close is not None:
                close()
        self._queue.put(("end", None))

    def reports(self, timeout: float) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        try:
            item = self._queue.get(timeout=timeout)
            while True:
                kind, value = item
                if kind == "report":
                    out.append(value)
                elif kind == "error":
                    raise value
                elif not out:  # the end: after the reports that came before it
                    raise SourceEnded(
                        "the daemon closed the stream (it stopped, or this client read too slowly)"
                    )
                else:
                    self._queue.put(item)  # seen at the next call
                    return out
                item = self._queue.get_nowait()
        except queue.Empty:
            return out

    def close(self) -> None:
        """Ask the reader to stop after its current report (it is a daemon thread: a silent
        daemon cannot keep the process alive)."""
        self._stop.set()


class BusSource:
    """The gateway's frames on a bus, folded into reports by `gateway.monitor.BusModel`.

    Parameters
    ----------
    bus : can.BusABC
        The bus (closed by `close`).
    title : str
        What the screen says it watches.
    every : int
        A report every N-th sample (Health frame).
    """

    def __init__(self, bus: can.BusABC, title: str, every: int) -> None:
        self.title = f"bus {title}"
        self.bus = bus
        self.model = BusModel()
        self.every = every

    def reports(self, timeout: float) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            try:
                message = self.bus.recv(timeout=max(remaining, 0.0))
            except (can.CanError, OSError) as error:
                raise SourceEnded(f"the bus failed: {' '.join(str(error).split())}") from None
            if message is not None and not message.is_error_frame:
                sample = self.model.feed(
                    message.arbitration_id,
                    message.data,
                    message.timestamp,
                    is_extended=message.is_extended_id,
                )
                if sample and self.model.samples % self.every == 0:
                    report = self.model.report()
                    if report is not None:
                        out.append(report)
            if remaining <= 0:
                return out

    def close(self) -> None:
        self.bus.shutdown()


# -- the terminal --------------------------------------------------------------------------------


class Screen:
    """The terminal while the view runs: alternate screen, keys without Enter, redraw in place.

    Parameters
    ----------
    out : text stream
        The terminal's output.
    keys_fd : int or None
        The terminal's input, read key by key (None: no keys, Ctrl-C only).
    """

    def __init__(self, out: TextIO, keys_fd: int | None) -> None:
        self.out = out
        self.keys_fd = keys_fd
        self._saved: list[Any] | None = None
        self._size: tuple[int, int] | None = None
        self._old_winch: Any = None

    def __enter__(self) -> Screen:
        if self.keys_fd is not None:
            self._saved = termios.tcgetattr(self.keys_fd)
            # cbreak: keys come one at a time, unechoed; Ctrl-C still raises SIGINT
            tty.setcbreak(self.keys_fd)
        with contextlib.suppress(ValueError):  # not the main thread: sizes are polled anyway
            self._old_winch = signal.signal(signal.SIGWINCH, self._on_resize)
        self.out.write(_ALT_SCREEN_ON + _CURSOR_HIDE + _CLEAR_ALL)
        self.out.flush()
        return self

    def __exit__(self, *exc: object) -> None:
        self.out.write(_CURSOR_SHOW + _ALT_SCREEN_OFF)
        self.out.flush()
        if self._old_winch is not None:
            signal.signal(signal.SIGWINCH, self._old_winch)
        if self._saved is not None and self.keys_fd is not None:
            termios.tcsetattr(self.keys_fd, termios.TCSADRAIN, self._saved)

    def _on_resize(self, signum: int, frame: FrameType | None) -> None:
        self._size = None  # the next draw asks the terminal again and clears it

    def size(self) -> tuple[int, int]:
        """(columns, rows) of the terminal now."""
        try:
            columns, rows = os.get_terminal_size(self.out.fileno())
        except (OSError, ValueError, AttributeError):
            columns, rows = shutil.get_terminal_size(FALLBACK_SIZE)
        return (columns or FALLBACK_SIZE[0], rows or FALLBACK_SIZE[1])

    def draw(self, report: Mapping[str, Any] | None, title: str, footer: str) -> None:
        """Redraw in place: home, each line cleared to its end, everything below cleared.

        After a resize the whole screen is cleared first, since the old lines may have been
        wrapped where the new ones are not.
        """
        size = self.size()
        prefix = _HOME
        if size != self._size:
            prefix = _CLEAR_ALL + _HOME
            self._size = size
        columns, rows = size
        # the last column stays empty: writing it moves some terminals to the next line
        lines = render(report, columns - 1, rows, title=title, footer=footer)
        body = (_CLEAR_LINE_END + "\r\n").join(lines)
        self.out.write(prefix + body + _CLEAR_LINE_END + _CLEAR_BELOW)
        self.out.flush()

    def key(self) -> str | None:
        """A key pressed since the last call, if any (never waits)."""
        if self.keys_fd is None:
            return None
        ready, _, _ = select.select([self.keys_fd], [], [], 0)
        if not ready:
            return None
        data = os.read(self.keys_fd, 32)
        if not data:  # the terminal went away: take it as a quit
            return "q"
        return data.decode("ascii", "replace")


def run_screen(source: Source, screen: Screen) -> int:
    """The live view until ``q`` (exit 0) or the end of the source (`SourceEnded` raised)."""
    latest: Mapping[str, Any] | None = None
    received_at: float | None = None
    drawn_at = -float("inf")
    changed = True
    last_size: tuple[int, int] | None = None
    while True:
        key = screen.key()
        if key is not None and "q" in key.lower():
            return EXIT_OK
        reports = source.reports(TICK_S)
        now = time.monotonic()
        if reports:
            latest, received_at, changed = reports[-1], now, True
        size = screen.size()
        if size != last_size:
            changed, last_size = True, size
        # redraw for news (at most every REDRAW_S) and once a second for the report's age
        if (changed and now - drawn_at >= REDRAW_S) or now - drawn_at >= 1.0:
            age = "" if received_at is None else f"  last report {now - received_at:4.1f} s ago"
            screen.draw(latest, source.title, f"q quit{age}")
            drawn_at, changed = now, False


def run_plain(source: Source, out: TextIO) -> int:
    """One line per report until the source ends (`SourceEnded`) or Ctrl-C."""
    while True:
        for report in source.reports(REDRAW_S):
            out.write(plain_line(report) + "\n")
            out.flush()


# -- the command ---------------------------------------------------------------------------------


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser("monitor", help=HELP, description=DESCRIPTION)
    parser.add_argument(
        "--socket",
        metavar="PATH",
        default=None,
        help=f"the daemon's control socket (default: ${ENV_SOCKET}, else {DEFAULT_SOCKET})",
    )
    add_bus_arguments(parser, default_interface=None)
    parser.add_argument(
        "--every",
        type=int,
        default=DEFAULT_EVERY,
        metavar="N",
        help=f"every N-th report (daemon) or sample (bus); default {DEFAULT_EVERY}, ten a "
        "second at 200 Hz",
    )
    parser.set_defaults(func=run)


def _check(args: argparse.Namespace) -> None:
    if not 1 <= args.every <= MAX_WATCH_EVERY:
        raise UsageError(f"--every: {args.every} is outside [1, {MAX_WATCH_EVERY}]")
    if args.interface is None:
        for option, value in (("--channel", args.channel), ("--port", args.port)):
            if value is not None:
                raise UsageError(f"{option}: {value!r} needs --interface (the bus view)")
    elif args.socket is not None:
        raise UsageError(
            f"--socket: {args.socket!r} and --interface {args.interface!r} exclude each other "
            "(the daemon's view or the bus's)"
        )


@contextlib.contextmanager
def _opened(args: argparse.Namespace) -> Iterator[Source]:
    source: Source
    if args.interface is not None:
        source = BusSource(open_bus_from(args), bus_description(args), args.every)
    else:
        source = DaemonSource(ControlClient(socket_path(args), timeout=REPLY_TIMEOUT_S), args.every)
    try:
        yield source
    finally:
        source.close()


def run(args: argparse.Namespace, out: TextIO | None = None, keys: TextIO | None = None) -> int:
    """``accelgw monitor``; ``out`` and ``keys`` default to stdout and stdin."""
    _check(args)
    out = sys.stdout if out is None else out
    keys = sys.stdin if keys is None else keys
    try:
        with _opened(args) as source:
            if not _is_terminal(out):
                return run_plain(source, out)
            keys_fd = keys.fileno() if _is_terminal(keys) else None
            # log lines (a refused watch, a bus error) would be drawn over: kept until after
            with held_on_terminal(), Screen(out, keys_fd) as screen:
                return run_screen(source, screen)
    except SourceEnded as end:
        print(f"accelgw monitor: {end}", file=sys.stderr)
        return EXIT_GONE
    except DaemonUnreachable as error:
        print(f"accelgw monitor: daemon unreachable: {error}", file=sys.stderr)
        return EXIT_GONE
    except ControlUsage as error:
        print(f"accelgw monitor: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except (ControlRefused, ControlFailed) as error:
        print(f"accelgw monitor: refused: {error}", file=sys.stderr)
        return EXIT_REFUSED
    except KeyboardInterrupt as stop:
        if type(stop) is not KeyboardInterrupt:
            raise  # SIGTERM (cli.Terminated): the CLI gives it its own exit code
        return EXIT_OK  # Ctrl-C: a way to quit, like q


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
