"""A simulated serial acquisition board writing protocol frames to a pseudo-terminal.

The board owns both ends of a pty: it writes frames to the master side and a reader opens the
slave side by name (:attr:`SimulatedBoard.port_name`) exactly as it would open a USB-serial
adapter. Its values come from a supplied stream; faults can be injected on the wire.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import struct
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

from drivers.errors import DriverConfigError, SourceStateError
from drivers.lifecycle import Lifecycle
from drivers.serial_protocol import N_CHANNELS, encode_frame

__all__ = ["RawStream", "SentFrame", "SimulatedBoard"]

logger = logging.getLogger(__name__)

_WIRE_VALUES = struct.Struct(f"<{N_CHANNELS}f")

#: Values for one frame: a callable of the frame index or an iterator of 9-value rows.
RawStream = Callable[[int], Sequence[float]] | Iterable[Sequence[float]]


@dataclass(frozen=True, slots=True)
class SentFrame:
    """What the board put on the wire for one sequence number."""

    seq: int
    raw: tuple[float, ...]
    valid: int
    intact: bool


class SimulatedBoard(Lifecycle):
    """Frames at a fixed rate on a pty.

    Open the reader on :attr:`port_name` before :meth:`start`: opening a serial port flushes
    whatever the board wrote before.

    Parameters
    ----------
    stream : callable or iterable
        ``stream(k)`` or the k-th item of an iterable: the nine raw values of frame k. The
        board stops sending when an iterable is exhausted.
    rate_hz : float
        Frame rate.
    valid : callable, optional
        ``valid(k)`` gives the status bit mask of frame k (all valid when omitted).
    history : int
        How many sent frames :attr:`sent` remembers.
    """

    def __init__(
        self,
        stream: RawStream,
        rate_hz: float = 200.0,
        *,
        valid: Callable[[int], int] | None = None,
        history: int = 100_000,
    ) -> None:
        if not 0.0 < rate_hz <= 10_000.0:
            raise DriverConfigError(f"rate_hz: value {rate_hz!r} outside (0, 10000]")
        if history < 0:
            raise DriverConfigError(f"history: value {history!r} must be >= 0")
        self._values: Callable[[int], Sequence[float] | None]
        if callable(stream):
            fn = stream
            self._values = lambda k: fn(k)
        else:
            it: Iterator[Sequence[float]] = iter(stream)
            self._values = lambda k: next(it, None)
        self._valid = valid
        self._period = 1.0 / rate_hz
        self._lock = threading.Lock()
        self._sent: deque[SentFrame] = deque(maxlen=history)
        self._seq = 0
        self._frame_index = 0
        self._corrupt_next = 0
        self._skip_next = 0
        self._repeat_next = 0
        self._garbage: bytearray = bytearray()
        self._overruns = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._finished = threading.Event()
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master = master
        self._slave = slave
        self.port_name = os.ttyname(slave)
        self._closed = False

    # ---------------------------------------------------------------- life cycle
    def start(self) -> SimulatedBoard:
        """Start sending in a background thread."""
        if self._closed:
            raise SourceStateError("simulated board is closed")
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="simulated-board", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and close both ends of the pty. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def wait_finished(self, timeout: float) -> bool:
        """Wait until an iterable stream is exhausted; True if it was."""
        return self._finished.wait(timeout)

    # ---------------------------------------------------------------- fault knobs
    def inject(
        self, data: bytes = b"", *, skip: int = 0, corrupt: int = 0, repeat: int = 0
    ) -> None:
        """Faults on the wire, applied atomically from the next frame on.

        Parameters
        ----------
        data : bytes
            Written before the next frame (garbage, a truncated frame, ...).
        skip : int
            The next ``skip`` sequence numbers are consumed without sending (a sequence gap).
        corrupt : int
            The ``corrupt`` frames after the skipped ones get one flipped bit (CRC failure).
        repeat : int
            The next ``repeat`` frames that go out intact are each sent twice in a row.
        """
        for name, count in (("skip", skip), ("corrupt", corrupt), ("repeat", repeat)):
            if isinstance(count, bool) or not isinstance(count, int) or count < 0:
                raise DriverConfigError(f"{name}: value {count!r} must be an integer >= 0")
        with self._lock:
            self._garbage += data
            self._skip_next += skip
            self._corrupt_next += corrupt
            self._repeat_next += repeat

    # ---------------------------------------------------------------- observation
    @property
    def sent(self) -> tuple[SentFrame, ...]:
        """Frames put on the wire so far (bounded by ``history``), oldest first."""
        with self._lock:
            return tuple(self._sent)

    @property
    def overruns(self) -> int:
        """Bytes dropped because the pty was full (nobody reading)."""
        return self._overruns

    # ---------------------------------------------------------------- internals
    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            delay = next_t - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                break
            next_t += self._period
            if time.monotonic() - next_t > 10 * self._period:  # fell far behind: do not burst
                next_t = time.monotonic() + self._period
            if not self._send_one():
                self._finished.set()
                break

    def _send_one(self) -> bool:
        k = self._frame_index
        values = self._values(k)
        if values is None:
            return False
        self._frame_index += 1
        mask = self._valid(k) if self._valid is not None else (1 << N_CHANNELS) - 1
        frame = bytearray(encode_frame(self._seq, values, mask))
        raw = _WIRE_VALUES.unpack_from(frame, 7)  # the float32 values as on the wire
        with self._lock:
            prefix = bytes(self._garbage)
            self._garbage.clear()
            skip = self._skip_next > 0
            if skip:
                self._skip_next -= 1
            corrupt = not skip and self._corrupt_next > 0
            if corrupt:
                self._corrupt_next -= 1
                frame[3 + (k % 40)] ^= 1 << (k % 8)  # a bit after the length byte
            repeat = not (skip or corrupt) and self._repeat_next > 0
            if repeat:
                self._repeat_next -= 1
            self._sent.append(SentFrame(self._seq, tuple(raw), mask, intact=not (skip or corrupt)))
        self._seq = (self._seq + 1) & 0xFFFF
        self._write(prefix + (b"" if skip else bytes(frame) * (2 if repeat else 1)))
        return True

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                written = os.write(self._master, view)
            except BlockingIOError:
                self._overruns += len(view)
                return
            except OSError as error:
                if error.errno in (errno.EIO, errno.EBADF):
                    return
                raise
            view = view[written:]
