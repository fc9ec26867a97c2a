"""The dbc package's exception tree.

Every error the codec raises on purpose derives from :class:`DbcError` and from the matching
built-in, so that generic handlers keep working::

    DbcError (Exception)
     +-- DatabaseError (DbcError, ValueError)
     |      a DBC file that cannot be read or parsed, or that breaks a rule of the gateway's bus
     |      (a frame ID in the CANopen ranges, a frame longer than classic CAN allows)
     +-- UnknownMessageError (DbcError, LookupError)
     |      a message name or frame ID that the database does not hold
     +-- EncodeError (DbcError, ValueError)
     |      values that cannot be encoded: a missing or unknown signal, a value outside its
     |      limits, a name not in its value table; the message names the signal, the message,
     |      the value and the limit
     +-- DecodeError (DbcError, ValueError)
            data that cannot be decoded (wrong length)
             +-- DecodeValueError (DecodeError)
                    a decoded value that encoding would refuse: outside the signal's limits
                    and not a code of its value table, or a float that is not finite where
                    the signal has limits; the message names the frame, the signal, the value
                    and the limit

Errors re-raised from cantools keep their cause (``raise ... from error``).
"""

from __future__ import annotations

__all__ = [
    "DatabaseError",
    "DbcError",
    "DecodeError",
    "DecodeValueError",
    "EncodeError",
    "UnknownMessageError",
]


class DbcError(Exception):
    """Base of every error raised on purpose by the dbc package."""


class DatabaseError(DbcError, ValueError):
    """A DBC file that cannot be loaded or that breaks a rule of the gateway's bus."""


class UnknownMessageError(DbcError, LookupError):
    """A message name or frame ID not in the database."""


class EncodeError(DbcError, ValueError):
    """Values that cannot be encoded as the named message."""


class DecodeError(DbcError, ValueError):
    """Data that cannot be decoded as the message of its frame ID."""


class DecodeValueError(DecodeError):
    """A decoded signal value outside what its DBC allows (limits, value table, finiteness)."""
