"""Do two campaign JSON files (``accelgw bench fdir --json``) report the same outcomes?

::

    python -m gateway.bench.compare BEFORE.json AFTER.json

The campaign's outcomes are deterministic (seeded, sorted, keys sorted); only its top-level
``"timing"`` section holds wall-clock figures. This compares everything else, value for value,
and prints the paths that differ (at most `MAX_LISTED`). A speed change that keeps behaviour
must exit 0 here. Exit codes: 0 same outcomes, 1 different, 2 a file that cannot be read.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

#: Top-level sections left out of the comparison (wall-clock figures).
TIMING_KEYS: tuple[str, ...] = ("timing",)
#: Differences printed before the rest are only counted.
MAX_LISTED = 20


def outcomes(document: dict[str, Any]) -> dict[str, Any]:
    """The document without its timing sections."""
    return {k: v for k, v in document.items() if k not in TIMING_KEYS}


def differences(before: Any, after: Any, path: str = "") -> Iterator[str]:
    """Paths (``.cells[3].detected``) where two JSON values differ, with both values."""
    if isinstance(before, dict) and isinstance(after, dict):
        for key in sorted(set(before) | set(after)):
            where = f"{path}.{key}"
            if key not in before:
                yield f"{where}: only in the second file"
            elif key not in after:
                yield f"{where}: only in the first file"
            else:
                yield from differences(before[key], after[key], where)
    elif isinstance(before, list) and isinstance(after, list):
        if len(before) != len(after):
            yield f"{path}: {len(before)} entries against {len(after)}"
        for i, (a, b) in enumerate(zip(before, after, strict=False)):
            yield from differences(a, b, f"{path}[{i}]")
    elif not _same(before, after):
        yield f"{path}: {before!r} against {after!r}"


def _same(before: Any, after: Any) -> bool:
    """Equal values of one JSON type (1 and 1.0 differ; NaN, as json writes it, is NaN)."""
    if type(before) is not type(after):
        return False
    if isinstance(before, float) and before != before:
        return bool(after != after)
    return bool(before == after)


def _load(path: str) -> dict[str, Any]:
    text = Path(path).read_text(encoding="utf-8")
    document = json.loads(text)
    if not isinstance(document, dict):
        raise ValueError(f"{path}: not a JSON object")
    return document


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m gateway.bench.compare",
        description="compare two campaign JSON files without their timing section",
    )
    parser.add_argument("before", help="JSON of the first run")
    parser.add_argument("after", help="JSON of the second run")
    args = parser.parse_args(argv)
    try:
        before, after = _load(args.before), _load(args.after)
    except (OSError, ValueError) as error:
        print(f"compare: error: {error}", file=sys.stderr)
        return 2
    found = list(differences(outcomes(before), outcomes(after)))
    if not found:
        print(f"same outcomes ({', '.join(TIMING_KEYS)} left out)")
        return 0
    for line in found[:MAX_LISTED]:
        print(line)
    if len(found) > MAX_LISTED:
        print(f"... and {len(found) - MAX_LISTED} more differences")
    print(f"different outcomes: {len(found)} differences")
    return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
