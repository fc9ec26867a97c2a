"""The gateway cycle's parts one at a time, in one thread, beside python-can's own cost.

::

    python -m gateway.bench.cycle [--cycles 2000] [--peers 2]

``accelgw bench gateway`` measures the running service: its threads, its bus and the rig at
once, with every hand-over between threads (a wake-up, the interpreter lock changing hands)
inside its figures. This takes the cycle apart. Each part runs ``--cycles`` cycles in this
process's main thread with no other thread at work, best of five runs, timed on this
thread's CPU clock (``time.thread_time``):

- **receive**: python-can's ``VirtualBus.recv`` of a cycle's nine TPDO1 frames, already
  queued, each handed to the CANopen source's receive path (its listener, the cycle
  assembly, the sample queue), one cycle opened per cycle as the SYNC thread opens it (the
  SYNC frame itself is not sent), the sample read back;
- **step**: ``Pipeline.step`` of those samples, the pipeline built as the service builds it
  from the configuration's defaults (``[fdir]`` of ``accelgw config example``);
- **publish**: ``Publisher.publish`` of the estimates (five frames each) on a virtual bus
  with ``--peers`` other buses on its channel: python-can's virtual bus copies every frame
  into each of them, as it does for the rig and the baseline listener in ``accelgw bench
  gateway --interface virtual`` (2 peers).

Beside each part, the baseline of issue 16 measured the same way: python-can's ``recv`` of
the ten frames of a cycle (SYNC and nine TPDO1) to a listener that only counts them;
``np.linalg.lstsq`` of the nine measurements; python-can's ``send`` of the five frames, made
beforehand, to the same peers. One more line, outside the sums, times that send again when
the peers' python-can notifier threads sleep between two cycles and each burst wakes them, as
in the running service (the only figure here with other threads at work). Printed: each part
and its baseline in microseconds per cycle, the sum of the parts (decode + step + publish)
beside the sum of the baselines, and the ratio (issue 16: at most 2.5x the baselines, and at
most 100 us per cycle on this kind of machine unloaded). A benchmark: a goal not met is
printed "NOT met" and the exit code stays 0; it exits 1 only on a wrong result (a cycle that
did not close with its nine answers).
"""

from __future__ import annotations

import argparse
import itertools
import os
import struct
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

#: Limits of the options.
CYCLES_LIMITS = (100, 100_000)
PEERS_LIMITS = (0, 8)
#: Goals of issue 16: the parts at most this many times the baselines, and at most this, us.
TARGET_RATIO = 2.5
TARGET_US = 100.0
#: SYNC rate the pipeline and the publisher are built for (the bus limit of this traffic).
RATE_HZ = 682.0
#: Runs per figure (the best is kept) and samples stepped before each timed run.
RUNS = 5
WARMUP = 500
#: Bursts of frames sent to sleeping peers, and the pause that lets their threads sleep, s.
WOKEN_BURSTS = 300
WOKEN_PAUSE_S = 0.001


@dataclass(frozen=True)
class Parts:
    """Microseconds of one thread's CPU per cycle, each part and its baseline."""

    receive_us: float
    step_us: float
    publish_us: float
    can_receive_us: float
    lstsq_us: float
    can_send_us: float
    can_send_woken_us: float = float("nan")

    @property
    def ours_us(self) -> float:
        """Decode + step + publish."""
        return self.receive_us + self.step_us + self.publish_us

    @property
    def baselines_us(self) -> float:
        """python-can receive of ten frames + ``lstsq`` + python-can send of five frames."""
        return self.can_receive_us + self.lstsq_us + self.can_send_us

    @property
    def ratio(self) -> float:
        return self.ours_us / self.baselines_us


def _best_us(run: Callable[[int], object], cycles: int, prepare: Callable[[int], object]) -> float:
    """Best of `RUNS` runs of ``run(k)`` (``prepare(k)`` first, untimed), us per cycle."""
    best = float("inf")
    for k in range(RUNS):
        prepare(k)
        start = time.thread_time()
        run(k)
        best = min(best, time.thread_time() - start)
    return 1e6 * best / cycles


def _virtual(channel: str) -> Any:
    import can

    return can.Bus(
        interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
    )


def _counting_listener() -> Any:
    """A python-can listener that only counts the frames it is handed."""
    import can

    class Counting(can.Listener):
        frames = 0

        def on_message_received(self, msg: can.Message) -> None:
            self.frames += 1

    return Counting()


def _drain(bus: Any) -> None:
    while bus.recv(0) is not None:
        pass


