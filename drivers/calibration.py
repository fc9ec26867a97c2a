"""Calibration records and the interface every scale-factor store offers."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, SupportsFloat

__all__ = ["Calibration", "ScaleStore"]


@dataclass(frozen=True, slots=True)
class Calibration:
    """The calibration a device (or a calibration file) holds for one channel.

    Attributes
    ----------
    scale : float
        Scale factor ``K`` in raw units per m/s^2 (raw output ``f = K h.a + b``).
    bias : float
        Bias ``b`` in raw units.
    """

    scale: float
    bias: float


class ScaleStore(Protocol):
    """Where the scale factors of the channels live (device dictionaries or a file).

    Channels are numbered 0..n_channels-1 in the order of the source's samples.
    """

    @property
    def n_channels(self) -> int:
        """Number of channels the store covers."""
        ...

    def read(self, channel: int) -> Calibration:
        """The stored calibration of one channel."""
        ...

    def read_all(self) -> tuple[Calibration, ...]:
        """The stored calibration of every channel, shape (n_channels,)."""
        ...

    def write(
        self, channel: int, *, scale: SupportsFloat | None = None, bias: SupportsFloat | None = None
    ) -> Calibration:
        """Write, verify by read-back and make persistent; return what is now stored.

        Raises instead of returning when any step fails: a value is never reported as written
        unless it was read back equal and stored.
        """
        ...
