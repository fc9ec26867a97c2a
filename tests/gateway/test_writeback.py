"""The write-back: policy, retries, the journal's write-ahead order, reconciliation, the worker.

A fake store plays the devices with scripted misbehaviour (timeouts, lost store answers,
refusals, lying read-backs); the simulated SDO rig plays real nodes refusing 0x2100 or 0x1010.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import canopen
import pytest

from drivers import device_profile as P
from drivers.calibration import Calibration
from drivers.errors import (
    DeviceTimeoutError,
    SdoAbortError,
    VerificationError,
)
from drivers.file_store import FileScaleStore
from drivers.sdo_store import SdoScaleStore
from drivers.simulated_node import SimulatedRig
from gateway.journal import Journal, read_journal
from gateway.writeback import (
    WriteBack,
    WriteOutcome,
    WritePolicy,
    WriteRequest,
    same_scale,
)
from tests.helpers import failing_on_leaks, poll_until

LABELS = ("S1", "S2", "S3")
FACTORY = (1.0, 1.0, 1.0)
#: Policy of most tests: no waiting between retries.
FAST = WritePolicy(retry_backoff_s=0.0)
#: Generous bound on waits for the worker thread (the machine may be busy).
DEADLINE_S = 20.0


@pytest.fixture(autouse=True)
def _no_leaks() -> Iterator[None]:
    with failing_on_leaks():
        yield


class FakeStore:
    """Three channels in memory: RAM (what a read returns) and NVM (what a store saved).

    ``script`` holds one action per coming write call: "ok", "timeout" (nothing applied),
    "lost-store" (applied and stored, answer lost), "lost-download" (applied, not stored,
    answer lost), "abort-write", "abort-store" (applied in RAM, store refused), "verify"
    (device keeps a different value). Reads fail while ``readable`` is False.
    """

    def __init__(self, n: int = 3) -> None:
        self.ram = [1.0] * n
        self.nvm = [1.0] * n
        self.script: deque[str] = deque()
        self.readable = True
        self.writes: list[tuple[int, float]] = []
        self.on_write: Callable[[int, float], None] | None = None

    @property
    def n_channels(self) -> int:
        return len(self.ram)

    def read(self, channel: int) -> Calibration:
        if not self.readable:
            raise DeviceTimeoutError(f"node {channel + 1}: SDO read scale: no valid answer")
        return Calibration(self.ram[channel], 0.0)

    def write(
        self, channel: int, *, scale: float | None = None, bias: float | None = None
    ) -> Calibration:
        assert scale is not None and bias is None
        if self.on_write is not None:
            self.on_write(channel, scale)
        self.writes.append((channel, scale))
        action = self.script.popleft() if self.script else "ok"
        node = channel + 1
        if action == "timeout":
            raise DeviceTimeoutError(f"node {node}: SDO write scale: no valid answer")
        if action == "abort-write":
            raise SdoAbortError(node, 0x2100, 0, 0x08000022, "state", "write scale")
        if action == "verify":
            self.ram[channel] = scale * 1.5
            raise VerificationError(f"node {node}: wrote scale {scale!r}, read back other")
        self.ram[channel] = scale
        if action == "abort-store":
            raise SdoAbortError(
                node,
                0x1010,
                1,
                0x08000020,
                "no store",
                "store",
                "written and verified but NOT stored",
            )
        if action == "lost-download":
            raise DeviceTimeoutError(f"node {node}: SDO read-back scale: no valid answer")
        self.nvm[channel] = scale
        if action == "lost-store":
            raise DeviceTimeoutError(f"node {node}: SDO store: no valid answer; NOT stored")
        assert action == "ok", action
        return Calibration(scale, 0.0)


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def store() -> FakeStore:
    return FakeStore()


@pytest.fixture
def journal_path(tmp_path: Path) -> Path:
    return tmp_path / "writes.jsonl"


def make(
    store: Any,
    journal_path: Path,
    policy: WritePolicy = FAST,
    clock: Callable[[], float] = time.monotonic,
    **kwargs: Any,
) -> tuple[WriteBack, Journal]:
    journal = Journal(journal_path)
    n = store.n_channels
    return (
        WriteBack(store, journal, policy, LABELS[:n], FACTORY[:n], clock=clock, **kwargs),
        journal,
    )


def records(path: Path, kind: str | None = None) -> list[dict[str, Any]]:
    contents = read_journal(path)
    assert contents.errors == [] and contents.torn_lines == 0
    return [r for r in contents.records if kind is None or r["kind"] == kind]


# ------------------------------------------------------------------------ the write path


def test_stored_write_journals_intent_before_and_result_after(
    store: FakeStore, journal_path: Path
) -> None:
    seen_at_write: list[list[str]] = []
    store.on_write = lambda channel, value: seen_at_write.append(
        [r["kind"] for r in records(journal_path)]
    )
    writeback, journal = make(store, journal_path)
    caller = {"uid": 1000, "pid": 42, "name": "scale set"}
    outcome = writeback.write_now(
        WriteRequest(1, 1.01, "operator", caller=caller, detail="bench check")
    )
    journal.close()
    assert outcome == WriteOutcome(outcome.request, "stored", 1.01, True, "", 1)
    assert seen_at_write == [["intent"]]  # on disk before the device was touched
    intent, result = records(journal_path)
    assert intent["kind"] == "intent" and result["kind"] == "result"
    assert {k: intent[k] for k in ("id", "sensor", "label", "channel", "new", "reason")} == {
        "id": 1,
        "sensor": 1,
        "label": "S2",
        "channel": 1,
        "new": 1.01,
        "reason": "operator",
    }
    assert intent["caller"] == caller and intent["forced"] is False
    assert intent["detail"] == "bench check" and intent["old"] is None
    assert {k: result[k] for k in ("id", "outcome", "device", "stored", "error", "attempts")} == {
        "id": 1,
        "outcome": "stored",
        "device": 1.01,
        "stored": True,
        "error": "",
        "attempts": 1,
    }
    assert writeback.state().accepted == {1: 1.01}


@pytest.mark.parametrize(
    ("request_", "refusal"),
    [
        (WriteRequest(1, 1.05, "operator"), r"S2: value 1\.05 is \+5\.000 % from the factory K"),
        (WriteRequest(1, 0.97, "recalibrated"), r"beyond the limit \+-2 %"),
        (WriteRequest(3, 1.0, "operator"), r"sensor: value 3 outside 0\.\.2"),
        (WriteRequest(0, float("nan"), "operator"), "S1: value nan is not a finite positive"),
        (WriteRequest(0, -1.0, "operator", forced=True), "S1: value -1.0 is not a finite positive"),
    ],
)
def test_limits_refuse_before_anything_is_sent(
    store: FakeStore, journal_path: Path, request_: WriteRequest, refusal: str
) -> None:
    writeback, journal = make(store, journal_path)
    assert writeback.check(request_) is not None
    outcome = writeback.write_now(request_)
    journal.close()
    assert outcome.outcome == "refused" and outcome.journal_id is None
    assert outcome.stored is None and math.isnan(outcome.device_value)
    assert store.writes == []
    [policy] = records(journal_path)
    assert policy["kind"] == "policy"
    assert policy["refusal"] == outcome.error
    assert re.search(refusal, outcome.error), outcome.error


def test_forced_write_passes_the_limit_and_is_journalled_as_forced(
    store: FakeStore, journal_path: Path
) -> None:
    writeback, journal = make(store, journal_path)
    outcome = writeback.write_now(WriteRequest(2, 1.2, "operator", forced=True))
    journal.close()
    assert outcome.outcome == "stored" and store.ram[2] == 1.2
    [intent] = records(journal_path, "intent")
    assert intent["forced"] is True and intent["new"] == 1.2


def test_policy_modes(store: FakeStore, journal_path: Path) -> None:
    automatic = WriteRequest(0, 1.01, "recalibrated")
    operator = WriteRequest(0, 1.01, "operator")
    applied = WriteRequest(0, 1.01, "manual")
    writeback, journal = make(store, journal_path, WritePolicy(mode="manual"))
    refusal = writeback.check(automatic)
    assert refusal is not None and "write-back policy is manual" in refusal
    assert writeback.check(operator) is None and writeback.check(applied) is None
    writeback.policy = WritePolicy(mode="off")
    for request in (automatic, operator, WriteRequest(0, 1.01, "operator", forced=True)):
        assert writeback.check(request) == "S1: write-back policy is off: no device writes"
    writeback.policy = WritePolicy(mode="auto")
    assert writeback.check(automatic) is None
    journal.close()


def test_rate_limit_applies_to_automatic_writes_per_sensor(
    store: FakeStore, journal_path: Path
) -> None:
    clock = FakeClock()
    writeback, journal = make(store, journal_path, WritePolicy(min_interval_s=60.0), clock)
    assert writeback.write_now(WriteRequest(0, 1.01, "recalibrated")).outcome == "stored"
    clock.now += 59.0
    again = writeback.write_now(WriteRequest(0, 1.011, "recalibrated"))
    assert again.outcome == "refused"
    assert "S1: rate limit: last automatic write 59.0 s ago, minimum interval 60 s" in again.error
    assert again.device_value == 1.01  # refused: the last value the journal saw
    assert writeback.write_now(WriteRequest(1, 1.01, "recalibrated")).outcome == "stored"
    assert writeback.write_now(WriteRequest(0, 1.012, "operator")).outcome == "stored"
    clock.now += 1.0
    assert writeback.write_now(WriteRequest(0, 1.013, "recalibrated")).outcome == "stored"
    journal.close()


def test_exclusions_stop_automatic_writes_and_survive_a_restart(
    store: FakeStore, journal_path: Path
) -> None:
    writeback, journal = make(store, journal_path)
    writeback.exclude(1, caller={"uid": 0, "pid": 7, "name": "exclude"})
    writeback.exclude(2)
    writeback.include(2)
    refusal = writeback.check(WriteRequest(1, 1.01, "recalibrated"))
    assert refusal == "S2: excluded by the operator: no automatic write"
    assert writeback.check(WriteRequest(1, 1.01, "operator")) is None
    assert writeback.write_now(WriteRequest(0, 1.005, "recalibrated")).outcome == "stored"
    journal.close()
    restarted, journal = make(store, journal_path)
    state = restarted.state()
    assert state.excluded == frozenset({1})
    assert state.accepted == {0: 1.005}
    journal.close()
    with pytest.raises(ValueError, match=r"sensor: value 5 outside 0\.\.2"):
        restarted.exclude(5)


def test_timeout_is_retried_as_a_whole_write(store: FakeStore, journal_path: Path) -> None:
    store.script.extend(["timeout", "ok"])
    writeback, journal = make(store, journal_path)
    outcome = writeback.write_now(WriteRequest(0, 1.01, "operator"))
    journal.close()
    assert outcome.outcome == "stored" and outcome.stored is True
    assert store.writes == [(0, 1.01), (0, 1.01)]
    [result] = records(journal_path, "result")
    assert result["attempts"] == 2


def test_lost_store_answer_is_unknown_then_settled_by_the_next_reconcile(
    store: FakeStore, journal_path: Path
) -> None:
    store.script.extend(["lost-store"] * 3)
    writeback, journal = make(store, journal_path)
    outcome = writeback.write_now(WriteRequest(0, 1.01, "operator"))
    assert outcome.outcome == "unknown" and outcome.stored is None
    assert outcome.device_value == 1.01  # it is there, as read back
    assert "storing it is unconfirmed after 3 attempt(s)" in outcome.error
    assert writeback.state().pending == {0: (1,)}
    assert writeback.state().accepted == {}  # not confirmed stored
    journal.close()
    restarted, journal = make(store, journal_path)
    found = restarted.reconcile()
    journal.close()
    assert found[0]["resolved"] == [1] and found[0]["action"] == "agree"
    assert store.writes == [(0, 1.01)] * 4  # the same idempotent write once more, now answered
    results = records(journal_path, "result")
    assert [r["outcome"] for r in results] == ["unknown", "stored"]
    assert results[1]["resolved"] == "written again at start-up"
    assert restarted.state().pending == {} and restarted.state().accepted[0] == 1.01


def test_no_answer_at_all_is_unknown_with_nan_and_the_next_write_settles_it(
    store: FakeStore, journal_path: Path
) -> None:
    writeback, journal = make(store, journal_path)
    store.script.extend(["timeout"] * 3)
    store.readable = False
    outcome = writeback.write_now(WriteRequest(0, 1.01, "operator"))
    assert outcome.outcome == "unknown" and math.isnan(outcome.device_value)
    assert "device unreadable" in outcome.error
    # still silent: the next write is refused, the open intent must be settled first
    blocked = writeback.write_now(WriteRequest(0, 1.015, "operator"))
    assert blocked.outcome == "refused"
    assert "S1: earlier write #1 is unresolved and the device does not answer" in blocked.error
    store.readable = True
    assert writeback.write_now(WriteRequest(0, 1.015, "operator")).outcome == "stored"
    journal.close()
    results = records(journal_path, "result")
    assert [(r["id"], r["outcome"]) for r in results] == [
        (1, "unknown"),
        (1, "failed"),
        (2, "stored"),
    ]
    assert results[1]["error"] == "not applied: device holds 1.0"
    assert results[1]["resolved"] == "read back before a write"


def test_lost_download_answer_with_the_value_in_place_settles_as_applied(
    store: FakeStore, journal_path: Path
) -> None:
    store.script.extend(["lost-download"] * 3)
    writeback, journal = make(store, journal_path)
    assert writeback.write_now(WriteRequest(0, 1.01, "operator")).outcome == "unknown"
    assert writeback.write_now(WriteRequest(0, 1.015, "operator")).outcome == "stored"
    journal.close()
    outcomes = [(r["id"], r["outcome"], r["stored"]) for r in records(journal_path, "result")]
    assert outcomes == [(1, "unknown", None), (1, "applied", None), (2, "stored", True)]


def test_device_refusal_is_final_and_not_retried(store: FakeStore, journal_path: Path) -> None:
    store.script.append("abort-write")
    writeback, journal = make(store, journal_path)
    outcome = writeback.write_now(WriteRequest(0, 1.01, "recalibrated"))
    journal.close()
    assert outcome.outcome == "failed" and outcome.stored is False
    assert outcome.device_value == 1.0 and len(store.writes) == 1
    assert "SDO write scale of 0x2100:00 aborted with code 0x08000022" in outcome.error
    assert writeback.state().accepted == {}


def test_refused_store_says_the_value_sits_unsaved_in_ram(
    store: FakeStore, journal_path: Path
) -> None:
    store.script.append("abort-store")
    writeback, journal = make(store, journal_path)
    outcome = writeback.write_now(WriteRequest(0, 1.01, "operator"))
    journal.close()
    assert (outcome.outcome, outcome.stored, outcome.device_value) == ("failed", False, 1.01)
    assert "written and verified but NOT stored" in outcome.error
    [result] = records(journal_path, "result")
    assert result["device"] == 1.01 and result["stored"] is False


def test_verification_error_reports_what_the_device_holds(
    store: FakeStore, journal_path: Path
) -> None:
    store.script.append("verify")
    writeback, journal = make(store, journal_path)
    outcome = writeback.write_now(WriteRequest(0, 1.01, "operator"))
    journal.close()
    assert outcome.outcome == "failed" and outcome.stored is False
    assert outcome.device_value == pytest.approx(1.515)
    assert len(store.writes) == 1


# ------------------------------------------------------------------------ reconciliation


def test_reconcile_records_agrees_adopts_or_rewrites(store: FakeStore, journal_path: Path) -> None:
    writeback, journal = make(store, journal_path)
    first = writeback.reconcile()
    assert [r["action"] for r in first] == ["recorded"] * 3
    assert writeback.write_now(WriteRequest(1, 1.01, "operator")).outcome == "stored"
    journal.close()
    store.ram[1] = 1.0  # someone reset the node behind the gateway's back
    restarted, journal = make(store, journal_path)
    found = restarted.reconcile(trust="device")
    journal.close()
    assert [(r["action"], r["agree"]) for r in found] == [
        ("agree", True),
        ("adopted", False),
        ("agree", True),
    ]
    assert found[1]["device"] == 1.0 and found[1]["journal"] == 1.01
    assert restarted.state().accepted[1] == 1.0
    store.ram[1] = 0.99
    trusting, journal = make(store, journal_path)
    found = trusting.reconcile(trust="journal")
    journal.close()
    assert (found[1]["action"], found[1]["agree"], found[1]["now"]) == ("rewritten", False, 1.0)
    assert store.ram[1] == 1.0 == store.nvm[1]
    intent = records(journal_path, "intent")[-1]
    assert intent["reason"] == "reconcile" and intent["new"] == 1.0
    with pytest.raises(ValueError, match="trust: value 'nobody' is not one of device, journal"):
        trusting.reconcile(trust="nobody")


def test_reconcile_reports_an_unreachable_device(store: FakeStore, journal_path: Path) -> None:
    store.readable = False
    writeback, journal = make(store, journal_path)
    found = writeback.reconcile()
    journal.close()
    assert [r["action"] for r in found] == ["unreachable"] * 3
    assert "no valid answer" in found[0]["error"] and found[0]["device"] is None


def test_intent_without_result_is_settled_from_the_device(
    store: FakeStore, journal_path: Path
) -> None:
    writeback, journal = make(store, journal_path)
    writeback.reconcile()
    # a crash right after each intent: one write reached the device, one did not
    for sensor, value in ((0, 1.01), (1, 1.02)):
        journal.append(
            {"kind": "intent", "id": sensor + 1, "sensor": sensor, "label": LABELS[sensor],
             "channel": sensor, "old": 1.0, "new": value, "reason": "operator", "caller": None,
             "forced": False, "detail": ""}
        )  # fmt: skip
    store.ram[0] = store.nvm[0] = 1.01
    journal.close()
    restarted, journal = make(store, journal_path)
    assert restarted.state().pending == {0: (1,), 1: (2,)}
    found = restarted.reconcile()
    journal.close()
    assert found[0]["resolved"] == [1] and found[0]["action"] == "agree"
    assert found[1]["resolved"] == [2] and found[1]["action"] == "agree"
    results = {r["id"]: r for r in records(journal_path, "result")}
    assert results[1]["outcome"] == "stored" and results[2]["outcome"] == "failed"
    assert results[2]["error"] == "not applied: device holds 1.0"
    assert restarted.state().pending == {}
    assert restarted.state().accepted == {0: 1.01, 1: 1.0, 2: 1.0}


def test_policy_off_writes_nothing_at_start_up(store: FakeStore, journal_path: Path) -> None:
    writeback, journal = make(store, journal_path)
    writeback.reconcile()
    store.script.extend(["lost-store"] * 3)
    assert writeback.write_now(WriteRequest(0, 1.01, "operator")).outcome == "unknown"
    journal.close()
    store.ram[1] = 1.005  # changed behind the gateway's back
    writes = len(store.writes)
    off, journal = make(store, journal_path, WritePolicy(mode="off"))
    found = off.reconcile(trust="journal")
    journal.close()
    assert len(store.writes) == writes  # nothing written
    assert found[0]["resolved"] == [1] and found[0]["action"] == "rewrite-refused"
    assert (found[1]["action"], found[1]["agree"]) == ("rewrite-refused", False)
    assert found[1]["error"] == "write-back policy is off"
    settled = records(journal_path, "result")[-1]
    assert (settled["id"], settled["outcome"], settled["stored"]) == (1, "applied", None)


def test_no_device_write_without_its_intent_on_disk(store: FakeStore, journal_path: Path) -> None:
    writeback, journal = make(store, journal_path)
    journal.close()  # the journal can no longer be written
    outcome = writeback.write_now(WriteRequest(0, 1.01, "operator"))
    assert outcome.outcome == "refused" and outcome.journal_id is None
    assert outcome.error.startswith("journal unwritable, nothing sent: journal ")
    assert store.writes == []


# ------------------------------------------------------------------------ the worker


def test_submit_runs_on_the_worker_and_outcomes_drain(store: FakeStore, journal_path: Path) -> None:
    writeback, journal = make(store, journal_path)
    with writeback:
        writeback.submit(WriteRequest(0, 1.01, "recalibrated"))
        writeback.submit(WriteRequest(1, 1.5, "recalibrated"))
        collected: list[WriteOutcome] = []
        assert poll_until(
            lambda: bool(collected.extend(writeback.outcomes())) or len(collected) >= 2
        )
    journal.close()
    assert [o.outcome for o in collected] == ["stored", "refused"]
    assert writeback.outcomes() == []


def test_full_queue_refuses_at_once_and_close_waits_for_the_write_in_progress(
    store: FakeStore, journal_path: Path
) -> None:
    entered, release = threading.Event(), threading.Event()

    def blocking_write(channel: int, value: float) -> None:
        entered.set()
        assert release.wait(DEADLINE_S)

    store.on_write = blocking_write
    writeback, journal = make(store, journal_path, queue_size=1)
    writeback.start()
    writeback.submit(WriteRequest(0, 1.01, "operator"))
    assert entered.wait(DEADLINE_S)  # the worker is inside the device write
    writeback.submit(WriteRequest(1, 1.01, "operator"))  # waits in the queue
    writeback.submit(WriteRequest(2, 1.01, "operator"))  # no room
    [full] = writeback.outcomes()
    assert full.outcome == "refused" and full.error == "write queue full (1 requests waiting)"
    closer = threading.Thread(target=writeback.close)
    closer.start()
    release.set()
    closer.join(DEADLINE_S)
    assert not closer.is_alive()
    writeback.close()  # safe twice
    journal.close()
    done = writeback.outcomes()
    assert sorted((o.request.sensor, o.outcome) for o in done) == [(0, "stored"), (1, "refused")]
    assert store.writes == [(0, 1.01)]
    refusals = [r["refusal"] for r in records(journal_path, "policy")]
    assert sorted(refusals) == [
        "write queue full (1 requests waiting)",
        "write-back stopping: not written",
    ]
    with pytest.raises(RuntimeError, match="write-back is closed"):
        writeback.start()


def test_submit_before_start_is_refused(store: FakeStore, journal_path: Path) -> None:
    writeback, journal = make(store, journal_path)
    writeback.submit(WriteRequest(0, 1.01, "operator"))
    [outcome] = writeback.outcomes()
    journal.close()
    assert outcome.outcome == "refused" and outcome.error == "write-back is not running"


# ------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mode": "sometimes"}, "mode: value 'sometimes' is not one of auto, manual, off"),
        ({"max_relative_change": 0.0}, r"max_relative_change: value 0\.0 outside \(0, 0\.5\]"),
        ({"max_relative_change": 0.6}, r"max_relative_change: value 0\.6 outside"),
        ({"min_interval_s": -1}, r"min_interval_s: value -1 outside \[0, 86400\]"),
        ({"attempts": 0}, r"attempts: value 0 outside 1\.\.10"),
        ({"attempts": True}, r"attempts: value True outside 1\.\.10"),
        ({"retry_backoff_s": float("inf")}, r"retry_backoff_s: value inf outside \[0, 10\]"),
    ],
)
def test_policy_rejects_bad_values(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        WritePolicy(**kwargs)


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        (("1", 1.0, "operator"), {}, "sensor: expected an integer index, got '1'"),
        ((True, 1.0, "operator"), {}, "sensor: expected an integer index, got True"),
        ((0, "1.0", "operator"), {}, "value: expected a number, got '1.0'"),
        ((0, 1.0, "whim"), {}, "reason: value 'whim' is not one of recalibrated, manual, operator"),
        ((0, 1.0, "operator"), {"caller": 5}, "caller: expected a mapping"),
        ((0, 1.0, "operator"), {"caller": {"uid": object()}}, "caller: expected a mapping of"),
        ((0, 1.0, "operator"), {"forced": 1}, "forced: expected true or false, got 1"),
        ((0, 1.0, "operator"), {"detail": None}, "detail: expected a string, got None"),
    ],
)
def test_request_rejects_bad_values(
    args: tuple[Any, ...], kwargs: dict[str, Any], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        WriteRequest(*args, **kwargs)


def test_writeback_rejects_bad_arguments(store: FakeStore, journal_path: Path) -> None:
    with Journal(journal_path) as journal:
        for kwargs, message in [
            ({"labels": ["S1"]}, "labels: expected 3 non-empty strings"),
            ({"factory": [1.0]}, r"factory: expected 3 values \(one per channel\), got 1"),
            ({"factory": [1.0, 0.0, 1.0]}, r"factory\[1\]: value 0\.0 is not a positive number"),
            ({"queue_size": 0}, r"queue_size: value 0 outside 1\.\.1024"),
            ({"policy": "auto"}, "policy: expected a WritePolicy, got str"),
        ]:
            arguments: dict[str, Any] = {
                "policy": FAST,
                "labels": LABELS,
                "factory": FACTORY,
                **kwargs,
            }
            queue_size = arguments.pop("queue_size", 16)
            with pytest.raises(ValueError, match=message):
                WriteBack(store, journal, queue_size=queue_size, **arguments)
        writeback = WriteBack(store, journal, FAST, LABELS, FACTORY)
        with pytest.raises(ValueError, match="timeout: value 0 must be a positive number"):
            writeback.write_now(WriteRequest(0, 1.0, "operator"), timeout=0)


def test_same_scale_compares_as_the_device_stores() -> None:
    assert same_scale(1.0012345, P.float32(1.0012345))
    assert not same_scale(1.0, 1.0001)
    assert not same_scale(math.nan, math.nan) and not same_scale(1e300, 1e300 * 1.0000001)


# ------------------------------------------------------------------------ the simulated SDO rig

_channels = itertools.count()


@pytest.fixture
def sdo(tmp_path: Path) -> Iterator[tuple[SimulatedRig, SdoScaleStore]]:
    channel = f"writeback-{next(_channels)}"
    with SimulatedRig.on_virtual_bus(
        channel, lambda c, k: 0.0, node_ids=[3, 4, 5], store_dir=tmp_path / "nvm"
    ) as rig:
        (tmp_path / "nvm").mkdir(exist_ok=True)
        bus = can.Bus(
            interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
        )
        network: Any = canopen.Network(bus)
        network.NOTIFIER_CYCLE = 0.05
        network.connect()
        store = SdoScaleStore(network, [3, 4, 5], timeout_s=0.25, attempts=3)
        try:
            yield rig, store
        finally:
            store.close()
            network.disconnect()


def test_sdo_rig_write_lands_is_stored_and_journalled(
    sdo: tuple[SimulatedRig, SdoScaleStore], journal_path: Path
) -> None:
    rig, store = sdo
    writeback, journal = make(store, journal_path)
    writeback.reconcile()
    outcome = writeback.write_now(WriteRequest(1, 1.0123, "recalibrated"))
    journal.close()
    assert outcome.outcome == "stored" and outcome.stored is True
    assert outcome.device_value == P.float32(1.0123)
    assert rig[1].value(P.IDX_SCALE_FACTOR) == P.float32(1.0123) and rig[1].stores >= 1
    assert writeback.state().accepted[1] == P.float32(1.0123)


def test_sdo_rig_node_refusing_the_scale_factor(
    sdo: tuple[SimulatedRig, SdoScaleStore], journal_path: Path
) -> None:
    rig, store = sdo
    rig[1].refuse(P.IDX_SCALE_FACTOR, 0, 0x08000022)
    writeback, journal = make(store, journal_path)
    writeback.reconcile()
    outcome = writeback.write_now(WriteRequest(1, 1.01, "recalibrated"))
    journal.close()
    assert (outcome.outcome, outcome.stored, outcome.device_value) == ("failed", False, 1.0)
    assert "node 4: SDO write scale of 0x2100:00 aborted with code 0x08000022" in outcome.error
    assert rig[1].stores == 0
    assert writeback.state().accepted[1] == 1.0  # the belief follows the device
    [result] = records(journal_path, "result")
    assert result["outcome"] == "failed" and result["device"] == 1.0


def test_sdo_rig_node_refusing_the_store_is_reported_and_found_at_restart(
    sdo: tuple[SimulatedRig, SdoScaleStore], journal_path: Path
) -> None:
    rig, store = sdo
    rig[2].refuse(P.IDX_STORE, 1, 0x08000020)
    writeback, journal = make(store, journal_path)
    writeback.reconcile()
    outcome = writeback.write_now(WriteRequest(2, 1.01, "operator"))
    journal.close()
    assert (outcome.outcome, outcome.stored) == ("failed", False)
    assert outcome.device_value == P.float32(1.01)  # in RAM, unsaved, and said so
    assert "written and verified but NOT stored" in outcome.error
    restarted, journal = make(store, journal_path)
    found = restarted.reconcile(trust="device")
    journal.close()
    assert (found[2]["action"], found[2]["agree"]) == ("adopted", False)
    assert found[2]["device"] == P.float32(1.01) and found[2]["journal"] == 1.0


# ------------------------------------------------------------------------ crash safety

#: The helper process the crash test kills.
CRASH_WRITER = Path(__file__).with_name("crash_writer.py")
#: The project root, so the helper imports this copy of the packages.
PROJECT_ROOT = Path(__file__).resolve().parents[2]
N_CRASH_SENSORS = 9
CRASH_LABELS = tuple(f"S{i + 1}" for i in range(N_CRASH_SENSORS))
#: Bound on a child's start-up and progress (python start, imports, a rig's boot).
CHILD_DEADLINE_S = 60.0


def spawn_writer(kind: str, journal: Path, store: Path, seed: int, log: Path) -> Any:
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    with log.open("ab") as stderr:
        return subprocess.Popen(
            [sys.executable, str(CRASH_WRITER), kind, str(journal), str(store), str(seed)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=stderr,
            env=env,
            cwd=PROJECT_ROOT,
        )


def kill_at_random_moment(child: Any, journal: Path, rng: random.Random, log: Path) -> None:
    """SIGKILL the child once its journal grew by a random amount, plus a random delay.

    The growth target makes the child reach a random point of its work (reconciling or
    writing); the extra delay spreads the kill over every step of a write (intent on disk,
    device write under way, result on disk).
    """
    start = journal.stat().st_size if journal.exists() else 0
    target = start + rng.randint(1, 6000)
    grown = poll_until(
        lambda: child.poll() is not None or (journal.exists() and journal.stat().st_size >= target),
        timeout=CHILD_DEADLINE_S,
    )
    threading.Event().wait(rng.uniform(0.0, 0.004))  # the random moment itself, not a sync
    alive = child.poll() is None
    child.send_signal(signal.SIGKILL)
    child.wait(DEADLINE_S)
    if not (grown and alive):
        pytest.fail(f"crash writer ended on its own: {log.read_text(errors='replace')[-2000:]}")


def check_after_crash(store: Any, journal_path: Path, tally: Counter[str]) -> None:
    """Restart as the daemon would: the journal parses, reconcile settles everything, the
    device and the journal agree (or the disagreement is reported)."""
    contents = read_journal(journal_path)
    assert contents.errors == [], contents.errors  # the journal always parses
    tally["torn lines"] = contents.torn_lines
    journal = Journal(journal_path)
    try:
        writeback = WriteBack(store, journal, FAST, CRASH_LABELS, (1.0,) * N_CRASH_SENSORS)
        opened = writeback.state()
        tally["kills with a write in flight"] += bool(opened.pending)
        found = writeback.reconcile(trust="device")
        state = writeback.state()
    finally:
        journal.close()
    for record in found:
        assert record["action"] in ("agree", "recorded", "adopted"), record
        if record["action"] == "adopted":  # a disagreement, reported as such
            assert record["agree"] is False
            tally["disagreements reported"] += 1
    assert state.pending == {}  # every intent settled
    for sensor in range(N_CRASH_SENSORS):
        assert same_scale(state.accepted[sensor], store.read(sensor).scale), sensor


def check_history(journal_path: Path, store: Any, tally: Counter[str]) -> None:
    """Across all the crashes: one definite result per intent, every stored result holds its
    intent's value, and each device holds the last value the journal accepted for it
    (nothing lost, nothing applied twice)."""
    records_ = records(journal_path)
    intents = {r["id"]: r for r in records_ if r["kind"] == "intent"}
    ids = [r["id"] for r in records_ if r["kind"] == "intent"]
    assert ids == sorted(set(ids))  # ids unique and increasing across restarts
    definite: dict[int, list[dict[str, Any]]] = {i: [] for i in ids}
    expected = dict.fromkeys(range(N_CRASH_SENSORS), 1.0)
    for record in records_:
        if record["kind"] == "result" and record["outcome"] != "unknown":
            definite[record["id"]].append(record)
            intent = intents[record["id"]]
            tally[f"results {record['outcome']}"] += 1
            if "resolved" in record:
                tally[f"settled: {record['resolved']}, {record['outcome']}"] += 1
            if record["outcome"] == "stored":
                assert same_scale(record["device"], intent["new"])
                expected[intent["sensor"]] = record["device"]
        elif record["kind"] == "reconcile" and record["accepted"] is not None:
            expected[record["sensor"]] = record["accepted"]
    assert all(len(results) == 1 for results in definite.values())
    assert not any(r["reason"] == "reconcile" for r in intents.values())  # trust=device
    for sensor in range(N_CRASH_SENSORS):
        assert same_scale(store.read(sensor).scale, expected[sensor]), sensor


@contextlib.contextmanager
def file_store(directory: Path) -> Iterator[FileScaleStore]:
    yield FileScaleStore(directory / "calibration.json", N_CRASH_SENSORS)


@contextlib.contextmanager
def sdo_store(directory: Path) -> Iterator[SdoScaleStore]:
    """The nodes as a restarted gateway finds them: rebooted from their non-volatile memory."""
    channel = f"writeback-crash-{next(_channels)}"
    with SimulatedRig.on_virtual_bus(
        channel, lambda c, k: 0.0, node_ids=range(1, N_CRASH_SENSORS + 1), store_dir=directory
    ) as rig:
        rig.start()
        bus = can.Bus(
            interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
        )
        network: Any = canopen.Network(bus)
        network.connect()
        # a long answer timeout: on a busy machine a late answer must not pass for a dead node
        store = SdoScaleStore(network, range(1, N_CRASH_SENSORS + 1), timeout_s=2.0)
        try:
            yield store
        finally:
            store.close()
            network.disconnect()


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "kills"),
    [
        ("file", 50),  # the serial board's calibration file: fast, the acceptance's 50 kills
        ("sdo", 10),  # simulated CANopen nodes: each restart boots a rig, so fewer kills
    ],
)
def test_kill_9_at_random_moments_leaves_device_and_journal_in_agreement(
    tmp_path: Path, kind: str, kills: int
) -> None:
    rng = random.Random(20261217)
    journal_path = tmp_path / "writes.jsonl"
    devices = tmp_path / "devices"
    devices.mkdir()
    if kind == "file":
        FileScaleStore(devices / "calibration.json", N_CRASH_SENSORS).create(
            [Calibration(1.0, 0.0)] * N_CRASH_SENSORS
        )
        opened: Callable[[Path], contextlib.AbstractContextManager[Any]] = file_store
        target = devices / "calibration.json"
    else:
        opened, target = sdo_store, devices
    log = tmp_path / "writer.log"
    tally: Counter[str] = Counter()
    for kill in range(kills):
        child = spawn_writer(kind, journal_path, target, rng.randrange(2**31), log)
        kill_at_random_moment(child, journal_path, rng, log)
        with opened(devices) as store:
            check_after_crash(store, journal_path, tally)
        tally["kills"] = kill + 1
    with opened(devices) as store:
        check_history(journal_path, store, tally)
    summary = dict(sorted(tally.items()))
    assert tally["kills"] == kills, summary
    assert tally["kills with a write in flight"] >= 1, summary  # kills did land inside writes
