"""Start-up of the command line against loading numpy, side by side in one run.

::

    python -m gateway.bench.startup [--runs 5] [--before DIR]

Each round starts, in turn, a fresh interpreter for ``python -c "import numpy"`` (the
baseline) and for every measured command (``accelgw --help``, ``accelgw analyze seed-9``, run
as ``python -m gateway.cli`` from the source tree), so a change of the machine's load touches
all of them alike. Printed: the median wall-clock time of each over ``--runs`` rounds and its
ratio to the baseline's median. With ``--before DIR`` (a checkout of an older commit) the
same commands also run from that tree in the same rounds, for a before/after comparison.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

#: The measured commands: label -> arguments of ``python -m gateway.cli``.
COMMANDS: dict[str, tuple[str, ...]] = {
    "accelgw --help": ("--help",),
    "accelgw analyze seed-9": ("analyze", "seed-9"),
}
BASELINE = 'python -c "import numpy"'
MAX_RUNS = 100


def _time(argv: Sequence[str], cwd: Path) -> float:
    """Wall-clock seconds of one run of ``argv`` (its output discarded; it must succeed)."""
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=True)
    return time.perf_counter() - t0


def measure(runs: int, trees: dict[str, Path]) -> dict[str, list[float]]:
    """Seconds of every run of the baseline and of each command from each tree, interleaved."""
    python = sys.executable
    jobs: dict[str, tuple[list[str], Path]] = {BASELINE: ([python, "-c", "import numpy"], Path())}
    for tree_label, tree in trees.items():
        for label, args in COMMANDS.items():
            jobs[f"{label}{tree_label}"] = ([python, "-m", "gateway.cli", *args], tree)
    times: dict[str, list[float]] = {label: [] for label in jobs}
    for _ in range(runs):
        for label, (argv, cwd) in jobs.items():
            times[label].append(_time(argv, cwd))
    return times


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m gateway.bench.startup",
        description="start-up of accelgw commands against python -c 'import numpy'",
    )
    parser.add_argument("--runs", type=int, default=5, help="rounds (default 5)")
    parser.add_argument("--before", type=Path, default=None, help="older source tree as well")
    args = parser.parse_args(argv)
    if not 1 <= args.runs <= MAX_RUNS:
        print(f"startup: error: runs: {args.runs!r} outside 1..{MAX_RUNS}", file=sys.stderr)
        return 2
    trees = {"": Path.cwd()}
    if args.before is not None:
        if not (args.before / "gateway" / "cli.py").is_file():
            print(
                f"startup: error: before: {str(args.before)!r} holds no gateway/cli.py",
                file=sys.stderr,
            )
            return 2
        trees = {" (before)": args.before.resolve(), " (now)": Path.cwd()}
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(
        f"start-up: medians of {args.runs} rounds; {os.cpu_count()} cores, load average "
        f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at the start"
    )
    times = measure(args.runs, trees)
    base = statistics.median(times[BASELINE])
    for label, values in times.items():
        median = statistics.median(values)
        print(f"{label:<36} median {median:6.3f} s  {median / base:5.2f}x the baseline")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
