"""accelgw dbc: the gateway's CAN database (``accelgw.dbc``) and its cantools codec.

Modules: `dbc.codec` (`Codec`: strict encoding, checked decoding, frame IDs and value tables
read from the DBC; `canopen_conflict`), `dbc.errors` (the exception tree). The messages and
signals are documented in docs/messages.md.
"""

from dbc.codec import (
    DEFAULT_DBC,
    DIAGNOSIS,
    FORCE,
    HEALTH,
    SCALE_EVENT,
    Codec,
    SignalValue,
    canopen_conflict,
)
from dbc.errors import DatabaseError, DbcError, DecodeError, EncodeError, UnknownMessageError

__all__ = [
    "DEFAULT_DBC",
    "DIAGNOSIS",
    "FORCE",
    "HEALTH",
    "SCALE_EVENT",
    "Codec",
    "DatabaseError",
    "DbcError",
    "DecodeError",
    "EncodeError",
    "SignalValue",
    "UnknownMessageError",
    "canopen_conflict",
]