def measure(cycles: int, peers: int) -> tuple[Parts, list[str]]:
    """Every part and baseline; the wrong results found (one line each)."""
    import can
    import numpy as np

    from dbc import Codec
    from drivers import device_profile as P
    from drivers.canopen_source import CanopenSource, SourceConfig
    from fdir import SensorArray
    from fdir.scenario import Scenario
    from gateway.config import GatewayConfig
    from gateway.pipeline_setup import pipeline_from_config
    from gateway.publisher import Publisher

    config = GatewayConfig()
    array = SensorArray.preset(config.layout.preset)
    node_ids = config.source.node_ids
    scenario = Scenario(array, seed=9, duration=(WARMUP + cycles + 1) / RATE_HZ, rate_hz=RATE_HZ)
    raw = np.asarray(scenario.raw, dtype=np.float32).tolist()
    counters = [k % 240 + 1 for k in range(cycles)]
    tag = f"accelgw-bench-cycle-{os.getpid()}"
    wrong: list[str] = []
    buses: list[Any] = []

    def bus(name: str) -> Any:
        buses.append(_virtual(f"{tag}-{name}"))
        return buses[-1]

    try:
        # receive: the source's listener on its own bus, the frames queued by a sender
        rx, rx_sender = bus("rx"), bus("rx")
        source = CanopenSource(rx, SourceConfig(node_ids=node_ids, sample_queue=cycles + 1))
        source._install_dispatch()  # the receive path without the source's threads
        listener, assembly, lock = source._listener, source._assembly, source._lock
        tpdo = [
            [
                can.Message(
                    arbitration_id=P.TPDO1_BASE + node,
                    is_extended_id=False,
                    data=struct.pack("<fBB", raw[WARMUP + k][j], 0, counters[k]),
                )
                for j, node in enumerate(node_ids)
            ]
            for k in range(cycles)
        ]
        samples: list[Any] = []

        def queue_tpdo(_: int) -> None:
            _drain(rx)
            samples.clear()
            for frames in tpdo:
                for frame in frames:
                    rx_sender.send(frame)

        def receive(_: int) -> None:
            recv, on_frame = rx.recv, listener.on_message_received
            closed: list[Any] = []  # a cycle opened with room never closes another
            for counter in counters:
                with lock:
                    assembly.open_cycle(counter, time.monotonic(), closed)
                for _frame in range(len(node_ids)):
                    on_frame(recv(0))
                samples.append(source.read(0))

        receive_us = _best_us(receive, cycles, queue_tpdo)
        if len(samples) != cycles or not all(s is not None and s.complete for s in samples):
            wrong.append("receive: a cycle did not close with its nine answers")
            return Parts(receive_us, *([float("nan")] * 5)), wrong

        # the python-can baseline of receiving: SYNC + nine TPDO1 to a counting listener
        base_rx, base_sender = bus("base"), bus("base")

        counting = _counting_listener()
        sync = can.Message(arbitration_id=P.SYNC_COB_ID, is_extended_id=False, data=b"\x01")

        def queue_base(_: int) -> None:
            _drain(base_rx)
            for frames in tpdo:
                base_sender.send(sync)
                for frame in frames:
                    base_sender.send(frame)

        def can_receive(_: int) -> None:
            recv, on_frame = base_rx.recv, counting.on_message_received
            for _frame in range(cycles * (1 + len(node_ids))):
                on_frame(recv(0))

        can_receive_us = _best_us(can_receive, cycles, queue_base)

        # step: the service's pipeline on the samples received, after a warm-up
        t0 = samples[0].t
        inputs = [(s.t - t0, np.asarray(s.raw), np.asarray(s.present)) for s in samples]
        warm = [np.asarray(row, dtype=float) for row in raw[:WARMUP]]
        pipeline: list[Any] = []
        estimates: list[Any] = []

        def fresh_pipeline(_: int) -> None:
            pipeline[:] = [
                pipeline_from_config(array, list(array.scale_factors), config.fdir, RATE_HZ)
            ]
            for k, row in enumerate(warm):
                pipeline[0].step(-(WARMUP - k) / RATE_HZ, row)
            estimates.clear()

        def step(_: int) -> None:
            step_of, keep = pipeline[0].step, estimates.append
            for t, values, present in inputs:
                keep(step_of(t, values, present))

        step_us = _best_us(step, cycles, fresh_pipeline)
        h = np.asarray(array.H)
        measurements = [values / np.asarray(array.scale_factors) for _, values, _ in inputs]

        def lstsq(_: int) -> None:
            solve = np.linalg.lstsq
            for m in measurements:
                solve(h, m, rcond=None)

        lstsq_us = _best_us(lstsq, cycles, lambda _: None)

        # publish: onto a virtual bus whose frames are copied to ``peers`` other buses
        tx = bus("tx")
        listeners = [bus("tx") for _ in range(peers)]
        codec = Codec()

        publishers: list[Publisher] = []

        def drain_peers(_: int) -> None:
            for peer in listeners:
                _drain(peer)
            publishers[:] = [
                Publisher(codec, tx, rate_hz=RATE_HZ, scale_events_from_estimate=False)
            ]

        def publish(_: int) -> None:
            send = publishers[0].publish
            for estimate in estimates:
                send(estimate)

        publish_us = _best_us(publish, cycles, drain_peers)
        made = Publisher(codec, rate_hz=RATE_HZ, scale_events_from_estimate=False)
        prepared = [made.frames(estimate) for estimate in estimates]

        def can_send(_: int) -> None:
            send = tx.send
            for frame in itertools.chain.from_iterable(prepared):
                send(frame)

        can_send_us = _best_us(can_send, cycles, drain_peers)
        woken_us = _woken_send_us(prepared[:WOKEN_BURSTS], tx, listeners)
        parts = Parts(
            receive_us, step_us, publish_us, can_receive_us, lstsq_us, can_send_us, woken_us
        )
        return parts, wrong
    finally:
        for each in buses:
            each.shutdown()


