"""The ``accelgw`` command line: one module per subcommand under gateway.commands.

Bad input never produces a traceback: the problem goes to stderr as one line and the exit
code is 2 (argparse's convention for usage errors). SIGTERM ends a command the way Ctrl-C
does (its resources are released on the way out), with exit code 128 + the signal number.
Every command logs through one setup (gateway.logsetup), chosen with ``--log-level``.

Importing this module limits the BLAS library to one thread (`limit_blas_threads`) unless the
user chose a thread count: it must happen before numpy loads. This module imports neither
fdir nor numpy itself; a subcommand that needs them loads them when it runs.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from collections.abc import Iterator, MutableMapping, Sequence
from contextlib import contextmanager
from types import FrameType
from typing import Any, NoReturn

from gateway.errors import UsageError as UsageError  # re-exported: the subcommands' error
from gateway.logsetup import DEFAULT_LEVEL, LEVEL_NAMES, LoggingSetup
from gateway.terminal import printable

#: Environment variables that set the thread count of the BLAS libraries numpy may use
#: (OpenBLAS reads the first three in this order; MKL its own and OMP_NUM_THREADS).
BLAS_THREAD_VARIABLES: tuple[str, ...] = (
    "OPENBLAS_NUM_THREADS",
    "GOTO_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
)


def limit_blas_threads(environ: MutableMapping[str, str]) -> bool:
    """Set every BLAS thread count to 1 in ``environ``, unless the user set any of them.

    The pipeline's matrix products are small (at most a block of 4096 samples times a
    27 x 9 matrix): on a BLAS thread pool they cost far more in hand-over than they gain,
    above all on a loaded machine (measured: 7.7 ms with OpenBLAS's threads against 0.16 ms
    with one). The campaign runs in parallel over processes (``--jobs``) instead. Takes
    effect only if numpy has not been loaded yet in this process; child processes inherit it.

    Parameters
    ----------
    environ : mutable mapping
        The process environment (``os.environ``).

    Returns
    -------
    bool
        True when the variables were set, False when the user's own choice was kept.
    """
    if any(name in environ for name in BLAS_THREAD_VARIABLES):
        return False
    for name in BLAS_THREAD_VARIABLES:
        environ[name] = "1"
    return True


# before anything imports numpy (gateway.logsetup and gateway.terminal do not)
limit_blas_threads(os.environ)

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
    "monitor": "monitor",
    "record": "record",
    "replay": "replay",
    "install-units": "units",
    "simulate": "simulate",
}

#: Subcommand -> its one-line help, so that ``accelgw --help`` lists the subcommands without
#: importing their modules (each module's register() gives the same text; a test compares
#: them). A subcommand missing here is imported for the listing instead.
COMMAND_HELP: dict[str, str] = {
    "analyze": "structural analysis of sensor layouts (presets or JSON layout files)",
    "synthesize": "structure synthesis: catalogue enumeration and the optimised layout for N",
    "demo": "simulated rig and the gateway service on a virtual bus (the main job)",
    "bench": "run a benchmark (pipeline, drivers, fdir, ... or all)",
    "journal": "print the journal of device writes (intents, results, reconciliations)",
    "run": "the gateway daemon: source, FDIR, publisher, write-back, control socket",
    "config": "print an example configuration or check one",
    "status": "the running daemon's mode and sensors",
    "recalibrate": "estimate a sensor's scale factor now (eq. 6 window); write it with --apply",
    "scale": "read or set scale factors",
    "exclude": "take a sensor out of the solution",
    "include": "give an excluded sensor back to the solution",
    "reset-faults": "clear the fault verdicts of one sensor or all",
    "monitor": "live view of the daemon (control socket) or of the bus (DBC) in a terminal",
    "record": "record the bus to a log file (.log candump -L, .asc, .blf, .csv) until stopped",
    "replay": "replay a recorded bus log (.log candump -L, .asc, .blf, .csv, .db) through the "
    "pipeline",
    "install-units": "install the systemd units accelgw.service and accelgw@.service",
    "simulate": "simulated rig of CANopen nodes on a bus, for a gateway in another process",
}

#: Options of the top-level parser that take a value (they come before the subcommand).
GLOBAL_VALUE_OPTIONS: tuple[str, ...] = ("--log-level",)

EXIT_USAGE = 2
#: Signals that end a command like Ctrl-C does (SIGINT keeps Python's own handler).
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGTERM,)


class Terminated(KeyboardInterrupt):
    """A stop signal (SIGTERM) arrived: unwinds like Ctrl-C, so every ``with`` and ``finally``
    releases what it holds (buses, threads, temporary directories)."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"terminated by {signal.Signals(signum).name}")
        self.signum = signum


@contextmanager
def stop_signals_interrupt() -> Iterator[None]:
    """While inside, SIGTERM raises `Terminated` in the main thread; handlers restored after.

    Only the first signal raises: a second one during the clean-up it started is ignored, so
    the clean-up completes. Outside the main thread (signals cannot be handled there) this
    does nothing.
    """
    raised = False

    def handler(signum: int, _frame: FrameType | None) -> None:
        nonlocal raised
        if raised:
            return
        raised = True
        raise Terminated(signum)

    try:
        previous = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def package_version() -> str:
    """The installed accelgw distribution's version (package metadata)."""
    # importlib.metadata takes about 0.1 s to load and read: only `--version` pays for it
    from importlib import metadata

    try:
        return metadata.version("accelgw")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


class _VersionAction(argparse.Action):
    """``--version``: the package's version, looked up only when the option is given."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        kwargs.setdefault("help", "show the program's version and exit")
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: object,
        option_string: str | None = None,
    ) -> None:
        sys.stdout.write(f"accelgw {package_version()}\n")  # on stdout, as argparse's own
        parser.exit()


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
        # global options in full: an abbreviation would hide the subcommand from
        # _chosen_command (and would change meaning when an option is added)
        allow_abbrev=False,
    )
    parser.add_argument("--version", action=_VersionAction)
    parser.add_argument(
        "--log-level",
        type=str.lower,
        choices=LEVEL_NAMES,
        default=None,  # None: the command's own default (the daemon's comes from its file)
        metavar="LEVEL",
        help=f"log records from this level on, to stderr ({', '.join(LEVEL_NAMES)}; "
        f"default {DEFAULT_LEVEL})",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    # a module one of whose subcommands has no help text here is imported for the listing,
    # and then registers all of its subcommands itself
    imported_for_listing = {COMMANDS[c] for c in COMMANDS if c not in COMMAND_HELP}
    registered: set[str] = set()
    for name in list(COMMANDS) if only is None else [only]:
        module_name = COMMANDS[name]
        if module_name in registered:
            continue
        if only is None and module_name not in imported_for_listing:
            # the listing only: when chosen after all, main() parses again with its module
            entry = sub.add_parser(name, help=COMMAND_HELP[name], add_help=False)
            entry.add_argument("arguments", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
            continue
        registered.add(module_name)
        module = importlib.import_module(f"gateway.commands.{module_name}")
        module.register(sub)
    return parser


def _chosen_command(argv: Sequence[str]) -> str | None:
    """The subcommand named on the command line, when it is one of ours."""
    values_to_skip = 0
    for arg in argv:
        if values_to_skip:  # the value of a global option, not a subcommand
            values_to_skip -= 1
            continue
        if arg in GLOBAL_VALUE_OPTIONS:
            values_to_skip = 1
            continue
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def error_line(command: str, error: BaseException) -> str:
    """The one line printed for a refused command (control characters of names removed)."""
    return printable(f"accelgw {command}: error: {error}")


def main(argv: Sequence[str] | None = None) -> int:
    arguments = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_chosen_command(arguments))
    args = parser.parse_args(arguments)
    if getattr(args, "func", None) is None:  # parsed by a listing entry: parse with its module
        args = build_parser(args.command).parse_args(arguments)
    with LoggingSetup(args.log_level or DEFAULT_LEVEL), stop_signals_interrupt():
        try:
            result: int = args.func(args)
        except UsageError as error:
            print(error_line(args.command, error), file=sys.stderr)
            return EXIT_USAGE
        except BrokenPipeError:  # output piped into head: not an error of ours
            return 0
        except Terminated as stop:
            return 128 + stop.signum
        except KeyboardInterrupt:
            return 130
        except Exception as error:
            if not _is_fdir_error(error):
                raise
            print(error_line(args.command, error), file=sys.stderr)
            return EXIT_USAGE
    return result


def _is_fdir_error(error: Exception) -> bool:
    """Whether ``error`` is fdir's refusal of bad input (`fdir.errors.FdirError`).

    Asked without importing fdir: its package loads numpy, which the operator commands
    (``status``, ``scale``, ...) never need and which costs them most of their start-up
    (seconds under emulation). Only a command that imported fdir can have raised its error.
    """
    errors = sys.modules.get("fdir.errors")
    return errors is not None and isinstance(error, errors.FdirError)


if __name__ == "__main__":  # pragma: no cover
    # ``python -m gateway.cli`` runs this file as __main__, a second copy of the module whose
    # UsageError is not the one the subcommands raise: run the imported module's main
    from gateway.cli import main as imported_main

    sys.exit(imported_main())
