"""slcan: CAN over a serial line (Lawicel ASCII protocol), through python-can's ``slcan`` interface.

:func:`open_slcan_bus` opens a USB-serial CAN adapter (CANable, CANtact, USBtin, ...) as a
python-can bus that :class:`drivers.canopen_source.CanopenSource` runs on unchanged.
:class:`SimulatedSlcanAdapter` is such an adapter in software: it serves the slcan protocol on
a pseudo-terminal and bridges the frames to any python-can bus (the virtual bus of the tests,
where a :class:`drivers.simulated_node.SimulatedRig` lives).

The subset of the protocol served (each command ends with CR; the reply is CR for success,
BEL for an error)::

    O / L / C          open / open listen-only / close the CAN channel
    Sn / sxxyy         bit rate (n = 0..8) / BTR registers (accepted, not used)
    V / N / F          versions "V1013" / serial number "NA123" / status flags "F00"
    Z0 / Z1            time stamps off / on (accepted, always off)
    tiiildd.. / Tiiiiiiiildd..   send a standard / extended frame (reply "z" / "Z")
    riiil / Riiiiiiiil           send a remote frame

Frames received from the bus while open are written as ``tiiildd..`` / ``Tiiiiiiiildd..``.

Line noise. python-can's slcan reader (4.6.1) collects bytes until CR or BEL, decodes them as
ASCII and only then clears its buffer: one byte that is not ASCII makes the decoding raise
before the clearing, so the same bad bytes are decoded again by every later read and the bus
never delivers a frame again. A line cut short (``t18``) raises ``IndexError`` or
``ValueError`` out of ``recv``, outside python-can's own error tree. The bus
:func:`open_slcan_bus` returns (:class:`RecoveringSlcanBus`) drops such a line and raises one
``can.CanOperationError`` for it, so the next line is read normally; and it has a ``recover()``
method, which :class:`drivers.canopen_source.CanopenSource` calls after a run of receive errors
(:func:`drivers.can_bus.recover_interface`): it drops the buffered input and, when the
port itself has failed, closes and reopens it and opens the CAN channel again.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import threading
import tty
from typing import Any

import can
from can.interfaces.slcan import slcanBus

from drivers.errors import DeviceError, DriverConfigError, SourceStateError
from drivers.lifecycle import Lifecycle

__all__ = ["SLCAN_BITRATES", "RecoveringSlcanBus", "SimulatedSlcanAdapter", "open_slcan_bus"]

logger = logging.getLogger(__name__)

#: Bit rates python-can's slcan interface can select ("S0".."S9").
SLCAN_BITRATES: tuple[int, ...] = (
    10_000,
    20_000,
    50_000,
    83_300,
    100_000,
    125_000,
    250_000,
    500_000,
    750_000,
    1_000_000,
)


class RecoveringSlcanBus(slcanBus):
    """python-can's slcan bus with a way back from line noise and a failed port.

    Attributes
    ----------
    reopens : int
        Times :meth:`recover` had to close and reopen the serial port.
    """

    reopens = 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """python-can's reading, with a bad line dropped and reported as one CanOperationError.

        Every exception leaving here is a ``can.CanError``, and no bad line is read twice.
        """
        try:
            result: tuple[can.Message | None, bool] = super()._recv_internal(timeout)
        except can.CanError as error:
            if isinstance(error.__cause__, UnicodeDecodeError):
                self._buffer.clear()  # python-can decoded before clearing: drop the line here
                raise can.CanOperationError(
                    f"slcan: line with bytes that are not ASCII dropped: {error.__cause__}"
                ) from error
            raise
        except (ValueError, IndexError) as error:  # parsed after the buffer was cleared
            raise can.CanOperationError(f"slcan: malformed line dropped: {error}") from error
        return result

    def recover(self) -> None:
        """Drop the buffered input; if the port has failed, reopen it and reopen the channel.

        Raises
        ------
        can.CanError
            The port could not be reopened (the caller tries again later).
        """
        port = self.serialPortOrig
        try:
            self.flush()  # clears the reader's buffer and the port's input
            if port.is_open:
                return
        except can.CanError as error:
            logger.debug("slcan: flush failed, reopening the port: %s", error)
        self._buffer.clear()
        with contextlib.suppress(Exception):
            port.close()
        try:
            port.open()
        except Exception as error:  # pyserial raises SerialException or OSError
            raise can.CanOperationError(f"slcan: cannot reopen {port.port}: {error}") from error
        self.reopens += 1
        self.open()  # the adapter may have closed the CAN channel with the port
        logger.info("slcan: port %s reopened", port.port)


def open_slcan_bus(
    port: str,
    bitrate: int = 500_000,
    *,
    tty_baudrate: int = 115_200,
    sleep_after_open: float = 2.0,
    **kwargs: Any,
) -> RecoveringSlcanBus:
    """A python-can ``slcan`` bus on a serial port, with :meth:`RecoveringSlcanBus.recover`.

    Parameters
    ----------
    port : str
        Serial device (``/dev/ttyACM0``) or pyserial URL.
    bitrate : int
        CAN bit rate; one of :data:`SLCAN_BITRATES`.
    tty_baudrate : int
        Serial line speed (ignored by USB CDC adapters and pseudo-terminals).
    sleep_after_open : float
        Seconds python-can waits after opening the port before the first command; real
        adapters may need the default 2 s to boot, a simulated one needs none.
    """
    if bitrate not in SLCAN_BITRATES:
        allowed = ", ".join(str(b) for b in SLCAN_BITRATES)
        raise DriverConfigError(f"bitrate: value {bitrate!r} not an slcan bit rate ({allowed})")
    if not 0.0 <= sleep_after_open <= 10.0:
        raise DriverConfigError(f"sleep_after_open: value {sleep_after_open!r} outside [0, 10] s")
    if not port:
        raise DriverConfigError("port: empty (a serial device such as /dev/ttyACM0)")
    try:
        return RecoveringSlcanBus(
            channel=port,
            bitrate=bitrate,
            tty_baudrate=tty_baudrate,
            sleep_after_open=sleep_after_open,
            **kwargs,
        )
    except (can.CanError, ValueError, OSError) as error:
        raise DeviceError(f"CAN interface 'slcan' channel {port!r}: {error}") from error


class SimulatedSlcanAdapter(Lifecycle):
    """An slcan adapter on a pseudo-terminal, bridged to a python-can bus.

    Parameters
    ----------
    bus : can.BusABC
        Where the adapter's CAN side is (closed with the adapter when ``own_bus``).
    own_bus : bool
        Shut the bus down on :meth:`close`.

    Attributes
    ----------
    port_name : str
        The pty slave to open as the adapter's serial port.
    """

    def __init__(self, bus: can.BusABC, *, own_bus: bool = False) -> None:
        self._bus = bus
        self._own_bus = own_bus
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master = master
        self._slave = slave
        self.port_name = os.ttyname(slave)
        self._open = False
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._serial_side, name="slcan-serial", daemon=True),
            threading.Thread(target=self._can_side, name="slcan-can", daemon=True),
        ]
        self.commands: list[str] = []
        self.dropped = 0
        self._closed = False
        self._started = False

    @classmethod
    def on_virtual_bus(cls, channel: str) -> SimulatedSlcanAdapter:
        """An adapter whose CAN side is virtual channel ``channel``."""
        bus = can.Bus(
            interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
        )
        return cls(bus, own_bus=True)

    def start(self) -> SimulatedSlcanAdapter:
        """Start serving."""
        if self._closed:
            raise SourceStateError("slcan adapter is closed")
        if not self._started:
            self._started = True
            for thread in self._threads:
                thread.start()
        return self

    def close(self) -> None:
        """Stop both threads, close the pty and (if owned) the bus. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(5.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self._own_bus:
            self._bus.shutdown()

    def inject(self, data: bytes) -> None:
        """Write raw bytes on the adapter's serial line (noise, a truncated line, ...)."""
        self._write(bytes(data))

    # ---------------------------------------------------------------- serial side
    def _serial_side(self) -> None:
        buffer = bytearray()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except BlockingIOError:
                continue
            except OSError as error:
                if error.errno == errno.EIO:  # nobody has the slave open right now
                    self._stop.wait(0.01)
                    continue
                return
            buffer += chunk
            while True:
                end = buffer.find(b"\r")
                if end < 0:
                    if len(buffer) > 64:  # no command is that long: drop the noise
                        buffer.clear()
                    break
                line = bytes(buffer[:end]).decode("ascii", "replace")
                del buffer[: end + 1]
                self._write(self._command(line))

    def _command(self, line: str) -> bytes:
        self.commands.append(line)
        if not line:
            return b"\r"
        head = line[0]
        try:
            if head in "OL":
                self._open = True
                return b"\r"
            if head == "C":
                self._open = False
                return b"\r"
            if head in "SsZ":
                return b"\r"
            if head == "V":
                return b"V1013\r"
            if head == "N":
                return b"NA123\r"
            if head == "F":
                return b"F00\r"
            if head in "tTrR" and self._open:
                self._send(line)
                return b"z\r" if head in "tr" else b"Z\r"
        except (ValueError, IndexError, can.CanError) as error:
            logger.debug("slcan adapter: bad command %r: %s", line, error)
        return b"\a"

    def _send(self, line: str) -> None:
        head = line[0]
        extended = head in "TR"
        width = 8 if extended else 3
        can_id = int(line[1 : 1 + width], 16)
        dlc = int(line[1 + width])
        if not 0 <= dlc <= 8:
            raise ValueError(f"DLC {dlc}")
        remote = head in "rR"
        data = b"" if remote else bytes.fromhex(line[2 + width : 2 + width + 2 * dlc])
        if not remote and len(data) != dlc:
            raise ValueError("data shorter than DLC")
        self._bus.send(
            can.Message(
                arbitration_id=can_id,
                is_extended_id=extended,
                is_remote_frame=remote,
                dlc=dlc,
                data=data,
            )
        )

    # ---------------------------------------------------------------- CAN side
    def _can_side(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._bus.recv(0.05)
            except can.CanError as error:
                logger.debug("slcan adapter: bus receive error: %s", error)
                continue
            if msg is None or not self._open or msg.is_error_frame:
                continue
            if msg.is_extended_id:
                text = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
            else:
                text = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
            if not msg.is_remote_frame:
                text += bytes(msg.data).hex().upper()
            self._write(text.encode("ascii") + b"\r")

    def _write(self, data: bytes) -> None:
        with self._write_lock:
            view = memoryview(data)
            while view:
                try:
                    written = os.write(self._master, view)
                except BlockingIOError:
                    self.dropped += 1
                    return
                except OSError:
                    return
                view = view[written:]