def _woken_send_us(bursts: Sequence[list[Any]], tx: Any, peers: Sequence[Any]) -> float:
    """python-can's send of each burst of frames to peers whose notifier threads sleep
    between bursts (`WOKEN_PAUSE_S` apart), as the rig and the baseline listener do in
    ``accelgw bench gateway --interface virtual``: only the bursts are timed, best of 3."""
    import can

    if not peers:
        return float("nan")
    notifiers = [can.Notifier(peer, [_counting_listener()]) for peer in peers]
    try:
        best = float("inf")
        for _ in range(3):
            spent = 0.0
            for burst in bursts:
                time.sleep(WOKEN_PAUSE_S)  # the peers' threads fall asleep again
                start = time.thread_time()
                for frame in burst:
                    tx.send(frame)
                spent += time.thread_time() - start
            best = min(best, spent)
        return 1e6 * best / len(bursts)
    finally:
        for notifier in notifiers:
            notifier.stop()


def describe(parts: Parts, cycles: int, peers: int) -> list[str]:
    """The report's lines."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    ratio_met = parts.ratio <= TARGET_RATIO
    time_met = parts.ours_us <= TARGET_US
    rows = (
        ("receive: recv + CANopen source listener, 9 TPDO1", parts.receive_us),
        ("  python-can recv + counting listener, 10 frames", parts.can_receive_us),
        ("step: Pipeline.step, configuration defaults", parts.step_us),
        ("  np.linalg.lstsq of the 9 measurements", parts.lstsq_us),
        (f"publish: Publisher.publish, 5 frames, {peers} peers", parts.publish_us),
        (f"  python-can send of the 5 frames, {peers} peers", parts.can_send_us),
        ("  the same, waking the peers' notifier threads", parts.can_send_woken_us),
    )
    return [
        f"gateway cycle, its parts alone: {cycles} cycles each, best of {RUNS}, CPU of one "
        f"thread; {os.cpu_count()} cores, load average {load:.2f}; virtual bus",
        *(f"  {label:52s} {value:7.1f} us/cycle" for label, value in rows),
        f"decode + step + publish {parts.ours_us:.1f} us/cycle; baselines "
        f"{parts.baselines_us:.1f} us/cycle; ratio {parts.ratio:.2f}x",
        f"goal (issue 16): at most {TARGET_RATIO:g}x the baselines: "
        f"{'met' if ratio_met else 'NOT met'} ({parts.ratio:.2f}x); at most {TARGET_US:g} us per "
        f"cycle: {'met' if time_met else 'NOT met'} ({parts.ours_us:.1f} us)",
    ]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m gateway.bench.cycle",
        description="the gateway cycle's parts alone, beside python-can's own cost",
    )
    parser.add_argument("--cycles", type=int, default=2000, help="cycles per run (2000)")
    parser.add_argument(
        "--peers", type=int, default=2, help="other buses on the publisher's channel (2)"
    )
    args = parser.parse_args(argv)
    for name, value, (low, high) in (
        ("cycles", args.cycles, CYCLES_LIMITS),
        ("peers", args.peers, PEERS_LIMITS),
    ):
        if not low <= value <= high:
            print(f"{parser.prog}: --{name}: value {value} outside {low}..{high}", file=sys.stderr)
            return 2
    parts, wrong = measure(args.cycles, args.peers)
    if wrong:
        for line in wrong:
            print(f"result: WRONG, {line}")
        return 1
    for line in describe(parts, args.cycles, args.peers):
        print(line)
    print("result: correct, every cycle closed with its nine answers")
    return 0


if __name__ == "__main__":
    sys.exit(main())
