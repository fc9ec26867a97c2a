"""A file-backed scale-factor store for the serial board's channels.

The board keeps no calibration of its own, so the gateway keeps it in a small JSON file. Every
write is atomic: the new content goes to a temporary file in the same directory, which is
flushed and fsync'ed, renamed over the old file, and the directory is fsync'ed so the rename
itself survives a power cut. A reader therefore sees either the old file or the new one, never
a mixture. Doubles are written with ``repr`` and read back bit-exact.

File format::

    {"format": "accelgw-calibration", "version": 1,
     "channels": [{"scale": 1.0, "bias": 0.0}, ...]}     # n_channels entries, channel 0 first
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from drivers.atomic import atomic_write_text
from drivers.calibration import Calibration
from drivers.errors import DriverConfigError, StoreFileError, VerificationError

__all__ = ["FileScaleStore"]

_FORMAT = "accelgw-calibration"
_VERSION = 1


class FileScaleStore:
    """Scale factors and biases of n channels in one JSON file.

    Parameters
    ----------
    path : path-like
        The calibration file.
    n_channels : int
        Channels the file must hold.
    scale_limits, bias_limits : (float, float)
        Admissible ranges; writes outside them are refused, files outside them are rejected.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        n_channels: int = 9,
        *,
        scale_limits: tuple[float, float] = (1e-3, 1e3),
        bias_limits: tuple[float, float] = (-100.0, 100.0),
    ) -> None:
        if isinstance(n_channels, bool) or not isinstance(n_channels, int) or n_channels < 1:
            raise DriverConfigError(f"n_channels: value {n_channels!r} must be an integer >= 1")
        for name, (low, high) in (("scale_limits", scale_limits), ("bias_limits", bias_limits)):
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise DriverConfigError(f"{name}: ({low!r}, {high!r}) is not a finite range")
        self._path = Path(path)
        self._n = n_channels
        self._scale_limits = scale_limits
        self._bias_limits = bias_limits

    @property
    def path(self) -> Path:
        """The calibration file."""
        return self._path

    @property
    def n_channels(self) -> int:
        """Number of channels."""
        return self._n

    def exists(self) -> bool:
        """True if the file exists."""
        return self._path.exists()

    def create(self, calibrations: Sequence[Calibration], *, overwrite: bool = False) -> None:
        """Write a whole new file (refused if it exists, unless ``overwrite``)."""
        if len(calibrations) != self._n:
            raise DriverConfigError(
                f"calibrations: expected {self._n} channels, got {len(calibrations)}"
            )
        for channel, cal in enumerate(calibrations):
            self._check(channel, cal)
        if self._path.exists() and not overwrite:
            raise StoreFileError(f"{self._path}: exists; pass overwrite=True to replace it")
        self._commit(tuple(calibrations))

    def read_all(self) -> tuple[Calibration, ...]:
        """Every channel's calibration, shape (n_channels,)."""
        try:
            text = self._path.read_text(encoding="utf-8")
        except OSError as error:
            raise StoreFileError(f"{self._path}: cannot read: {error}") from error
        try:
            document = json.loads(text)
        except json.JSONDecodeError as error:
            raise StoreFileError(f"{self._path}: not valid JSON: {error}") from error
        return self._parse(document)

    def read(self, channel: int) -> Calibration:
        """One channel's calibration."""
        self._check_channel(channel)
        return self.read_all()[channel]

    def write(
        self, channel: int, *, scale: float | None = None, bias: float | None = None
    ) -> Calibration:
        """Change one channel, atomically; verify by reading the file back."""
        self._check_channel(channel)
        current = list(self.read_all())
        new = Calibration(
            current[channel].scale if scale is None else _number("scale", scale),
            current[channel].bias if bias is None else _number("bias", bias),
        )
        self._check(channel, new)
        current[channel] = new
        self._commit(tuple(current))
        back = self.read_all()[channel]
        if back != new:
            raise VerificationError(
                f"{self._path}: channel {channel}: wrote {new}, read back {back}"
            )
        return back

    # ---------------------------------------------------------------- internals
    def _check_channel(self, channel: int) -> None:
        if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel < self._n:
            raise DriverConfigError(f"channel: value {channel!r} outside 0..{self._n - 1}")

    def _check(self, channel: int, cal: Calibration) -> None:
        for name, value, (low, high) in (
            ("scale", cal.scale, self._scale_limits),
            ("bias", cal.bias, self._bias_limits),
        ):
            if not (math.isfinite(value) and low <= value <= high):
                raise DriverConfigError(
                    f"channel {channel} {name}: value {value!r} outside [{low}, {high}]"
                )

    def _parse(self, document: Any) -> tuple[Calibration, ...]:
        where = str(self._path)
        if not isinstance(document, dict):
            raise StoreFileError(f"{where}: expected a JSON object at top level")
        if document.get("format") != _FORMAT:
            raise StoreFileError(f"{where}: format {document.get('format')!r} is not {_FORMAT!r}")
        if document.get("version") != _VERSION:
            raise StoreFileError(f"{where}: version {document.get('version')!r} is not {_VERSION}")
        channels = document.get("channels")
        if not isinstance(channels, list) or len(channels) != self._n:
            count = len(channels) if isinstance(channels, list) else channels
            raise StoreFileError(f"{where}: channels: expected {self._n} entries, got {count!r}")
        out = []
        for channel, entry in enumerate(channels):
            if not isinstance(entry, dict):
                raise StoreFileError(f"{where}: channel {channel}: expected an object")
            try:
                cal = Calibration(
                    _number("scale", entry.get("scale")), _number("bias", entry.get("bias"))
                )
                self._check(channel, cal)
            except DriverConfigError as error:
                raise StoreFileError(f"{where}: {error}") from None
            out.append(cal)
        return tuple(out)

    def _commit(self, calibrations: tuple[Calibration, ...]) -> None:
        document = {
            "format": _FORMAT,
            "version": _VERSION,
            "channels": [{"scale": c.scale, "bias": c.bias} for c in calibrations],
        }
        atomic_write_text(self._path, json.dumps(document, indent=1) + "\n")


def _number(field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DriverConfigError(f"{field}: expected a number, got {value!r}")
    return float(value)
