"""End-to-end protection of the gateway's frames: CRC-8 and a 4-bit alive counter.

Every message of ``accelgw.dbc`` carries, in the style of AUTOSAR E2E profile 2 (not claimed
conformant):

- byte 0, signal ``CRC``: CRC-8H2F over the frame ID as two bytes, low byte first (the "data
  ID": a frame of one message can never pass for another), then payload bytes 1 to 7
  (`dbc.crc`);
- the low nibble of byte 1, signal ``Counter``: an alive counter modulo 16 that the sender
  advances by one per frame of that message (the periodic frames advance once per sample).

`dbc.Codec.encode` fills the CRC; a receiver classifies each frame with `E2EChecker`::

    checker = E2EChecker(Codec())
    result = checker.check(msg.arbitration_id, msg.data)   # None: not a gateway frame
    if result.status is E2EStatus.OK: ...                  # or CORRUPTED, REPEATED, LOST

A corrupted frame (CRC wrong or wrong length) does not move the checker's counter, so the next
good frame is judged against the last good one. A counter step of ``d`` (modulo 16) is ``OK``
for 1, ``REPEATED`` for 0 and ``LOST`` with ``lost = d - 1`` for 2 to 15; 16 or more frames
lost in a row are not visible from the counter (they look like fewer, or like a repeat).
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass

from dbc.codec import Codec
from dbc.crc import frame_crc

__all__ = [
    "COUNTER_MODULUS",
    "E2ECheck",
    "E2EChecker",
    "E2EStatus",
]

logger = logging.getLogger(__name__)

#: The alive counter counts 0..15 (4 bits).
COUNTER_MODULUS = 16


class E2EStatus(enum.Enum):
    """How a received frame relates to the last good one of its message."""

    OK = "ok"  #: CRC right, counter one step on (or the first frame of the message)
    CORRUPTED = "corrupted"  #: CRC wrong or wrong length: do not use the frame
    REPEATED = "repeated"  #: CRC right, counter unchanged: the same frame again (stale)
    LOST = "lost"  #: CRC right, counter jumped: ``lost`` frames are missing before this one


@dataclass(frozen=True)
class E2ECheck:
    """The verdict on one frame.

    Attributes
    ----------
    message : str
        The message name from the DBC.
    status : E2EStatus
        The classification.
    lost : int
        Frames missing between the last good frame and this one (LOST only, else 0).
    counter : int or None
        The frame's alive counter (None for a frame too short to hold one).
    """

    message: str
    status: E2EStatus
    lost: int = 0
    counter: int | None = None

    @property
    def usable(self) -> bool:
        """True when the payload may be used: CRC right and not a repeat (OK or LOST)."""
        return self.status in (E2EStatus.OK, E2EStatus.LOST)


class E2EChecker:
    """Classifies received gateway frames as ok, corrupted, repeated or lost(n), per message.

    Parameters
    ----------
    codec : dbc.Codec
        The database: which frame IDs are protected, their names and lengths.

    Attributes
    ----------
    counts : dict of str to dict of E2EStatus to int
        Frames seen per message and status.
    lost_frames : dict of str to int
        Frames missing per message (the sum of ``lost`` over its LOST verdicts).
    """

    def __init__(self, codec: Codec) -> None:
        self._messages: dict[int, tuple[str, int, bool]] = {}
        for name in codec.names:
            if codec.is_protected(name):
                message = codec.message(name)
                self._messages[int(message.frame_id)] = (
                    name,
                    int(message.length),
                    bool(message.is_extended_frame),
                )
        self._last: dict[str, int] = {}
        self.counts: dict[str, dict[E2EStatus, int]] = {
            name: dict.fromkeys(E2EStatus, 0) for name, _, _ in self._messages.values()
        }
        self.lost_frames: dict[str, int] = {name: 0 for name, _, _ in self._messages.values()}

    def reset(self) -> None:
        """Forget the last counters (after a pause: the next frame of each message is OK)."""
        self._last.clear()

    def check(self, frame_id: int, data: bytes | bytearray) -> E2ECheck | None:
        """Classify one received frame.

        Parameters
        ----------
        frame_id : int
            The frame's CAN identifier.
        data : bytes
            Its payload.

        Returns
        -------
        E2ECheck or None
            The verdict; None when the frame ID is not a protected message of the database
            (the CANopen nodes' traffic, for example).
        """
        known = self._messages.get(frame_id)
        if known is None:
            return None
        name, length, extended = known
        payload = bytes(data)
        if len(payload) != length or len(payload) < 2:
            return self._count(E2ECheck(name, E2EStatus.CORRUPTED))
        counter = payload[1] & 0x0F
        if payload[0] != frame_crc(frame_id, payload, extended):
            return self._count(E2ECheck(name, E2EStatus.CORRUPTED, counter=counter))
        last = self._last.get(name)
        self._last[name] = counter
        if last is None:
            return self._count(E2ECheck(name, E2EStatus.OK, counter=counter))
        step = (counter - last) % COUNTER_MODULUS
        if step == 1:
            return self._count(E2ECheck(name, E2EStatus.OK, counter=counter))
        if step == 0:
            return self._count(E2ECheck(name, E2EStatus.REPEATED, counter=counter))
        return self._count(E2ECheck(name, E2EStatus.LOST, lost=step - 1, counter=counter))

    def summary(self) -> dict[str, dict[str, int]]:
        """Per message: frames ``ok``, ``corrupted``, ``repeated``, ``lost`` (verdicts) and
        ``lost_frames`` (frames missing), as plain numbers for a report or JSON."""
        return {
            name: {
                **{status.value: count for status, count in counts.items()},
                "lost_frames": self.lost_frames[name],
            }
            for name, counts in self.counts.items()
        }

    def _count(self, result: E2ECheck) -> E2ECheck:
        self.counts[result.message][result.status] += 1
        self.lost_frames[result.message] += result.lost
        if result.status is not E2EStatus.OK:
            logger.debug("%s: %s (lost %d)", result.message, result.status.value, result.lost)
        return result
