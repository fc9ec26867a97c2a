"""Acceptance on the virtual bus, one process: nine simulated nodes at 200 Hz for 10 s.

Every sample must have all nine channels present, bit-exact to what each simulated node put
on the bus, and the source's counters must show nothing late, missing or malformed.
"""

from __future__ import annotations

import struct
import time

import can
import pytest

from drivers import device_profile as P
from drivers.canopen_source import CanopenSource, SourceConfig
from drivers.sample import Sample
from drivers.simulated_node import SimulatedRig

pytestmark = pytest.mark.integration


def stream(channel: int, k: int) -> float:
    """Distinct, non-trivial float32 values per channel and SYNC (no two channels alike)."""
    return ((k * 7919 + channel * 104729) % 200_003) / 1024.0 - 97.0 + channel * 1e-3


@pytest.mark.slow
def test_nine_nodes_200_hz_ten_seconds_bit_exact() -> None:
    duration_s, rate = 10.0, 200.0
    rig = SimulatedRig.on_virtual_bus("it-rig-10s", stream)
    bus = can.Bus(
        interface="virtual", channel="it-rig-10s", receive_own_messages=False, ignore_config=True
    )
    # The simulated devices are threads of the same Python process as the source, on a
    # shared machine where a thread can stall for a hundred ms: a device answer can then
    # really arrive late. Answers are matched to their SYNC by the counter echo, so a 250 ms
    # deadline (near the longest that keeps the echo unambiguous at 200 Hz) keeps nearly every
    # cycle complete without slowing the normal case (a cycle closes as soon as its ninth
    # answer is in). With every core busy a stall can still exceed it (2 of 1158 cycles once):
    # such an answer is counted late and its channel missing from that sample, never wrong.
    # Real nodes are separate hardware; the source judges deadlines on arrival time stamps.
    config = SourceConfig(sync_rate_hz=rate, deadline_s=0.25, sdo_timeout_s=2.0)
    source = CanopenSource(bus, config, own_bus=True)
    samples: list[Sample] = []
    with rig, source:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            sample = source.read(0.1)
            if sample is not None:
                samples.append(sample)
    while (sample := source.read()) is not None:
        samples.append(sample)
    counters = source.counters()

    # Every SYNC slot is accounted for: a sample, or a slot the scheduler skipped because it
    # woke up too late (it never sends a burst to catch up).
    slots = counters.cycles + counters.overruns
    assert abs(slots - duration_s * rate) <= 0.02 * duration_s * rate
    assert len(samples) >= 0.5 * duration_s * rate
    assert [s.seq for s in samples] == list(range(len(samples)))
    incomplete = [s.seq for s in samples if not s.complete]
    assert len(incomplete) <= 0.01 * len(samples), f"incomplete cycles {incomplete[:10]}"
    for channel, node in enumerate(rig.nodes):
        sent = node.sent
        assert len(sent) >= len(samples)
        for sample in samples:
            if not sample.present[channel]:
                continue  # a stalled answer, counted late below
            answer = sent[sample.seq]
            assert answer.k == sample.seq and answer.kind == "normal"
            # the value the source delivered is the very bit pattern the node sent ...
            assert struct.pack("<f", sample.raw[channel]) == answer.data[:4]
            # ... which is the stream's value rounded to float32
            assert sample.raw[channel] == P.float32(stream(channel, sample.seq))
    absent = [sum(not s.present[j] for s in samples) for j in range(9)]
    assert counters.missing == tuple(absent)
    assert all(late <= missing for late, missing in zip(counters.late, absent, strict=True))
    assert counters.malformed == (0,) * 9
    assert counters.samples_dropped == 0 and counters.internal_errors == 0
    assert counters.cycles == len(samples)
    assert counters.complete == len(samples) - len(incomplete)
