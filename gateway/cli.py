"""The ``accelgw`` command line: one module per subcommand under gateway.commands.

Bad input never produces a traceback: the problem goes to stderr as one line and the exit
code is 2 (argparse's convention for usage errors).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from fdir.errors import FdirError

#: Subcommand -> module under gateway.commands that registers it, in the order
#: ``accelgw --help`` lists them. Several subcommands may share one module.
COMMANDS: dict[str, str] = {
    "analyze": "analyze",
    "synthesize": "synthesize",
    "demo": "demo",
    "bench": "bench",
    "journal": "journal",
    "run": "run",
    "config": "config",
    "status": "operator",
    "recalibrate": "operator",
    "scale": "operator",
    "exclude": "operator",
    "include": "operator",
    "reset-faults": "operator",
    "install-units": "units",
    "simulate": "simulate",
}

EXIT_USAGE = 2


class UsageError(Exception):
    """A command-line argument outside its admissible range."""


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage dump) and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``only`` (a subcommand), just its module is imported and registered.

    Importing one subcommand's module (and its dependencies) per run keeps start-up short and
    keeps one subcommand's problems from touching the others.
    """
    parser = _Parser(
        prog="accelgw",
        description="Fault-tolerant, self-calibrating accelerometer module on a CAN bus.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    names = list(COMMANDS) if only is None else [only]
    registered: set[str] = set()
    for name in names:
        module_name = COMMANDS[name]
        if module_name in registered:
            continue
        registered.add(module_name)
        module = importlib.import_module(f"gateway.commands.{module_name}")
        module.register(sub)
    return parser


def _chosen_command(argv: Sequence[str]) -> str | None:
    """The subcommand named on the command line, when it is one of ours."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    arguments = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_chosen_command(arguments))
    args = parser.parse_args(arguments)
    try:
        result: int = args.func(args)
    except (UsageError, FdirError) as error:
        print(f"accelgw {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # output piped into head: not an error of ours
        return 0
    except KeyboardInterrupt:
        return 130
    return result


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
