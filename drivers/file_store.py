"""A file-backed scale-factor store for the serial board's channels.

The board keeps no calibration of its own, so the gateway keeps it in a small JSON file. Every
write is atomic: the new content goes to a temporary file in the same directory, which is
flushed and fsync'ed, renamed over the old file, and the directory is fsync'ed so the rename
itself survives a power cut. A reader therefore sees either the old file or the new one, never
a mixture. Doubles are written with ``repr`` and read back bit-exact.

A write is a read-modify-write of the whole file, so writers are serialised by an exclusive
``fcntl.flock`` on a lock file next to it (``.<name>.lock``, left in place): threads and
processes (the daemon and a CLI command, say) that share the file never lose each other's
updates. Readers need no lock: the rename is atomic.

Whatever the file holds (binary data, deep nesting, numbers too large for a double, more than
:data:`MAX_FILE_BYTES`), reading it either gives calibrations or raises
:class:`drivers.errors.StoreFileError`.

File format::

    {"format": "accelgw-calibration", "version": 1,
     "channels": [{"scale": 1.0, "bias": 0.0}, ...]}     # n_channels entries, channel 0 first
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import numbers
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, SupportsFloat

from drivers.atomic import atomic_write_text
from drivers.calibration import Calibration
from drivers.errors import DriverConfigError, StoreFileError, VerificationError

__all__ = ["MAX_FILE_BYTES", "FileScaleStore"]

#: Largest calibration file read (a file of nine channels is about 500 bytes).
MAX_FILE_BYTES = 1024 * 1024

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
        with self._locked():
            if self._path.exists() and not overwrite:
                raise StoreFileError(f"{self._path}: exists; pass overwrite=True to replace it")
            self._commit(tuple(calibrations))

    def read_all(self) -> tuple[Calibration, ...]:
        """Every channel's calibration, shape (n_channels,).

        Raises
        ------
        StoreFileError
            The file cannot be read, is larger than :data:`MAX_FILE_BYTES`, is not UTF-8 JSON
            of the expected form, or holds a value outside the limits.
        """
        try:
            with self._path.open("rb") as handle:
                data = handle.read(MAX_FILE_BYTES + 1)
        except OSError as error:
            raise StoreFileError(f"{self._path}: cannot read: {error}") from error
        if len(data) > MAX_FILE_BYTES:
            raise StoreFileError(f"{self._path}: larger than {MAX_FILE_BYTES} bytes")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as error:
            raise StoreFileError(f"{self._path}: not UTF-8 text: {error}") from None
        try:
            document = json.loads(text)
        except RecursionError:
            raise StoreFileError(f"{self._path}: not valid JSON: nested too deeply") from None
        except ValueError as error:  # JSONDecodeError, and integers of over 4300 digits
            raise StoreFileError(f"{self._path}: not valid JSON: {error}") from None
        return self._parse(document)

    def read(self, channel: int) -> Calibration:
        """One channel's calibration."""
        self._check_channel(channel)
        return self.read_all()[channel]

    def write(
        self, channel: int, *, scale: SupportsFloat | None = None, bias: SupportsFloat | None = None
    ) -> Calibration:
        """Change one channel, atomically; verify by reading the file back.

        ``scale`` and ``bias`` may be any real number (``int``, ``float``, ``numpy.float32``,
        ``numpy.int64``, ``fractions.Fraction``, ...); ``bool`` is refused. The read, the
        change and the write happen under the store's file lock.
        """
        self._check_channel(channel)
        new_scale = None if scale is None else _number("scale", scale)
        new_bias = None if bias is None else _number("bias", bias)
        with self._locked():
            current = list(self.read_all())
            new = Calibration(
                current[channel].scale if new_scale is None else new_scale,
                current[channel].bias if new_bias is None else new_bias,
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
    @property
    def lock_path(self) -> Path:
        """The lock file that serialises writers (next to the calibration file)."""
        target = Path(os.path.realpath(self._path))  # one lock per file, whatever the link
        return target.with_name(f".{target.name}.lock")

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        """Hold the exclusive lock on :attr:`lock_path` (blocks until the other writer is done).

        ``flock`` locks belong to the open file description, so two threads of one process
        exclude each other just as two processes do.
        """
        lock_path = self.lock_path
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError as error:
            raise StoreFileError(f"{lock_path}: cannot open the lock file: {error}") from error
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
            except OSError as error:
                raise StoreFileError(f"{lock_path}: cannot lock: {error}") from error
            yield
        finally:
            os.close(fd)  # releases the lock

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
                    _number(f"channel {channel} scale", entry.get("scale")),
                    _number(f"channel {channel} bias", entry.get("bias")),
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
    """``value`` as a float: any ``numbers.Real`` (numpy scalars included) except bool.

    ``numpy.bool_`` is not a ``numbers.Real``, so it is refused with bool.

    A number too large for a double becomes infinity, which the limit check then refuses.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DriverConfigError(f"{field}: expected a real number, got {_short(value)}")
    try:
        return float(value)
    except OverflowError:
        return -math.inf if value < 0 else math.inf


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:37]}..."
