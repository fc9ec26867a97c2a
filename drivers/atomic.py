"""Atomic replacement of a small file: temporary file, fsync, rename, fsync of the directory."""

from __future__ import annotations

import contextlib
import logging
import os
import stat
import tempfile
import threading
import time
from pathlib import Path

from drivers.errors import StoreFileError

__all__ = ["atomic_write_text"]

logger = logging.getLogger(__name__)

_umask_lock = threading.Lock()

#: A temporary file of ours this old is a leftover of a writer that was killed between creating
#: and renaming it; a live writer holds one for milliseconds (an fsync), never this long.
STALE_TEMPORARY_S = 60.0


def atomic_write_text(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` so that a reader sees the old or the new file, never a mix.

    The text goes to a temporary file in the same directory (same file system, so the rename
    is atomic), which is flushed and fsync'ed before ``os.replace``; the directory is then
    fsync'ed so the rename itself is durable. On failure the old file is untouched and the
    temporary file is removed.

    The replacement keeps the permission bits, owner and group of the file it replaces; a new
    file gets the mode ``open()`` would give it (0666 less the umask). When ``path`` is a
    symbolic link, the link is kept and its target is replaced (the temporary file then lives
    in the target's directory).

    Raises
    ------
    StoreFileError
        The file cannot be written, or its owner or group cannot be kept (a file owned by
        someone else is never silently taken over).
    """
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))  # write through the link to what it points at
    try:
        existing: os.stat_result | None = path.stat()
    except FileNotFoundError:
        existing = None
    except OSError as error:
        raise StoreFileError(f"{path}: cannot stat: {error}") from error
    directory = path.parent
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as error:
        raise StoreFileError(f"{path}: cannot create a temporary file: {error}") from error
    handle = None
    try:
        _copy_metadata(fd, existing)
        handle = os.fdopen(fd, "w", encoding="utf-8")  # owns fd from here on
        with handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as error:
        if handle is None:
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise StoreFileError(f"{path}: cannot write: {error}") from error
    _sync_directory(directory)
    _remove_stale_temporaries(directory, path.name)


def _copy_metadata(fd: int, existing: os.stat_result | None) -> None:
    """Give the temporary file ``fd`` the mode (and owner) of the file it will replace.

    mkstemp creates 0600: the replacement gets the old file's metadata before it is visible,
    so no reader ever sees the file with the wrong mode or owner.
    """
    if existing is None:
        os.fchmod(fd, 0o666 & ~_umask())
        return
    os.fchmod(fd, stat.S_IMODE(existing.st_mode))
    created = os.fstat(fd)  # its group may come from a set-group-ID directory
    if (created.st_uid, created.st_gid) != (existing.st_uid, existing.st_gid):
        os.fchown(fd, existing.st_uid, existing.st_gid)


def _sync_directory(directory: Path) -> None:
    """fsync ``directory``, so that a rename in it is durable."""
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


def _remove_stale_temporaries(directory: Path, name: str) -> None:
    """Delete ``.NAME.*.tmp`` files older than `STALE_TEMPORARY_S` (best effort).

    A writer killed (``kill -9``, power loss) after `tempfile.mkstemp` and before the rename
    leaves its temporary file behind; without this, each such event would leave one more.
    """
    now = time.time()
    for leftover in directory.glob(f".{name}.*.tmp"):
        with contextlib.suppress(OSError):  # gone already, or not ours to delete
            if now - leftover.stat().st_mtime > STALE_TEMPORARY_S:
                leftover.unlink()
                logger.info("removed %s, left by an interrupted write", leftover)


def _umask() -> int:
    """The process's umask.

    Linux shows it in /proc; elsewhere it can only be read by setting it, so that is done
    briefly, to a strict value (a file another thread creates meanwhile gets fewer rights,
    never more) and under a lock.
    """
    with (
        contextlib.suppress(OSError, ValueError),
        open("/proc/self/status", encoding="ascii") as status,
    ):
        for line in status:
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    with _umask_lock:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask
