"""``accelgw install-units``: put the systemd units in place, started by this accelgw.

The package ships ``accelgw.service`` (one daemon) and the template ``accelgw@.service`` (one
daemon per CAN interface, ``/etc/accelgw/INTERFACE.toml``) with a placeholder in ExecStart;
this command writes them under ``PREFIX/etc/systemd/system`` with the path of the installed
``accelgw`` program there, and prints what it did and the systemctl commands that follow.
``--dry-run`` prints the units and writes nothing; ``--prefix`` stages them elsewhere (a
package build, a test).
"""

from __future__ import annotations

import argparse
import grp
import importlib.resources
import os
import re
import shutil
import sys
from pathlib import Path
from typing import Any

from drivers.atomic import atomic_write_text
from drivers.errors import StoreFileError
from gateway.cli import UsageError

__all__ = ["OPERATOR_GROUP", "UNIT_NAMES", "install_units", "installed_program", "render_unit"]

#: The unit files the package ships (gateway/units).
UNIT_NAMES: tuple[str, ...] = ("accelgw.service", "accelgw@.service")
#: The group of the units' SupplementaryGroups= (the operators of the control socket).
OPERATOR_GROUP = "accelgw"
#: Where the units go under the prefix.
UNIT_DIR = Path("etc/systemd/system")
_PLACEHOLDER = "@ACCELGW@"
#: Characters ExecStart would split on or misread in a program path.
_UNSAFE = re.compile(r"[\s\"'\\;$]")
#: Exit code of a refused installation (a file that cannot be written).
EXIT_REFUSED = 1


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "install-units",
        help="install the systemd units accelgw.service and accelgw@.service",
        description=__doc__,
    )
    parser.add_argument(
        "--prefix",
        default="/",
        metavar="DIR",
        help="root under which etc/systemd/system is written (default /)",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="print the units and where they would go"
    )
    parser.add_argument(
        "--program",
        default=None,
        metavar="PATH",
        help="the accelgw program ExecStart runs (default: the one installed beside this Python)",
    )
    parser.set_defaults(func=run)


def installed_program() -> Path:
    """The ``accelgw`` script of this installation: beside the running Python, else on PATH.

    Raises
    ------
    UsageError
        When neither exists (a source checkout run without installing the package).
    """
    beside = Path(sys.executable).parent / "accelgw"
    if beside.is_file():
        return beside.absolute()
    found = shutil.which("accelgw")
    if found is None:
        raise UsageError(
            f"program: no accelgw script beside {sys.executable} nor on PATH; install the "
            "package (pip install .) or give --program PATH"
        )
    return Path(found).absolute()


def _check_program(program: Path) -> str:
    text = str(program)
    if not program.is_absolute():
        raise UsageError(f"program: {text!r} must be an absolute path (systemd runs it as is)")
    if not (program.is_file() and os.access(program, os.X_OK)):
        raise UsageError(f"program: {text!r} is not an executable file")
    if _UNSAFE.search(text):
        raise UsageError(
            f"program: {text!r} contains a space, quote, backslash, ';' or '$' "
            "that ExecStart would misread"
        )
    return text.replace("%", "%%")  # '%' starts a systemd specifier


def render_unit(name: str, program: Path) -> str:
    """The text of unit ``name`` (one of :data:`UNIT_NAMES`) starting ``program``."""
    if name not in UNIT_NAMES:
        raise UsageError(f"unit: {name!r} is not one of {', '.join(UNIT_NAMES)}")
    template = importlib.resources.files("gateway").joinpath("units", name).read_text("utf-8")
    return template.replace(_PLACEHOLDER, _check_program(program))


def install_units(prefix: Path, program: Path, *, dry_run: bool = False) -> list[str]:
    """Write (or with ``dry_run`` only describe) every unit under ``prefix``; the report lines.

    Raises
    ------
    UsageError
        A program path ExecStart cannot carry.
    StoreFileError
        A unit file that cannot be written (permissions, read-only file system).
    """
    directory = prefix / UNIT_DIR
    lines: list[str] = []
    for name in UNIT_NAMES:
        text = render_unit(name, program)
        target = directory / name
        old = target.read_text("utf-8") if target.is_file() else None
        change = "new" if old is None else ("unchanged" if old == text else "replaced")
        if dry_run:
            lines.append(f"would write {target} ({change}):")
            lines.extend("    " + line for line in text.splitlines())
            continue
        if change != "unchanged":
            try:
                directory.mkdir(parents=True, exist_ok=True)
                atomic_write_text(target, text)
                target.chmod(0o644)  # the temporary file it was made from is private
            except OSError as error:
                raise StoreFileError(f"{target}: cannot write: {error}") from error
        lines.append(f"wrote {target} ({change}; ExecStart {program})")
    return lines


def _next_steps(prefix: Path) -> list[str]:
    steps = []
    try:
        grp.getgrnam(OPERATOR_GROUP)
    except KeyError:
        steps.append(f"groupadd --system {OPERATOR_GROUP}    # the operators' group (needed)")
    steps += [
        "mkdir -p /etc/accelgw && accelgw config example > /etc/accelgw/accelgw.toml",
        "systemctl daemon-reload",
        "systemctl enable --now accelgw.service",
        "# or one daemon per CAN interface, configured by /etc/accelgw/can0.toml:",
        "systemctl enable --now accelgw@can0.service",
    ]
    if prefix.resolve() != Path("/"):
        return [f"staged under {prefix}; once the units are in /etc/systemd/system:", *steps]
    return ["next:", *steps]


def run(args: argparse.Namespace) -> int:
    prefix = Path(args.prefix)
    if not prefix.is_absolute():
        prefix = prefix.absolute()
    program = Path(args.program) if args.program is not None else installed_program()
    try:
        lines = install_units(prefix, program, dry_run=args.dry_run)
    except StoreFileError as error:
        print(f"accelgw install-units: refused: {error}", file=sys.stderr)
        return EXIT_REFUSED
    for line in [*lines, *_next_steps(prefix)]:
        print(line)
    return 0
