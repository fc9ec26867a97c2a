"""Crash safety: ``kill -9`` of ``accelgw run`` at random moments around scale-factor writes.

One rig runs throughout (``accelgw simulate --loop``: its nodes keep what was stored in their
non-volatile memory). Each round starts the daemon (forked by forkserver.py, which did the
daemon's 3-6 s of imports once, so that 50 rounds fit in about 3 minutes; each daemon is still
a process of its own running ``accelgw run``), waits until its control socket answers,
checks what the restart left (journal, device, pipeline), then fires operator writes of S2
(``scale-set``, the request ``accelgw scale set S2 VALUE`` sends) back to back from a
background thread and kills the daemon with SIGKILL after a seeded random delay, so that the
kills land before, during and after the steps of a write (intent, SDO download, read-back,
store, result).

After every restart: the journal parses with no damaged line; every intent has a definite
result or was settled by the reconciliation at start (its id in a ``reconcile`` record); the
device and the pipeline agree on S2; the device holds the journal's last accepted value, or
the reconciliation reported the disagreement. Over the whole history: no intent has two
definite results (nothing applied twice), and every stored result holds its intent's value.
"""

from __future__ import annotations

import json
import os
import random
import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from gateway.client import ControlClient, DaemonUnreachable
from gateway.control import ControlRefused
from gateway.journal import read_journal
from gateway.writeback import same_scale
from tests.multiprocess.harness import (
    BusAddress,
    ForkedProcess,
    Process,
    Processes,
    daemon_config,
    journal_path,
    socket_path,
    start_daemon,
    start_rig,
    wait_for,
)

# pytest-timeout's 300 s would cut 50 rounds short on a slow machine; the waits scale instead
pytestmark = [pytest.mark.multiprocess, pytest.mark.slow, pytest.mark.timeout(1200)]

#: Kills of the daemon (the acceptance of issue 11: at least 50); ACCELGW_TEST_KILLS changes it.
KILLS = 50
SEED = 1411
#: The kill comes this long (uniform, seconds) after the first write of the round was sent.
MAX_KILL_DELAY_S = 0.4
S2 = 7  # layout order of seed-9: x x' y y' z z' S1 S2 S3
DEFINITE = ("stored", "failed", "applied")


class _Writer(threading.Thread):
    """Operator writes of S2, one after the other, until stopped (or the daemon dies)."""

    def __init__(self, sock: Path, values: list[float]) -> None:
        super().__init__(daemon=True)
        self.client = ControlClient(sock, timeout=10.0)
        self.values = values
        self.sent = threading.Event()
        self.stop = threading.Event()
        self.replies: list[tuple[float, str]] = []

    def run(self) -> None:
        for value in self.values:
            if self.stop.is_set():
                return
            self.sent.set()
            try:
                reply = self.client.request(
                    "scale-set", sensor="S2", value=value, force=False, reason="crash test"
                )
                self.replies.append((value, str(reply["outcome"])))
            except ControlRefused as refusal:  # e.g. an unknown outcome: said, not believed
                self.replies.append((value, f"refused: {refusal}"))
            except DaemonUnreachable:
                return  # killed


def _kills() -> int:
    raw = os.environ.get("ACCELGW_TEST_KILLS", "").strip()
    if not raw:
        return KILLS
    if not raw.isdigit() or not 1 <= int(raw) <= 10_000:
        raise ValueError(f"ACCELGW_TEST_KILLS: {raw!r} is not an integer in [1, 10000]")
    return int(raw)


def _values(rng: random.Random, n: int) -> list[float]:
    """Plausible S2 scale factors, alternating above and below 1, within what the pipeline
    calls healthy (so it never fails S2 and recalibrates it on its own)."""
    return [1.0 + (-1) ** i * rng.uniform(5e-5, 2.5e-4) for i in range(n)]


def _accepted(records: list[dict[str, Any]], sensor: int) -> float | None:
    """The last value the journal accepted for ``sensor`` (stored, or accepted at start)."""
    value = None
    for record in records:
        if record.get("sensor") != sensor:
            continue
        if record["kind"] == "result" and record["outcome"] == "stored" and record["stored"]:
            value = float(record["device"])
        elif record["kind"] == "reconcile" and record.get("accepted") is not None:
            value = float(record["accepted"])
    return value


