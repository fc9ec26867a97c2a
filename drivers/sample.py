"""The record every channel source delivers: one nine-channel sample per cycle."""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.errors import DriverConfigError

__all__ = ["Sample"]


@dataclass(frozen=True, slots=True)
class Sample:
    """One cycle of raw outputs from all channels.

    Attributes
    ----------
    t : float
        Time of the cycle in seconds, on the source's monotonic clock: the moment the SYNC was
        sent or seen (CANopen) or the frame was received (serial board).
    raw : tuple of float, shape (n,)
        Raw output of each channel in device units, bit-exact to the float32 the device sent.
        NaN where the channel is absent.
    present : tuple of bool, shape (n,)
        True where the channel delivered a valid value in time for this cycle.
    seq : int
        Cycle number: SYNC cycles counted by the CANopen source, or the board's 16-bit frame
        sequence number.
    status : tuple of int, shape (n,) or ()
        Device status bits per channel (0 when absent); empty when the source has none.
    """

    t: float
    raw: tuple[float, ...]
    present: tuple[bool, ...]
    seq: int = 0
    status: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.raw)
        if len(self.present) != n:
            raise DriverConfigError(
                f"Sample.present: expected {n} flags (one per raw value), got {len(self.present)}"
            )
        if self.status and len(self.status) != n:
            raise DriverConfigError(
                f"Sample.status: expected {n} values or none, got {len(self.status)}"
            )
        for i, (value, ok) in enumerate(zip(self.raw, self.present, strict=True)):
            if ok and not math.isfinite(value):
                raise DriverConfigError(
                    f"Sample.raw[{i}]: value {value!r} is marked present but is not finite"
                )

    @classmethod
    def unchecked(
        cls,
        t: float,
        raw: tuple[float, ...],
        present: tuple[bool, ...],
        seq: int,
        status: tuple[int, ...],
    ) -> Sample:
        """A sample built without the checks of ``__post_init__``.

        For a source whose samples are consistent by construction (the cycle assembly files
        a value only when it is finite, with its flag, in tuples of one length), where the
        checks would repeat, once per cycle, what was decided frame by frame. Any other
        caller uses the constructor.
        """
        sample = object.__new__(cls)
        # a frozen dataclass sets its fields this way in its own __init__
        setattr_ = object.__setattr__
        setattr_(sample, "t", t)
        setattr_(sample, "raw", raw)
        setattr_(sample, "present", present)
        setattr_(sample, "seq", seq)
        setattr_(sample, "status", status)
        return sample

    @property
    def n(self) -> int:
        """Number of channels."""
        return len(self.raw)

    @property
    def complete(self) -> bool:
        """True when every channel is present."""
        return all(self.present)
