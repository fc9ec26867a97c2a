"""Opening a python-can bus, and bringing an interface back after receive errors.

Both are the sources' and the tools' way to a bus: explicit arguments only (python-can's
configuration files and environment variables are never read), and one refusal naming the
interface and the channel when the bus cannot be opened.
"""

from __future__ import annotations

from typing import Any

import can

from drivers.errors import DeviceError, DriverConfigError

__all__ = ["open_bus", "recover_interface"]


def open_bus(interface: str, channel: str, **kwargs: Any) -> can.BusABC:
    """A python-can bus from explicit arguments only (no python-can config files or env vars)."""
    if not interface:
        raise DriverConfigError("interface: empty (socketcan, slcan, virtual, ...)")
    try:
        bus: can.BusABC = can.Bus(
            interface=interface, channel=channel, ignore_config=True, **kwargs
        )
    except (can.CanError, ValueError, OSError, ImportError) as error:
        raise DeviceError(f"CAN interface {interface!r} channel {channel!r}: {error}") from error
    return bus


def recover_interface(bus: can.BusABC) -> None:
    """The default way to bring an interface back after repeated receive errors.

    Calls the bus's ``recover()`` when it has one (the slcan bus of
    :func:`drivers.slcan.open_slcan_bus`: flush, then reopen the port), else its ``flush()``
    when it has one (python-can's slcan and serial buses: drop the half-read input that keeps
    failing), else does nothing (socketcan recovers in the kernel).
    """
    for name in ("recover", "flush"):
        method = getattr(bus, name, None)
        if callable(method):
            method()
            return
