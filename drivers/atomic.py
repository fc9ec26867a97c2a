"""Atomic replacement of a small file: temporary file, fsync, rename, fsync of the directory."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from drivers.errors import StoreFileError

__all__ = ["atomic_write_text"]


def atomic_write_text(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` so that a reader sees the old or the new file, never a mix.

    The text goes to a temporary file in the same directory (same file system, so the rename
    is atomic), which is flushed and fsync'ed before ``os.replace``; the directory is then
    fsync'ed so the rename itself is durable. On failure the old file is untouched and the
    temporary file is removed.
    """
    directory = path.parent
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as error:
        raise StoreFileError(f"{path}: cannot create a temporary file: {error}") from error
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as error:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise StoreFileError(f"{path}: cannot write: {error}") from error
    try:
        dir_fd = os.open(directory, os.O_RDONLY)
    except OSError as error:
        raise StoreFileError(f"{directory}: cannot open directory to sync: {error}") from error
    try:
        os.fsync(dir_fd)
    except OSError as error:
        raise StoreFileError(f"{directory}: cannot sync directory: {error}") from error
    finally:
        os.close(dir_fd)
