"""A nine-channel source reading the acquisition board over a serial port (pyserial).

The reader never blocks past the timeout it is given, resynchronises after any garbage (see
:class:`drivers.serial_protocol.FrameDecoder`) and counts what it rejected. It reads the port in
the caller's thread, inside :meth:`SerialSource.read` (the one of
:class:`drivers.source.SampleSource`), and keeps decoded samples in the base's bounded queue.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Protocol

import serial

from drivers.errors import DeviceError, DriverConfigError
from drivers.sample import Sample
from drivers.serial_protocol import BoardFrame, DecoderCounters, FrameDecoder
from drivers.source import SampleSource, SourceCounters

__all__ = ["SerialCounters", "SerialPort", "SerialSource"]

logger = logging.getLogger(__name__)

_NAN = float("nan")


class SerialPort(Protocol):
    """The part of ``serial.Serial`` the reader uses."""

    timeout: float | None

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class SerialCounters(SourceCounters):
    """The common counters (``samples``, ``samples_dropped``) and the decoder's.

    ``samples_dropped`` counts decoded frames dropped because the caller did not read them
    fast enough (the pending queue is bounded).

    Attributes
    ----------
    decoder : DecoderCounters
        Frames, CRC and length errors, sequence gaps, bytes discarded.
    """

    decoder: DecoderCounters


class SerialSource(SampleSource):
    """Samples from the serial board.

    Parameters
    ----------
    port : SerialPort
        An open pyserial port (``serial.Serial``, ``serial.serial_for_url(...)``) or any object
        with ``read``, ``in_waiting``, ``timeout`` and ``close``.
    poll_s : float
        Longest single wait inside the port; the reader shortens it near a deadline.
    pending : int
        Bound on decoded samples held for the caller.
    own_port : bool
        Close the port on :meth:`close`.
    """

    def __init__(
        self, port: SerialPort, *, poll_s: float = 0.02, pending: int = 1024, own_port: bool = True
    ) -> None:
        if not 0.0 < poll_s <= 1.0:
            raise DriverConfigError(f"poll_s: value {poll_s!r} outside (0, 1] s")
        super().__init__(queue_bound=pending, queue_field="pending")
        self._port = port
        self._poll = poll_s
        self._port_timeout: float | None = None
        self._decoder = FrameDecoder()
        self._own_port = own_port
        self._closed = False
        self._set_port_timeout(poll_s)

    @classmethod
    def open(cls, url: str, *, baudrate: int = 115200, **kwargs: Any) -> SerialSource:
        """Open a port by device name or pyserial URL and read from it."""
        if baudrate <= 0:
            raise DriverConfigError(f"baudrate: value {baudrate!r} must be > 0")
        try:
            port = serial.serial_for_url(url, baudrate=baudrate, timeout=0.02)
        except (serial.SerialException, ValueError) as error:
            raise DeviceError(f"serial port {url!r}: cannot open: {error}") from error
        return cls(port, **kwargs)

    def close(self) -> None:
        """Close the port (if owned). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._close_queue()
        if self._own_port:
            try:
                self._port.close()
            except (OSError, serial.SerialException) as error:
                logger.warning("closing serial port: %s", error)

    def counters(self) -> SerialCounters:
        """A snapshot of the counters."""
        common = self._queue_counters()
        return SerialCounters(common.samples, common.samples_dropped, self._decoder.counters())

    def _wait_for_sample(self, deadline: float) -> Sample | None:
        """Read the port in the caller's thread until a frame decodes or ``deadline`` passes.

        Returns by ``deadline`` (plus scheduling jitter): the port's own timeout is shortened
        near it.
        """
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return None
            wait = min(self._poll, remaining)
            if wait != self._port_timeout:  # changes only near the deadline
                self._set_port_timeout(wait)
            try:
                waiting = self._port.in_waiting
                data = self._port.read(max(1, min(waiting, 65536)))
            except (OSError, serial.SerialException) as error:
                raise DeviceError(f"serial port: read failed: {error}") from error
            if not data:
                continue
            received = time.monotonic()
            for frame in self._decoder.feed(data):
                self._queue_sample(_to_sample(frame, received))
            sample = self._samples.get_nowait()
            if sample is not None:
                return sample

    def _set_port_timeout(self, value: float) -> None:
        try:
            self._port.timeout = value
        except (OSError, ValueError, serial.SerialException) as error:
            raise DeviceError(f"serial port: cannot set timeout {value!r}: {error}") from error
        self._port_timeout = value


def _to_sample(frame: BoardFrame, t: float) -> Sample:
    raw = tuple(value if ok else _NAN for value, ok in zip(frame.raw, frame.valid, strict=True))
    return Sample(t=t, raw=raw, present=frame.valid, seq=frame.seq)
