"""The sources' base: one bounded drop-oldest queue, one read(timeout), one counters shape."""

from __future__ import annotations

import threading
import time

import pytest

from drivers.canopen_counters import CanopenCounters
from drivers.errors import DriverConfigError
from drivers.sample import Sample
from drivers.serial_source import SerialCounters
from drivers.source import DropOldestQueue, SampleSource, SourceCounters

#: Generous: the machine running the tests may have every core busy.
DEADLINE_S = 10.0


def _sample(seq: int) -> Sample:
    return Sample(t=float(seq), raw=(float(seq),), present=(True,), seq=seq)


class _PushedSource(SampleSource):
    """A source whose samples are pushed by the test, as a driver's thread would."""

    def __init__(self, bound: int) -> None:
        super().__init__(queue_bound=bound, queue_field="bound")

    def push(self, seq: int) -> None:
        self._queue_sample(_sample(seq))

    def counters(self) -> SourceCounters:
        return self._queue_counters()

    def close(self) -> None:
        self._close_queue()


def test_full_queue_drops_the_oldest_and_counts_it() -> None:
    source = _PushedSource(bound=3)
    for seq in range(8):
        source.push(seq)
    got = [source.read() for _ in range(4)]
    assert [s.seq for s in got if s is not None] == [5, 6, 7]
    assert got[3] is None
    assert source.counters() == SourceCounters(samples=8, samples_dropped=5)


def test_no_drop_while_the_reader_keeps_up() -> None:
    source = _PushedSource(bound=2)
    for seq in range(10):
        source.push(seq)
        read = source.read(0.0)
        assert read is not None and read.seq == seq
    assert source.counters() == SourceCounters(samples=10, samples_dropped=0)


def test_none_and_zero_do_not_wait() -> None:
    source = _PushedSource(bound=4)
    start = time.monotonic()
    assert source.read() is None
    assert source.read(0.0) is None
    assert source.read(0) is None
    # Not waiting means well under any timeout a test would give; 1 s even on a busy machine.
    assert time.monotonic() - start < 1.0


def test_timeout_waits_at_least_its_length_when_nothing_comes() -> None:
    source = _PushedSource(bound=4)
    start = time.monotonic()
    assert source.read(0.05) is None
    assert time.monotonic() - start >= 0.05


def test_read_wakes_when_a_sample_arrives_from_another_thread() -> None:
    source = _PushedSource(bound=4)
    waiting = threading.Event()
    got: list[Sample | None] = []

    def reader() -> None:
        waiting.set()
        got.append(source.read(DEADLINE_S))

    thread = threading.Thread(target=reader)
    thread.start()
    assert waiting.wait(DEADLINE_S)
    source.push(42)
    thread.join(DEADLINE_S)
    assert not thread.is_alive()
    assert got[0] is not None and got[0].seq == 42


def test_close_wakes_a_waiting_reader_with_none() -> None:
    source = _PushedSource(bound=4)
    waiting = threading.Event()
    got: list[Sample | None] = []

    def reader() -> None:
        waiting.set()
        got.append(source.read(DEADLINE_S))

    thread = threading.Thread(target=reader)
    thread.start()
    assert waiting.wait(DEADLINE_S)
    source.close()
    thread.join(DEADLINE_S)
    assert not thread.is_alive()
    assert got == [None]


def test_read_after_close_drains_then_returns_none_without_waiting() -> None:
    source = _PushedSource(bound=4)
    source.push(1)
    source.push(2)
    source.close()
    first, second = source.read(), source.read(DEADLINE_S)
    assert first is not None and second is not None and (first.seq, second.seq) == (1, 2)
    start = time.monotonic()
    assert source.read(DEADLINE_S) is None
    assert time.monotonic() - start < DEADLINE_S / 2  # did not wait out the timeout


@pytest.mark.parametrize(
    ("timeout", "message"),
    [
        (-0.5, "timeout: value -0.5 must be >= 0"),
        (float("nan"), "timeout: value nan must be >= 0"),
        (float("inf"), "timeout: value inf must be >= 0 and finite"),
        ("1", "timeout: expected seconds or None, got '1'"),
        (True, "timeout: expected seconds or None, got True"),
    ],
)
def test_bad_timeouts_are_refused(timeout: object, message: str) -> None:
    source = _PushedSource(bound=4)
    with pytest.raises(DriverConfigError, match=message):
        source.read(timeout)  # type: ignore[arg-type]


@pytest.mark.parametrize("bound", [0, -1, 2.5, True])
def test_bad_bound_names_the_field(bound: object) -> None:
    with pytest.raises(DriverConfigError, match=f"bound: value {bound!r} must be an integer >= 1"):
        _PushedSource(bound=bound)  # type: ignore[arg-type]


def test_drop_oldest_queue_counts_across_threads() -> None:
    queue: DropOldestQueue[int] = DropOldestQueue(5)
    writers = [
        threading.Thread(target=lambda: [queue.put(i) for i in range(1000)]) for _ in range(4)
    ]
    for writer in writers:
        writer.start()
    for writer in writers:
        writer.join(DEADLINE_S)
    assert queue.put_count == 4000
    assert queue.dropped == 4000 - 5 and len(queue) == 5


def test_both_sources_report_the_common_counters_first() -> None:
    common = [name for name in SourceCounters.__dataclass_fields__]
    assert common == ["samples", "samples_dropped"]
    for record in (CanopenCounters, SerialCounters):
        assert issubclass(record, SourceCounters)
        assert list(record.__dataclass_fields__)[:2] == common


def test_an_unchecked_sample_equals_the_checked_one() -> None:
    # the cycle assembly builds its samples this way, once per cycle
    raw, present, status = (1.5, float("nan"), -2.0), (True, False, True), (0, 0, 4)
    checked = Sample(t=3.25, raw=raw, present=present, seq=7, status=status)
    unchecked = Sample.unchecked(3.25, raw, present, 7, status)
    assert type(unchecked) is Sample
    assert repr(unchecked) == repr(checked)
    assert (unchecked.t, unchecked.raw, unchecked.present) == (3.25, raw, present)
    assert (unchecked.seq, unchecked.status) == (7, status)
    with pytest.raises(AttributeError):
        unchecked.seq = 8  # type: ignore[misc]  # frozen like every sample
