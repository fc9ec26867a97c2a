"""Where a benchmark writes its results: checked before it runs, never created silently.

A campaign can run for an hour; an output path it cannot write must be refused before the
first flight, not after the last one, when the results would be lost.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from gateway.cli import UsageError


def _cannot_write(option: str, path: Path, error: OSError) -> UsageError:
    reason = error.strerror or str(error)
    return UsageError(f"{option}: cannot write {str(path)!r}: {reason}")


def _existing_parent(option: str, path: Path) -> Path:
    parent = path.parent
    if not parent.is_dir():
        raise UsageError(
            f"{option}: directory {str(parent)!r} of {str(path)!r} does not exist "
            "(it is not created)"
        )
    return parent


def _probe_directory(option: str, directory: Path) -> None:
    """Create and remove a file in ``directory``: the one test that writing will work."""
    try:
        handle, name = tempfile.mkstemp(prefix=".accelgw-probe-", dir=directory)
    except OSError as error:
        raise _cannot_write(option, directory, error) from error
    os.close(handle)
    os.unlink(name)


def check_output_file(option: str, value: str) -> Path:
    """The path of an output file, once it is known that the file can be written.

    Parameters
    ----------
    option : str
        The option's name, for the message (``"--json"``).
    value : str
        The path given.

    Returns
    -------
    Path
        The path; an existing file is left as it is until the results are written.

    Raises
    ------
    UsageError
        The path is a directory, its directory does not exist (it is not created), or the
        file cannot be created or opened for writing.
    """
    path = Path(value)
    if path.is_dir():
        raise UsageError(f"{option}: {value!r} is a directory; give a file name")
    _existing_parent(option, path)
    if path.exists():
        try:  # append mode opens for writing without changing a byte
            with open(path, "a", encoding="utf-8"):
                pass
        except OSError as error:
            raise _cannot_write(option, path, error) from error
        return path
    try:  # exclusive creation: the probe never replaces a file that appeared meanwhile
        with open(path, "x", encoding="utf-8"):
            pass
    except OSError as error:
        raise _cannot_write(option, path, error) from error
    path.unlink()
    return path


def check_output_directory(option: str, value: str) -> Path:
    """The path of an output directory that exists or whose parent does, and is writable.

    The directory itself is created when the results are written; its parents never are.

    Raises
    ------
    UsageError
        The path exists and is not a directory, its parent does not exist, or no file can be
        created in it (or in its parent when it does not exist yet).
    """
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option}: {value!r} exists and is not a directory")
    target = path if path.is_dir() else _existing_parent(option, path)
    _probe_directory(option, target)
    return path
