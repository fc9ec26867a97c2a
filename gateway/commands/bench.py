"""``accelgw bench TARGET``: the benchmarks (see gateway.bench)."""

from __future__ import annotations

import argparse
import importlib
from typing import Any

from gateway.bench import TARGETS


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "bench", help="run a benchmark (pipeline, drivers, fdir, ... or all)"
    )
    targets = parser.add_subparsers(dest="target", metavar="TARGET", parser_class=type(parser))
    targets.required = True
    for name, module_name in TARGETS.items():
        module = importlib.import_module(module_name)
        target = targets.add_parser(name, help=plain_first_line(module.__doc__ or ""))
        module.add_arguments(target)
        target.set_defaults(func=module.run)
    everything = targets.add_parser(
        "all", help="every benchmark in its quick form, one after another"
    )
    everything.set_defaults(func=run_all)


def plain_first_line(docstring: str) -> str:
    """A docstring's first line as help text: without the reST literal and role markup."""
    lines = docstring.strip().splitlines()
    return (lines[0] if lines else "").replace("``", "").replace("`", "")


def run_all(args: argparse.Namespace) -> int:
    status = 0
    for name, module_name in TARGETS.items():
        module = importlib.import_module(module_name)
        parser = argparse.ArgumentParser(prog=f"accelgw bench {name}")
        module.add_arguments(parser)
        quick = ["--quick"] if any(a.dest == "quick" for a in parser._actions) else []
        print(f"== accelgw bench {name} {' '.join(quick)}".rstrip(), flush=True)
        status = max(status, int(module.run(parser.parse_args(quick))))
    return status