def _check_restart(
    journal: Path, before_seq: int, before_accepted: float | None, scale_get: dict[str, Any]
) -> tuple[int, bool]:
    """The invariants after a restart; returns (intents settled at start, disagreement)."""
    contents = read_journal(journal)
    assert contents.errors == [], contents.errors
    records = contents.records
    intents = {r["id"]: r for r in records if r["kind"] == "intent"}
    settled = {i for r in records if r["kind"] == "reconcile" for i in r.get("resolved", [])}
    definite = {r["id"] for r in records if r["kind"] == "result" and r["outcome"] in DEFINITE}
    open_intents = set(intents) - definite - settled
    assert not open_intents, f"intents without a definite result: {sorted(open_intents)}"

    new = [r for r in records if r["seq"] > before_seq]
    reconcile = [r for r in new if r["kind"] == "reconcile" and r["sensor"] == S2]
    assert len(reconcile) == 1, reconcile
    record = reconcile[0]
    s2 = scale_get["sensors"][0]
    assert s2["label"] == "S2" and s2["agree"] is True, json.dumps(s2)
    assert same_scale(s2["device"], s2["pipeline"]), s2
    assert record["action"] in ("agree", "recorded", "adopted"), record
    disagreement = record["agree"] is False
    if disagreement:
        assert record["action"] == "adopted" and same_scale(record["device"], s2["device"])
    elif before_accepted is not None:
        # the device holds what the journal accepted before the kill (or the open intent's
        # value, which the reconciliation then accepted after reading it back)
        resolved = [intents[i] for i in record["resolved"]]
        candidates = [before_accepted, *(float(i["new"]) for i in resolved)]
        assert any(same_scale(s2["device"], k) for k in candidates), (s2, candidates)
    assert same_scale(s2["journal"], s2["device"]), s2
    return len(record["resolved"]), disagreement


def _history(journal: Path, requested: set[float]) -> None:
    """Over every round: one definite result per intent, each stored value its intent's."""
    records = read_journal(journal).records
    intents = {r["id"]: r for r in records if r["kind"] == "intent"}
    definite: dict[int, list[dict[str, Any]]] = {}
    for r in records:
        if r["kind"] == "result" and r["outcome"] in DEFINITE:
            definite.setdefault(r["id"], []).append(r)
    twice = {i: [r["outcome"] for r in rs] for i, rs in definite.items() if len(rs) > 1}
    assert not twice, f"intents with more than one definite result: {twice}"
    for ident, results in definite.items():
        if results[0]["outcome"] == "stored":
            assert same_scale(results[0]["device"], intents[ident]["new"]), results[0]
    assert all(any(same_scale(i["new"], v) for v in requested) for i in intents.values())


def test_kill_9_around_scale_factor_writes(
    tmp_path: Path, processes: Processes, bus_address: BusAddress
) -> None:
    rng = random.Random(SEED)
    start_rig(processes, tmp_path, bus_address)
    sock = socket_path(tmp_path)
    # manual: only the operator's writes reach the devices (no recalibration of its own)
    config = daemon_config(tmp_path, bus_address, scale=processes.scale, policy="manual")
    journal = journal_path(tmp_path)
    requested: set[float] = set()
    settled_at_start = 0
    disagreements = 0
    stored = 0
    started = time.monotonic()

    def restart() -> Process | ForkedProcess:
        nonlocal settled_at_start, disagreements
        before = read_journal(journal).records if journal.exists() else []
        before_seq = before[-1]["seq"] if before else 0
        daemon = start_daemon(processes, config, sock, forked=True)
        client = ControlClient(sock)

        def device_read() -> dict[str, Any] | None:
            # an SDO read may time out while the rig process stalls (the reply says so, with
            # the error): ask again; what matters is what the device holds once it answers
            reply = client.request("scale-get", sensor="S2")
            return reply if reply["sensors"][0]["device"] is not None else None

        scale_get = wait_for(device_read, 30 * processes.scale, "an SDO read of S2's K")
        settled, disagreement = _check_restart(
            journal, before_seq, _accepted(before, S2), scale_get
        )
        settled_at_start += settled
        disagreements += disagreement
        return daemon

    kills = _kills()
    for _ in range(kills):
        daemon = restart()
        values = _values(rng, 20)
        requested.update(values)
        writer = _Writer(sock, values)
        writer.start()
        assert writer.sent.wait(30 * processes.scale)
        time.sleep(rng.uniform(0.0, MAX_KILL_DELAY_S))  # the seeded moment of the crash
        daemon.signal(signal.SIGKILL)
        assert daemon.wait(30 * processes.scale) == -signal.SIGKILL
        writer.stop.set()
        writer.join(30 * processes.scale)
        assert not writer.is_alive()
        stored += sum(outcome == "stored" for _, outcome in writer.replies)

    daemon = restart()
    daemon.signal(signal.SIGTERM)
    assert daemon.wait(60 * processes.scale) == 0
    _history(journal, requested)
    # the kills did land in the middle of writes: some left an intent for the restart to settle
    elapsed = time.monotonic() - started
    summary = (
        f"{kills} kills in {elapsed:.0f} s: {stored} writes stored and answered, "
        f"{settled_at_start} intents settled at a restart, {disagreements} disagreements "
        "reported"
    )
    assert stored > 0 and settled_at_start > 0, summary
    print(summary)
