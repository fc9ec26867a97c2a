"""A stop flag that a thread sleeps on between two jobs, and is woken from at once.

The CANopen source's SYNC thread sleeps once per SYNC cycle, hundreds of times a second.
`threading.Event.wait` allocates a lock and goes through a `threading.Condition` on every
call; `StopSignal.wait` sleeps on one lock that is held until the signal is set, which costs
the sleeping thread about a fifth less CPU per sleep on the project's 2-core VM (8.8 against
11 us for a 0.5 ms sleep; the command is in docs/benchmarks.md, "The gateway cycle, part by
part").
"""

from __future__ import annotations

import threading

__all__ = ["StopSignal"]


class StopSignal:
    """``is_set``, ``set`` and ``wait(timeout)`` of `threading.Event`, for stop flags only.

    Once set it stays set (no ``clear``). Safe across threads; any number of threads may wait.
    """

    def __init__(self) -> None:
        self._gate = threading.Lock()
        self._gate.acquire()  # held until set: a waiter blocks on it
        self._set = False
        self._setting = threading.Lock()

    def is_set(self) -> bool:
        """Whether `set` was called."""
        return self._set

    def set(self) -> None:
        """Set the flag and wake every waiting thread (safe to call again)."""
        with self._setting:
            if self._set:
                return
            self._set = True
            self._gate.release()

    def wait(self, timeout: float) -> bool:
        """Sleep until the flag is set or ``timeout`` seconds (>= 0) have passed; is it set?"""
        if self._gate.acquire(timeout=timeout):
            self._gate.release()  # open again for every other waiter
            return True
        return self._set
