"""``accelgw config example`` and ``accelgw config check FILE``: the daemon's configuration.

``example`` prints a complete file, every key at its default with one line saying what it
does; ``check`` validates a file and prints every problem (key, value, admissible range),
exit code 2 when there is any.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from gateway.config import ConfigError, example_config, load_config


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "config", help="print an example configuration or check one", description=__doc__
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", parser_class=type(parser))
    actions.required = True
    example = actions.add_parser("example", help="a complete commented file at the defaults")
    example.set_defaults(func=_example)
    check = actions.add_parser("check", help="validate a file; every problem on its own line")
    check.add_argument("file", help="the TOML configuration file")
    check.set_defaults(func=_check)


def _example(args: argparse.Namespace) -> int:
    sys.stdout.write(example_config())
    return 0


def _check(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.file)
    except ConfigError as error:
        for problem in error.problems:
            print(f"accelgw config check: error: {problem}", file=sys.stderr)
        return 2
    print(
        f"{args.file}: valid ({config.source.kind} source on {config.source.interface} "
        f"{config.source.channel}, layout {config.layout.file or config.layout.preset}, "
        f"write-back {config.writeback.policy})"
    )
    return 0
