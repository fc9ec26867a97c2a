"""Publisher: CPU per sample of `Publisher.frames` against packing the same bytes by hand.

``accelgw bench publisher [--quick] [--samples N] [--seed K]`` runs a seeded nine-sensor
flight (seed-9, a 0.5 % scale-factor step on S1 at 2 s, so the estimates carry a fault and
its statuses) through the pipeline first, untimed, and then measures, in this
process, side by side:

1. **publisher**: ``Publisher.frames(estimate)`` for every estimate: the five periodic frames
   (SpecificForceX/Y/Z, Health, Diagnosis) of each sample and the ScaleFactorEvent pairs,
   with every check the publisher makes;
2. **baseline**: the same payloads packed by hand: each signal's raw code taken beforehand
   from the codec, per sample only the shifts into one integer per frame, its bytes, the
   E2E CRC (`dbc.e2e.FrameCrc`) and the ``can.Message``. The baseline's frames are checked
   to be the publisher's, byte for byte, before anything is timed.

Both run the whole flight in turn, seven rounds of one publisher run then one baseline run,
in microseconds of process CPU per sample. The ratio judged against the issue's target (at
most 3x) is the median of the seven rounds' ratios: this machine's speed drifts by half
between processes and within one (a run of the same flight took 22 or 36 us), and two runs
side by side see the same drift where two best-of-five series minutes apart do not. A benchmark
reports: a target not met (a busy machine) is printed as "NOT met" and the exit code stays 0;
only frames that differ between the two exit 1.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable, Sequence

import can

from dbc import Codec
from dbc.crc import FrameCrc
from fdir.estimate import Estimate
from fdir.geometry import SensorArray
from fdir.pipeline import Pipeline
from fdir.scenario import Fault, Scenario
from gateway.errors import UsageError
from gateway.publisher import Publisher

#: The issue's target: the publisher at most this many times the hand-packing baseline.
TARGET_RATIO = 3.0
RATE_HZ = 200.0
NOISE = 2e-3

#: One frame packed by hand: frame ID, payload length, CRC (None: unprotected) and the
#: (shifted) bits of each signal, summed per frame.
_Frame = tuple[int, int, FrameCrc | None, int]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``accelgw bench publisher``."""
    parser.add_argument("--quick", action="store_true", help="a shorter flight (2000 samples)")
    parser.add_argument(
        "--samples", type=int, default=None, help="estimates published (6000; quick 2000)"
    )
    parser.add_argument("--seed", type=int, default=9, help="scenario seed (9)")


def estimates(samples: int, seed: int) -> list[Estimate]:
    """A seed-9 flight with a scale-factor step on S1, through the pipeline."""
    array = SensorArray.preset("seed-9")
    fault = Fault("scale_step", sensor="S1", start=2.0, size=0.005)
    duration = samples / RATE_HZ
    scenario = Scenario(array, seed=seed, duration=duration, rate_hz=RATE_HZ, faults=[fault])
    pipeline = Pipeline(array, scenario.scale_factors, NOISE, RATE_HZ)
    n = min(samples, len(scenario))
    return [pipeline.step(scenario.t[k], scenario.raw[k], scenario.present[k]) for k in range(n)]


def hand_packed(
    codec: Codec, publisher: Publisher, items: Sequence[Estimate]
) -> list[list[_Frame]]:
    """Each sample's frames as the integer of their payload, CRC byte cleared (untimed)."""
    crcs: dict[str, FrameCrc | None] = {}
    out: list[list[_Frame]] = []
    for estimate in items:
        frames: list[_Frame] = []
        for name, values in publisher.values(estimate):
            message = codec.message(name)
            if name not in crcs:
                protected = codec.is_protected(name)
                crcs[name] = (
                    FrameCrc(message.frame_id, message.is_extended_frame) if protected else None
                )
            word = int.from_bytes(codec.encode(name, values), "little")
            if crcs[name] is not None:
                word &= ~0xFF  # the CRC is byte 0: the baseline computes it again
            frames.append((message.frame_id, message.length, crcs[name], word))
        publisher.frames(estimate)  # advance the counter and the delta-velocity like a cycle
        out.append(frames)
    return out


def baseline(packed: Sequence[list[_Frame]]) -> list[list[can.Message]]:
    """The hand-packed frames: bytes, CRC and message per frame, nothing else."""
    out = []
    for frames in packed:
        messages = []
        for frame_id, length, crc, word in frames:
            payload = bytearray(word.to_bytes(length, "little"))
            if crc is not None:
                payload[0] = crc(payload)
            messages.append(
                can.Message(arbitration_id=frame_id, is_extended_id=False, data=payload, dlc=length)
            )
        out.append(messages)
    return out


#: Rounds of the side-by-side timing (each: one publisher run, then one baseline run).
ROUNDS = 7


def _cpu_us(run: Callable[[], object], samples: int) -> float:
    """One run, microseconds of process CPU per sample."""
    start = time.process_time()
    run()
    return 1e6 * (time.process_time() - start) / samples


def side_by_side(
    first: Callable[[], object], second: Callable[[], object], samples: int, rounds: int = ROUNDS
) -> tuple[list[float], list[float]]:
    """Per-sample CPU of ``first`` and ``second``, timed in turn, ``rounds`` times each."""
    a: list[float] = []
    b: list[float] = []
    for _ in range(rounds):
        a.append(_cpu_us(first, samples))
        b.append(_cpu_us(second, samples))
    return a, b


def run(args: argparse.Namespace) -> int:
    samples = args.samples if args.samples is not None else (2000 if args.quick else 6000)
    if not 100 <= samples <= 100_000:
        raise UsageError(f"--samples: value {samples} outside [100, 100000]")
    items = estimates(samples, args.seed)
    codec = Codec()
    packed = hand_packed(codec, Publisher(codec, rate_hz=RATE_HZ), items)

    def publish_all() -> list[list[can.Message]]:
        publisher = Publisher(codec, rate_hz=RATE_HZ)
        return [publisher.frames(estimate) for estimate in items]

    ours, theirs = publish_all(), baseline(packed)
    differ = sum(
        [bytes(m.data) for m in a] != [bytes(m.data) for m in b]
        for a, b in zip(ours, theirs, strict=True)
    )
    frames = sum(len(f) for f in ours)
    ours_us, base_us = side_by_side(publish_all, lambda: baseline(packed), len(items))
    ratios = sorted(a / b for a, b in zip(ours_us, base_us, strict=True))
    ratio = statistics.median(ratios)
    met = "met" if ratio <= TARGET_RATIO else "NOT met"
    print(
        f"publisher: {len(items)} samples of seed-9 ({frames} frames), {os.cpu_count()} cores; "
        f"{ROUNDS} rounds side by side, process CPU"
    )
    print(
        f"  Publisher.frames   best {min(ours_us):7.1f}  median {statistics.median(ours_us):7.1f}"
        " us/sample"
    )
    print(
        f"  hand-packed bytes  best {min(base_us):7.1f}  median {statistics.median(base_us):7.1f}"
        " us/sample (same payloads, CRC, can.Message)"
    )
    print(
        f"  ratio, median of the rounds {ratio:.2f}x (rounds {ratios[0]:.2f}x to "
        f"{ratios[-1]:.2f}x; target at most {TARGET_RATIO:g}x: {met})"
    )
    if differ:
        print(f"result: WRONG, {differ} samples whose frames differ from the hand-packed ones")
        return 1
    print("result: correct, every frame equal to the hand-packed one")
    return 0
