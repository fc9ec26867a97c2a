"""``accelgw record``: the bus to a log file that ``candump -L`` or python-can would also write.

Every frame received goes to FILE through python-can's writers, chosen by the file's suffix:
``.log`` (candump ``-L``), ``.asc`` (Vector ASCII), ``.blf`` (Vector binary) or ``.csv``.
The recording ends at Ctrl-C, at SIGTERM or after ``--duration`` seconds; the file is closed
properly in every case (a ``.blf`` needs its header finished) and exit code is 0. This module
also holds the bus options that ``accelgw monitor`` shares (`add_bus_arguments`,
`open_bus_from`).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

import can
from can.util import channel2int

from gateway.cli import UsageError

logger = logging.getLogger(__name__)

#: File suffixes recorded, each with python-can's writer of that format.
RECORD_SUFFIXES: tuple[str, ...] = (".log", ".asc", ".blf", ".csv")
#: Longest recording asked for at once: a week.
MAX_DURATION_S = 7 * 86400.0
#: How long one receive waits, so that a stop or the end of the duration is seen promptly.
RECEIVE_POLL_S = 0.1
#: Default interface: the one ``accelgw simulate`` uses, so the two meet on one host.
DEFAULT_INTERFACE = "udp_multicast"
_PORT_LIMITS = (1, 65535)
#: Highest channel number written to a BLF or ASC file (both count channels from 1).
_MAX_CHANNEL = 255

HELP = "record the bus to a log file (.log candump -L, .asc, .blf, .csv) until stopped"
DESCRIPTION = (
    "Write every frame on the bus to FILE in the format of its suffix: .log (candump -L "
    "lines), .asc (Vector ASCII), .blf (Vector binary) or .csv (python-can). The recording "
    "ends at Ctrl-C, at SIGTERM or after --duration seconds, with the file closed and exit "
    "code 0. An existing FILE is kept unless --overwrite."
)


def add_bus_arguments(parser: argparse.ArgumentParser, *, default_interface: str | None) -> None:
    """``--interface``, ``--channel`` and ``--port``, as ``accelgw simulate`` has them.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    default_interface : str or None
        The interface when none is given; None: no bus unless ``--interface`` is given.
    """
    from gateway.simulate import UDP_DEFAULT_PORT

    shown = f" (default {default_interface})" if default_interface else ""
    parser.add_argument(
        "--interface",
        default=default_interface,
        metavar="IF",
        help=f"python-can interface: socketcan, udp_multicast, virtual, ...{shown}",
    )
    parser.add_argument(
        "--channel",
        default=None,
        metavar="CH",
        help="channel (socketcan: can0 or vcan0; udp_multicast: its group, default python-can's)",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=None,
        metavar="P",
        help=f"udp_multicast only: the UDP port ({UDP_DEFAULT_PORT})",
    )


def check_bus_arguments(args: argparse.Namespace) -> None:
    """Refuse a ``--port`` outside [1, 65535] or given for another interface than udp_multicast.

    Raises
    ------
    UsageError
        Naming the option, its value and the limit.
    """
    if args.port is None:
        return
    low, high = _PORT_LIMITS
    if not low <= args.port <= high:
        raise UsageError(f"--port: {args.port} is outside [{low}, {high}]")
    if args.interface != "udp_multicast":
        raise UsageError(
            f"--port: {args.port} is for --interface udp_multicast only "
            f"(the interface is {args.interface!r})"
        )


def bus_description(args: argparse.Namespace) -> str:
    """The interface and channel opened, for the screen and the log."""
    from gateway.simulate import DEFAULT_CHANNELS

    channel = args.channel or DEFAULT_CHANNELS.get(args.interface, "")
    return f"{args.interface} {channel}".rstrip()


def open_bus_from(args: argparse.Namespace) -> can.BusABC:
    """The bus of ``--interface``, ``--channel`` and ``--port`` (no python-can config files).

    Raises
    ------
    UsageError
        The interface is unknown or the bus cannot be opened (one line naming both).
    """
    from gateway.simulate import DEFAULT_CHANNELS, UDP_DEFAULT_PORT, bus_options

    check_bus_arguments(args)
    channel = args.channel or DEFAULT_CHANNELS.get(args.interface, "")
    options: dict[str, Any] = {}
    if args.interface == "udp_multicast":
        options = bus_options(args.interface, port=args.port or UDP_DEFAULT_PORT)
    try:
        bus: can.BusABC = can.Bus(
            interface=args.interface, channel=channel, ignore_config=True, **options
        )
    except NotImplementedError:  # python-can's answer to an unknown interface name
        raise UsageError(
            f"--interface: {args.interface!r} is not a python-can interface "
            "(socketcan, udp_multicast, virtual, ...)"
        ) from None
    except (can.CanError, ValueError, OSError, ImportError) as error:
        raise UsageError(
            f"--interface: cannot open {args.interface!r} channel {channel!r}: "
            + " ".join(str(error).split())
        ) from None
    return bus


# -- recording -----------------------------------------------------------------------------------


def check_record_path(path: Path, *, overwrite: bool) -> None:
    """Refuse a FILE whose suffix has no writer, whose directory is missing, or that exists.

    Raises
    ------
    UsageError
        Naming FILE, its value and what is allowed.
    """
    if path.suffix.lower() not in RECORD_SUFFIXES:
        raise UsageError(
            f"FILE: {str(path)!r} has suffix {path.suffix or 'none'!r}, not one of "
            f"{', '.join(RECORD_SUFFIXES)}"
        )
    if not path.parent.is_dir():
        raise UsageError(f"FILE: {str(path)!r} is in {str(path.parent)!r}, not a directory")
    if path.exists() and not overwrite:
        raise UsageError(f"FILE: {str(path)!r} exists (another name, or --overwrite)")


class Recording:
    """Frames of one bus written to one log file, until told to stop.

    The file is created when the recording is made (so that a caller can say it is under
    way) and closed by `run` on its way out, or by `close`.

    Parameters
    ----------
    bus : can.BusABC
        Where the frames come from (the caller opens and closes it).
    path : pathlib.Path
        The log file; its suffix chooses the format (`RECORD_SUFFIXES`).

    Attributes
    ----------
    frames : int
        Frames written so far (read from any thread).
    """

    def __init__(self, bus: can.BusABC, path: Path) -> None:
        self.bus = bus
        self.path = path
        self.frames = 0
        self._writer = can.Logger(os.fspath(path))
        self._closed = False
        # BLF and ASC number their channels (1, 2, ...); python-can takes the number from the
        # digits that end a channel name, which for a name like "test-20251" does not fit
        self._numbered = path.suffix.lower() in (".blf", ".asc")

    def run(self, stop: threading.Event, duration_s: float | None = None) -> float:
        """Write every received frame until ``stop`` is set or ``duration_s`` has passed.

        The file is flushed and closed on the way out, also when a KeyboardInterrupt (Ctrl-C,
        or SIGTERM through the CLI) ends the recording; that interrupt goes on to the caller.

        Returns
        -------
        float
            Seconds recorded.
        """
        started = time.monotonic()
        end = math.inf if duration_s is None else started + duration_s
        try:
            while not stop.is_set():
                now = time.monotonic()
                if now >= end:
                    break
                message = self.bus.recv(timeout=min(RECEIVE_POLL_S, end - now))
                if message is None:
                    continue
                if self._numbered and (channel2int(message.channel) or 0) > _MAX_CHANNEL:
                    message.channel = None  # the writer's own channel number instead
                self._writer.on_message_received(message)
                self.frames += 1
        finally:
            self.close()
        return time.monotonic() - started

    def close(self) -> None:
        """Flush and close the file (once: a second call does nothing)."""
        if not self._closed:
            self._closed = True
            self._writer.stop()


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser("record", help=HELP, description=DESCRIPTION)
    add_bus_arguments(parser, default_interface=DEFAULT_INTERFACE)
    parser.add_argument("file", metavar="FILE", help="the log file: .log, .asc, .blf or .csv")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (default: at Ctrl-C or SIGTERM)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace FILE if it exists")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    duration = args.duration
    if duration is not None and not (math.isfinite(duration) and 0 < duration <= MAX_DURATION_S):
        raise UsageError(f"--duration: {duration!r} is outside (0, {MAX_DURATION_S:g}] seconds")
    path = Path(args.file)
    check_record_path(path, overwrite=args.overwrite)
    check_bus_arguments(args)
    bus = open_bus_from(args)
    recording: Recording | None = None
    started = time.monotonic()
    seconds: float | None = None
    try:
        try:
            recording = Recording(bus, path)
        except OSError as error:
            raise UsageError(
                f"FILE: cannot create {str(path)!r}: {error.strerror or error}"
            ) from None
        print(f"accelgw record: {bus_description(args)} -> {path} (Ctrl-C stops)", flush=True)
        seconds = recording.run(threading.Event(), duration)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the way a recording is meant to end
        pass
    finally:
        if recording is not None:
            recording.close()
        bus.shutdown()
    if seconds is None:  # stopped by a signal: counted from the start
        seconds = time.monotonic() - started
    frames = 0 if recording is None else recording.frames
    print(f"accelgw record: {frames} frames in {seconds:.1f} s to {path}", flush=True)
    logger.info("recorded %d frames in %.1f s to %s", frames, seconds, path)
    return 0
