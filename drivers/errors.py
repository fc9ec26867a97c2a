"""The drivers' exception tree.

Every error a driver raises on purpose derives from :class:`DriverError`, and each also derives
from the matching built-in so that generic handlers keep working::

    DriverError (Exception)
     +-- DriverConfigError (DriverError, ValueError)
     |      a bad argument or configuration value; the message names the field, the value and
     |      the limit
     +-- DeviceError (DriverError)
     |    +-- SdoAbortError (DeviceError)
     |    |      the node aborted an SDO transfer; carries the node, index, sub-index, the abort
     |    |      code and its meaning (CiA 301 table)
     |    +-- DeviceTimeoutError (DeviceError, TimeoutError)
     |    |      no answer after the bounded retries
     |    +-- VerificationError (DeviceError)
     |           a value read back after a write differs from the value written
     +-- StoreFileError (DriverError, OSError)
     |      a calibration file that cannot be read, parsed or written
     +-- SourceStateError (DriverError, RuntimeError)
            an operation that the source's present state does not allow (closed, not started)

Bad frames on a bus or bytes on a serial line are never raised: the drivers count them and
carry on. Errors re-raised from python-can, canopen or pyserial keep their cause
(``raise ... from error``).
"""

from __future__ import annotations

__all__ = [
    "DeviceError",
    "DeviceTimeoutError",
    "DriverConfigError",
    "DriverError",
    "SdoAbortError",
    "SourceStateError",
    "StoreFileError",
    "VerificationError",
]


class DriverError(Exception):
    """Base of every error raised on purpose by the drivers package."""


class DriverConfigError(DriverError, ValueError):
    """A bad argument: the message names the field, the value and the limit."""


class DeviceError(DriverError):
    """A device refused an operation or did not complete it."""


class SdoAbortError(DeviceError):
    """The node aborted an SDO transfer.

    Parameters
    ----------
    node_id : int
        Node that aborted.
    index, subindex : int
        Object the transfer addressed.
    code : int
        The 32-bit SDO abort code (CiA 301, table 22).
    meaning : str
        The code's text ("Value range of parameter exceeded", ...), or "unknown abort code".
    operation : str
        What the driver was doing ("read", "write scale", "store", ...).
    detail : str
        What had already been done before this step (empty when nothing).
    """

    def __init__(
        self,
        node_id: int,
        index: int,
        subindex: int,
        code: int,
        meaning: str,
        operation: str,
        detail: str = "",
    ) -> None:
        self.node_id = node_id
        self.index = index
        self.subindex = subindex
        self.code = code
        self.meaning = meaning
        self.operation = operation
        self.detail = detail
        suffix = f"; {detail}" if detail else ""
        super().__init__(
            f"node {node_id}: SDO {operation} of 0x{index:04X}:{subindex:02X} aborted with "
            f"code 0x{code:08X} ({meaning}){suffix}"
        )


class DeviceTimeoutError(DeviceError, TimeoutError):
    """No answer from the device within the bounded timeouts and retries."""


class VerificationError(DeviceError):
    """A value read back after a write differs from what was written."""


class StoreFileError(DriverError, OSError):
    """A calibration file that cannot be read, parsed or written."""


class SourceStateError(DriverError, RuntimeError):
    """An operation not allowed in the source's present state."""
