"""Helpers for tests of code that uses the drivers: a leak check for buses, threads and files.

python-can's virtual buses live in a process-wide registry; a bus that is never shut down, a
notifier or a simulator thread left running, or a pty left open would make later tests see
each other's traffic. :class:`LeakCheck` takes a snapshot before a test and lists what is
still there after it.
"""

from __future__ import annotations

import gc
import logging
import os
import threading
import time

from can.interfaces import virtual

__all__ = ["LeakCheck"]


def _open_fds() -> set[int] | None:
    try:
        return {int(name) for name in os.listdir("/proc/self/fd")}
    except OSError:  # not Linux
        return None


class _Unclosed(logging.Handler):
    """Collects python-can's "... was not properly shut down" warnings (bus garbage-collected)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if "not properly shut down" in text:
            self.messages.append(text)


class LeakCheck:
    """Snapshot of virtual CAN channels, live threads and open file descriptors.

    Also catches buses that were dropped without ``shutdown()`` (python-can logs a warning
    when it collects one). Call :meth:`leaks` once, at the end.
    """

    def __init__(self) -> None:
        self._threads = set(threading.enumerate())
        self._channels = set(virtual.channels)
        self._fds = _open_fds()
        self._unclosed = _Unclosed()
        logging.getLogger("can.bus").addHandler(self._unclosed)

    def leaks(self, grace_s: float = 2.0) -> list[str]:
        """What was opened since the snapshot and is still open after up to ``grace_s``."""
        gc.collect()
        deadline = time.monotonic() + grace_s
        try:
            while True:
                found = self._find()
                if not found or time.monotonic() >= deadline:
                    return found + [f"bus dropped unclosed: {m}" for m in self._unclosed.messages]
                time.sleep(0.02)
        finally:
            logging.getLogger("can.bus").removeHandler(self._unclosed)

    def _find(self) -> list[str]:
        found = []
        for thread in threading.enumerate():
            if thread not in self._threads and thread.is_alive():
                found.append(f"thread {thread.name!r} still running")
        for channel in set(virtual.channels) - self._channels:
            found.append(f"virtual CAN channel {channel!r} still has open buses")
        if self._fds is not None:
            now = _open_fds() or set()
            extra = now - self._fds
            if extra:
                targets = []
                for fd in sorted(extra):
                    try:
                        targets.append(f"{fd}->{os.readlink(f'/proc/self/fd/{fd}')}")
                    except OSError:
                        targets.append(str(fd))
                found.append(f"file descriptors still open: {', '.join(targets)}")
        return found
