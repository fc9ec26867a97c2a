"""``accelgw demo``: the main job on an embedded default.

Until the daemon exists this prints the structural analysis of every preset.
"""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "demo", help="run the main job on the embedded default"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gateway.commands import analyze

    return analyze.run(argparse.Namespace(layouts=[], json=False, command="demo"))
