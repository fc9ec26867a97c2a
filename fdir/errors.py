"""Exceptions of the fdir package.

Every error names the field, the value and the limit that was broken::

    FdirError
     +-- GeometryError (also ValueError)      bad layout: zero axis, rank < 3, duplicate label
     +-- UnknownPresetError (also KeyError)   a preset name that does not exist
     +-- ConfigurationError (also ValueError) bad option given to an fdir object
"""

from __future__ import annotations


class FdirError(Exception):
    """Base class of every error raised by fdir."""


class GeometryError(FdirError, ValueError):
    """A sensor layout that cannot be used: the message names the sensor."""


class UnknownPresetError(FdirError, KeyError):
    """A preset name that is not in the preset table."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ConfigurationError(FdirError, ValueError):
    """An option of an fdir object outside its admissible range."""
