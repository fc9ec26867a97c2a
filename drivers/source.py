"""What every channel source is: ``read(timeout)`` over one bounded, drop-oldest queue.

The CANopen source fills its queue from its own threads (one sample per SYNC cycle); the
serial source fills it in the reader's thread, from the bytes it reads while the caller
waits. Both hand samples over the same way, count what the queue had to drop the same way and
report it in counters of one shape (:class:`SourceCounters`, which each source extends with
its own fields), so the gateway can take "a source" without knowing which.
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

from drivers.errors import DriverConfigError
from drivers.lifecycle import Lifecycle
from drivers.sample import Sample

__all__ = ["DropOldestQueue", "SampleSource", "SourceCounters", "check_timeout"]

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class SourceCounters:
    """The counters every source has; each source's own record adds its fields after these.

    Attributes
    ----------
    samples : int
        Samples the source put in its queue since it was made.
    samples_dropped : int
        Of those, the oldest ones dropped unread because the queue was full (the reader fell
        behind).
    """

    samples: int
    samples_dropped: int


def check_timeout(timeout: float | None) -> None:
    """Refuse a timeout that is neither None nor a finite number of seconds >= 0."""
    if timeout is None:
        return
    if isinstance(timeout, bool) or not isinstance(timeout, int | float):
        raise DriverConfigError(f"timeout: expected seconds or None, got {timeout!r}")
    if not 0.0 <= timeout < math.inf:
        raise DriverConfigError(f"timeout: value {timeout!r} must be >= 0 and finite")


class DropOldestQueue(Generic[T]):
    """A bounded FIFO, safe across threads, that makes room by dropping its oldest item.

    A producer never blocks: when the queue is full the oldest item goes and is counted, so
    a reader that falls behind gets the newest items, not stale ones.

    Parameters
    ----------
    bound : int
        Most items held at once (>= 1).
    name : str
        The parameter that set the bound, for the refusal of a bad one.
    """

    def __init__(self, bound: int, *, name: str = "bound") -> None:
        if isinstance(bound, bool) or not isinstance(bound, int) or bound < 1:
            raise DriverConfigError(f"{name}: value {bound!r} must be an integer >= 1")
        self._items: deque[T] = deque()
        self._bound = bound
        self._ready = threading.Condition(threading.Lock())
        self._put = 0
        self._dropped = 0
        self._closed = False

    @property
    def put_count(self) -> int:
        """Items put since the queue was made."""
        return self._put

    @property
    def dropped(self) -> int:
        """Items dropped unread to make room."""
        return self._dropped

    def __len__(self) -> int:
        return len(self._items)

    def put(self, item: T) -> None:
        """Append ``item``; drop (and count) the oldest when the queue is full."""
        with self._ready:
            if len(self._items) >= self._bound:
                self._items.popleft()
                self._dropped += 1
            self._items.append(item)
            self._put += 1
            self._ready.notify()

    def get_nowait(self) -> T | None:
        """The oldest item, or None when the queue is empty."""
        with self._ready:
            return self._items.popleft() if self._items else None

    def get(self, timeout: float) -> T | None:
        """The oldest item, waiting up to ``timeout`` s for one; None when none came.

        Returns None at once when the queue is (or gets) closed and is empty.
        """
        with self._ready:
            self._ready.wait_for(lambda: self._items or self._closed, timeout)
            return self._items.popleft() if self._items else None

    def close(self) -> None:
        """Wake every waiting reader; what is queued stays readable."""
        with self._ready:
            self._closed = True
            self._ready.notify_all()


class SampleSource(Lifecycle, ABC):
    """A source of :class:`~drivers.sample.Sample` records with one bounded queue.

    Subclasses put samples with :meth:`_queue_sample`, report their counters with
    :meth:`counters` (built on :meth:`_queue_counters`) and call :meth:`_close_queue` from
    their ``close``. A source that reads its device in the caller's thread overrides
    :meth:`_wait_for_sample`.

    Parameters
    ----------
    queue_bound : int
        Most samples held for the reader; the oldest is dropped (and counted) beyond it.
    queue_field : str
        The parameter that set ``queue_bound``, for the refusal of a bad one.
    """

    def __init__(self, *, queue_bound: int, queue_field: str = "queue_bound") -> None:
        self._samples: DropOldestQueue[Sample] = DropOldestQueue(queue_bound, name=queue_field)
        self._reading_closed = False

    def read(self, timeout: float | None = None) -> Sample | None:
        """The oldest unread sample, waiting up to ``timeout`` seconds for one.

        Parameters
        ----------
        timeout : float or None
            Longest wait in seconds (finite, >= 0); None or 0 does not wait.

        Returns
        -------
        Sample or None
            None when no sample came in time. After :meth:`close` the samples queued before it
            stay readable, then None comes at once, whatever the timeout (a closed source
            never makes its reader wait; one waiting when it closes gets None).

        Raises
        ------
        DriverConfigError
            For a negative, infinite or non-numeric timeout.
        """
        check_timeout(timeout)
        sample = self._samples.get_nowait()
        if sample is not None or not timeout or self._reading_closed:
            return sample
        return self._wait_for_sample(time.monotonic() + timeout)

    @abstractmethod
    def counters(self) -> SourceCounters:
        """A snapshot of the source's counters (a :class:`SourceCounters` or an extension)."""

    def _wait_for_sample(self, deadline: float) -> Sample | None:
        """Wait until ``deadline`` (monotonic clock) for a sample; the queue is empty now.

        The default waits for the source's own threads to queue one; a source that reads its
        device in the caller's thread reads it here instead.
        """
        return self._samples.get(max(0.0, deadline - time.monotonic()))

    def _queue_sample(self, sample: Sample) -> None:
        """Hand ``sample`` to the reader (dropping the oldest one when the queue is full)."""
        self._samples.put(sample)

    def _queue_counters(self) -> SourceCounters:
        """The common counters, for a subclass's :meth:`counters`."""
        return SourceCounters(self._samples.put_count, self._samples.dropped)

    def _close_queue(self) -> None:
        """No more waiting in :meth:`read`: wake a reader waiting there, return at once later."""
        self._reading_closed = True
        self._samples.close()
