"""The stop flag the SYNC thread sleeps on: Event's semantics for is_set, set and wait."""

from __future__ import annotations

import threading
import time

from drivers.stop_signal import StopSignal

#: Generous: a loaded machine may be slow to run the woken thread.
DEADLINE_S = 30.0


def test_wait_times_out_unset_after_at_least_its_timeout() -> None:
    signal = StopSignal()
    started = time.monotonic()
    assert signal.wait(0.02) is False
    assert time.monotonic() - started >= 0.02
    assert signal.wait(0.0) is False
    assert not signal.is_set()


def test_set_wakes_every_waiter_at_once_and_stays_set() -> None:
    signal = StopSignal()
    woken: list[bool] = []
    waiting = threading.Barrier(4)

    def sleeper() -> None:
        waiting.wait(DEADLINE_S)
        woken.append(signal.wait(DEADLINE_S))

    threads = [threading.Thread(target=sleeper) for _ in range(3)]
    for thread in threads:
        thread.start()
    waiting.wait(DEADLINE_S)
    started = time.monotonic()
    signal.set()
    signal.set()  # a second set changes nothing
    for thread in threads:
        thread.join(DEADLINE_S)
    assert woken == [True, True, True]
    assert time.monotonic() - started < DEADLINE_S  # woken, not timed out
    assert signal.is_set() and signal.wait(0.0) is True and signal.wait(DEADLINE_S) is True
