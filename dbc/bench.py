"""Micro-benchmark of the codec: CPU time per frame of `Codec.encode` and `Codec.decode`.

``python -m dbc.bench`` encodes and decodes one typical frame of every message of the
packaged DBC, first with the codec's own packing (bit positions precomputed from the DBC),
then through cantools' ``Message.encode``, and prints the best of five runs of each, in
microseconds of process CPU time per frame. A benchmark reports; it never fails.
"""

from __future__ import annotations

import argparse
import functools
import time
from collections.abc import Callable, Sequence

from dbc.codec import Codec, SignalValue

__all__ = ["main", "typical_values"]


def typical_values(codec: Codec, name: str) -> dict[str, SignalValue]:
    """Values for every signal of ``name`` but the CRC: the lower limit, or a table name."""
    values: dict[str, SignalValue] = {}
    for sig in codec.message(name).signals:
        if sig.name == "CRC":
            continue
        low, high = codec.limits(name, sig.name)
        if sig.is_float:
            values[sig.name] = 1.0 if low <= 1.0 <= high else float(low)
        elif low <= 0.0 <= high:
            values[sig.name] = 0 if float(sig.scale) == 1.0 else 0.0
        else:
            values[sig.name] = int(low) if float(sig.scale) == 1.0 else float(low)
    return values


def _best(call: Callable[[], object], repeat: int) -> float:
    """Best of five runs of ``repeat`` calls, seconds of CPU per call."""
    times = []
    for _ in range(5):
        start = time.process_time()
        for _ in range(repeat):
            call()
        times.append((time.process_time() - start) / repeat)
    return min(times)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; prints one line per message and path."""
    parser = argparse.ArgumentParser(prog="python -m dbc.bench", description=__doc__)
    parser.add_argument("--repeat", type=int, default=2000, help="calls per run (10 to 1e6)")
    args = parser.parse_args(argv)
    if not 10 <= args.repeat <= 1_000_000:
        parser.error(f"--repeat: {args.repeat} outside [10, 1000000]")
    packed = Codec()
    plain = Codec()
    plain._packed.clear()  # every message through cantools' Message.encode
    print(f"{'message':<18} {'encode':>8} {'cantools':>9} {'decode':>8}  (us CPU per frame)")
    for name in packed.names:
        values = typical_values(packed, name)
        data = packed.encode(name, values)
        frame_id = packed.frame_id(name)
        ours = _best(functools.partial(packed.encode, name, values), args.repeat)
        theirs = _best(functools.partial(plain.encode, name, values), args.repeat)
        decode = _best(functools.partial(packed.decode, frame_id, data), args.repeat)
        print(f"{name:<18} {ours * 1e6:8.1f} {theirs * 1e6:9.1f} {decode * 1e6:8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
