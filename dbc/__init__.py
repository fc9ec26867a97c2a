"""accelgw dbc: the gateway's CAN database (``accelgw.dbc``), its cantools codec, E2E checks.

Modules: `dbc.codec` (`Codec`: strict encoding with the E2E CRC filled in, decoding checked
as strictly, frame IDs and value tables read from the DBC; `canopen_conflict`), `dbc.crc`
(CRC-8H2F over the data ID and payload), `dbc.e2e` (the alive counter and `E2EChecker`, which
classifies received frames), `dbc.doc`
(the signal reference of docs/messages.md, generated from the DBC), `dbc.bench` (the codec's
micro-benchmark), `dbc.errors` (the exception tree). The messages and signals are
documented in docs/messages.md.
"""

from dbc.codec import (
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    DEFAULT_DBC,
    DIAGNOSIS,
    FORCE,
    FORCE_AXES,
    HEALTH,
    SCALE_EVENT,
    SCALE_OLD,
    Codec,
    SignalValue,
    canopen_conflict,
)
from dbc.crc import crc8h2f, frame_crc
from dbc.e2e import E2ECheck, E2EChecker, E2EStatus
from dbc.errors import (
    DatabaseError,
    DbcError,
    DecodeError,
    DecodeValueError,
    EncodeError,
    UnknownMessageError,
)

__all__ = [
    "COUNTER_SIGNAL",
    "CRC_SIGNAL",
    "DEFAULT_DBC",
    "DIAGNOSIS",
    "FORCE",
    "FORCE_AXES",
    "HEALTH",
    "SCALE_EVENT",
    "SCALE_OLD",
    "Codec",
    "DatabaseError",
    "DbcError",
    "DecodeError",
    "DecodeValueError",
    "E2ECheck",
    "E2EChecker",
    "E2EStatus",
    "EncodeError",
    "SignalValue",
    "UnknownMessageError",
    "canopen_conflict",
    "crc8h2f",
    "frame_crc",
]
