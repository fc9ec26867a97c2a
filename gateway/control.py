"""The daemon's control socket: operator requests in, one reply each, and the watch stream out.

A Unix stream socket carrying newline-delimited JSON. Every request is one JSON object with a
``"cmd"`` string and the command's fields; every reply is one line, ``{"ok": true, ...}`` or
``{"ok": false, "error": "<one line>", "code": "refused" | "usage" | "internal"}``. The server
bounds what it reads (size and time), tells from the peer's credentials (``SO_PEERCRED``) who may
use the write commands, and hands each well-formed request to a handler that the gateway service
supplies: it knows nothing of sensors or pipelines. ``{"cmd": "watch", "every": N}`` turns a
connection into a stream of the reports the cycle thread passes to `ControlServer.broadcast`,
through a bounded queue per client, so that a client which stops reading is dropped instead of
slowing the cycle. The protocol, as users see it, is in docs/control.md.

```python
def handle(command: str, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
    sensor = require_str(request, "sensor")          # ControlUsage names field, value, limit
    ...
    return {"sensor": sensor, "scale_factor": 1.000123}

server = ControlServer(path, handle, commands={"status": False, "exclude": True}).start()
server.broadcast(report)                             # from the cycle thread; never blocks
server.close()
```

One thread per connected client (at most ``max_clients``), plus the accepting thread. The
handler is called from the clients' threads, several at once: it must be thread-safe.
"""

from __future__ import annotations

import contextlib
import enum
import grp
import json
import logging
import math
import os
import pwd
import queue
import select
import socket
import stat
import struct
import threading
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import Any

__all__ = [
    "CODE_INTERNAL",
    "CODE_REFUSED",
    "CODE_USAGE",
    "COUNTER_NAMES",
    "MAX_WATCH_EVERY",
    "WATCH",
    "Caller",
    "ControlRefused",
    "ControlServer",
    "ControlSocketError",
    "ControlUsage",
    "Handler",
    "LineReader",
    "LineTooLong",
    "encode_line",
    "flag",
    "in_group",
    "one_line",
    "optional_float",
    "optional_int",
    "optional_str",
    "require_float",
    "require_str",
]

logger = logging.getLogger(__name__)

#: The command the server answers itself: the connection becomes a stream of reports.
WATCH = "watch"
#: Largest ``every`` of a watch request (one report in a million is already a rare sight).
MAX_WATCH_EVERY = 1_000_000

CODE_REFUSED = "refused"
CODE_USAGE = "usage"
CODE_INTERNAL = "internal"

#: Keys of `ControlServer.counters`. ``clients`` and ``watchers`` are the connections open now;
#: the others count since start.
COUNTER_NAMES: tuple[str, ...] = (
    "clients",
    "connections",
    "requests",
    "refused",
    "bad_requests",
    "internal_errors",
    "watchers",
    "watchers_dropped",
    "timeouts",
    "busy",
)

#: Longest socket path Linux accepts: sun_path is 108 bytes with its terminating NUL.
MAX_SOCKET_PATH_BYTES = 107

_UCRED = struct.Struct("3i")  # struct ucred of SO_PEERCRED: pid, uid, gid
_SHOWN_CHARS = 60  # a value quoted in an error message is cut to this
_RECV_BYTES = 65536
# How often an idle watch connection looks whether its client is still there, and how long
# close() waits for the clients' threads: neither is on the cycle's path.
_WATCH_POLL_S = 0.5
_CLOSE_JOIN_S = 2.0
_LIMITS = {
    "max_request_bytes": (64, 16 * 1024 * 1024),
    "max_clients": (1, 4096),
    "watch_queue": (1, 1_000_000),
}


@dataclass(frozen=True)
class Caller:
    """Who sent a request: the peer process's credentials, read from the socket.

    Attributes
    ----------
    uid, gid, pid : int
        The connecting process's effective user and group and its process id (``SO_PEERCRED``).
    may_write : bool
        Whether the write commands are open to it: uid 0, the daemon's own uid, or a member of
        the operator group (primary or supplementary).
    """

    uid: int
    gid: int
    pid: int
    may_write: bool


class ControlRefused(Exception):
    """The daemon will not do what was asked (permission, state, limits). Exit code 1 at the CLI.

    The message is one line saying why.
    """


class ControlUsage(Exception):
    """A request field the command does not accept. Exit code 2 at the CLI.

    The message is one line naming the field, the value and the limit.
    """


class ControlSocketError(OSError):
    """The control socket cannot be set up: path in use, not a socket, group unknown."""


class LineTooLong(Exception):
    """More bytes than the limit arrived without a newline."""


Handler = Callable[[str, Mapping[str, Any], Caller], dict[str, Any]]


# -- request fields, for handlers ----------------------------------------------------------------


def one_line(text: str) -> str:
    """``text`` with every run of whitespace (newlines included) folded into one space."""
    return " ".join(text.split())


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= _SHOWN_CHARS else text[: _SHOWN_CHARS - 3] + "..."


def optional_str(request: Mapping[str, Any], name: str, *, max_chars: int = 64) -> str | None:
    """Field ``name`` as a non-empty string of at most ``max_chars``, or None when absent/null.

    Raises
    ------
    ControlUsage
        The field is not such a string.
    """
    value = request.get(name)
    if value is None:
        return None
    if not isinstance(value, str) or not 1 <= len(value) <= max_chars:
        raise ControlUsage(
            f"{name}: {_show(value)} is not allowed (a string of 1 to {max_chars} characters)"
        )
    return value


def require_str(request: Mapping[str, Any], name: str, *, max_chars: int = 64) -> str:
    """Field ``name`` as a non-empty string of at most ``max_chars``; ControlUsage otherwise."""
    value = optional_str(request, name, max_chars=max_chars)
    if value is None:
        raise ControlUsage(f"{name}: missing (a string of 1 to {max_chars} characters)")
    return value


def optional_float(
    request: Mapping[str, Any], name: str, *, low: float, high: float
) -> float | None:
    """Field ``name`` as a finite number in [low, high], or None when absent/null.

    Raises
    ------
    ControlUsage
        The field is not a number (booleans are not), not finite, or outside [low, high].
    """
    value = request.get(name)
    if value is None:
        return None
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or not low <= value <= high
    ):
        raise ControlUsage(f"{name}: {_show(value)} is not allowed (a number in [{low}, {high}])")
    return float(value)


def require_float(request: Mapping[str, Any], name: str, *, low: float, high: float) -> float:
    """Field ``name`` as a finite number in [low, high]; ControlUsage otherwise."""
    value = optional_float(request, name, low=low, high=high)
    if value is None:
        raise ControlUsage(f"{name}: missing (a number in [{low}, {high}])")
    return value


def optional_int(request: Mapping[str, Any], name: str, *, low: int, high: int) -> int | None:
    """Field ``name`` as an integer in [low, high], or None when absent/null; else ControlUsage."""
    value = request.get(name)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ControlUsage(f"{name}: {_show(value)} is not allowed (an integer in [{low}, {high}])")
    return value


def flag(request: Mapping[str, Any], name: str, *, default: bool = False) -> bool:
    """Field ``name`` as a boolean (``default`` when absent/null); ControlUsage otherwise."""
    value = request.get(name)
    if value is None:
        return default
    if not isinstance(value, bool):
        raise ControlUsage(f"{name}: {_show(value)} is not allowed (true or false)")
    return value


# -- lines on the wire ---------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    """``value`` as plain JSON data: numpy values by their ``tolist``, non-finite floats as null
    (strict JSON has no NaN), enums by name."""
    if value is None or isinstance(value, str | bool | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(item) for item in value]
    if isinstance(value, enum.Enum):
        return value.name
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars
    if callable(tolist):
        return _plain(tolist())
    raise TypeError(f"a {type(value).__name__} cannot be sent as JSON")


def encode_line(message: Mapping[str, Any]) -> bytes:
    """One message as a line of strict, ASCII-only JSON ending in a newline.

    Raises
    ------
    TypeError
        A value that has no JSON form.
    """
    text = json.dumps(_plain(message), separators=(",", ":"), allow_nan=False)
    return text.encode("ascii") + b"\n"


def _error_line(code: str, message: str) -> bytes:
    return encode_line({"ok": False, "error": one_line(message) or code, "code": code})


class LineReader:
    """Newline-delimited lines from a stream socket, each at most ``max_bytes`` long.

    Bytes after a newline are kept for the next line, so requests may be pipelined.
    """

    def __init__(self, conn: socket.socket, max_bytes: int) -> None:
        self._conn = conn
        self._max_bytes = max_bytes
        self._buffer = bytearray()

    def readline(self, deadline: float | None) -> bytes | None:
        """The next line without its newline; None at end of stream with nothing pending.

        Unterminated bytes at the end of the stream are returned as a last line.

        Parameters
        ----------
        deadline : float or None
            `time.monotonic` instant by which the line must be complete; None waits for ever.

        Raises
        ------
        LineTooLong
            More than ``max_bytes`` arrived without a newline.
        TimeoutError
            The deadline passed first.
        OSError
            The connection failed.
        """
        while True:
            end = self._buffer.find(b"\n")
            if end >= 0:
                if end > self._max_bytes:
                    raise LineTooLong
                line = bytes(self._buffer[:end])
                del self._buffer[: end + 1]
                return line
            if len(self._buffer) > self._max_bytes:
                raise LineTooLong
            if deadline is None:
                self._conn.settimeout(None)
            else:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError
                self._conn.settimeout(remaining)
            chunk = self._conn.recv(_RECV_BYTES)
            if not chunk:
                if not self._buffer:
                    return None
                line = bytes(self._buffer)
                self._buffer.clear()
                return line
            self._buffer += chunk


# -- permissions ---------------------------------------------------------------------------------


def _peer(conn: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of the process at the other end of a Unix socket."""
    raw = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size)
    pid, uid, gid = _UCRED.unpack(raw)
    return pid, uid, gid


def _group_id(name: str, field: str) -> int:
    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        raise ControlSocketError(
            f"{field}: unknown group {name!r} (not in the group database)"
        ) from None


def in_group(uid: int, gid: int, group_gid: int) -> bool:
    """Whether a process of ``uid``/``gid`` belongs to group ``group_gid``.

    SO_PEERCRED carries only the primary group of the process, so the supplementary ones come
    from the user's entry in the group database.
    """
    if gid == group_gid:
        return True
    try:
        user = pwd.getpwuid(uid)
    except KeyError:  # a uid without a name has no supplementary groups to look up
        return False
    return group_gid in os.getgrouplist(user.pw_name, user.pw_gid)


# -- the server ----------------------------------------------------------------------------------


@dataclass(eq=False)
class _Watcher:
    """One watch connection: its queue of encoded reports, filled by broadcast."""

    conn: socket.socket
    caller: Caller
    every: int
    lines: queue.Queue[bytes | None]
    seen: int = 0
    dropped: bool = False


@dataclass(eq=False)
class _Session:
    conn: socket.socket
    thread: threading.Thread | None = None


@dataclass(frozen=True)
class _WatchRequest:
    every: int


def _check_limit(name: str, value: int) -> None:
    low, high = _LIMITS[name]
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{name}: {value!r} is not allowed (an integer in [{low}, {high}])")


class ControlServer:
    """The control socket's server; see the module docstring.

    Parameters
    ----------
    path : str or os.PathLike
        Where the socket file goes. Its directory must exist.
    handler : Handler
        ``handler(command, fields, caller) -> reply fields`` for every well-formed request of a
        command in ``commands``; ``fields`` is the request without ``"cmd"`` (read-only). It may
        raise ControlRefused or ControlUsage; any other exception is answered as ``internal``
        and logged, and the server carries on.
    commands : Mapping[str, bool]
        Command name -> whether it needs write permission. ``watch`` is the server's own.
    mode : int
        Permission bits of the socket file (connecting needs write permission on it).
    group : str or None
        Group given the socket file; None keeps the daemon's.
    operator_group : str or None
        Members of this group may use the write commands; None: only the privileged uids.
    max_request_bytes : int
        Longest request line; a longer one is answered ``usage`` and the connection closed.
    request_timeout_s : float
        Time a client has for each request line (from connecting, or from its last reply), and
        for taking a reply; a client that runs out is disconnected and counted in ``timeouts``.
    max_clients : int
        Connections served at once; one more is answered ``refused`` and closed (``busy``).
    watch_queue : int
        Reports waiting for one watch client; a client with a full queue is dropped.
    privileged_uids : Collection[int] or None
        Uids that may write whatever their groups; None: uid 0 and the daemon's own uid.
    """

    path: Path

    def __init__(
        self,
        path: str | os.PathLike[str],
        handler: Handler,
        *,
        commands: Mapping[str, bool],
        mode: int = 0o660,
        group: str | None = None,
        operator_group: str | None = None,
        max_request_bytes: int = 65536,
        request_timeout_s: float = 5.0,
        max_clients: int = 32,
        watch_queue: int = 64,
        privileged_uids: Collection[int] | None = None,
    ) -> None:
        self.path = Path(path)
        encoded = os.fsencode(self.path)
        if not 1 <= len(encoded) <= MAX_SOCKET_PATH_BYTES:
            raise ValueError(
                f"path: {str(self.path)!r} is {len(encoded)} bytes long "
                f"(a Unix socket path is 1 to {MAX_SOCKET_PATH_BYTES} bytes)"
            )
        if isinstance(mode, bool) or not isinstance(mode, int) or not 0 <= mode <= 0o777:
            raise ValueError(f"mode: {mode!r} is not allowed (permission bits 0o000 to 0o777)")
        if (
            isinstance(request_timeout_s, bool)
            or not isinstance(request_timeout_s, int | float)
            or not 0 < request_timeout_s <= 3600
        ):
            raise ValueError(
                f"request_timeout_s: {request_timeout_s!r} is not allowed (seconds in (0, 3600])"
            )
        _check_limit("max_request_bytes", max_request_bytes)
        _check_limit("max_clients", max_clients)
        _check_limit("watch_queue", watch_queue)
        for name in commands:
            if not isinstance(name, str) or not name or name == WATCH:
                raise ValueError(
                    f"commands: {name!r} is not allowed (a non-empty name other than {WATCH!r})"
                )
        self._handler = handler
        self._commands = dict(commands)
        self._mode = mode
        self._group = group
        self._operator_group = operator_group
        self._operator_gid: int | None = None
        self._max_request_bytes = max_request_bytes
        self._request_timeout_s = float(request_timeout_s)
        self._max_clients = max_clients
        self._watch_queue = watch_queue
        self._privileged = frozenset(
            (0, os.geteuid()) if privileged_uids is None else privileged_uids
        )
        # The lock guards the sets and counters below; it is never held during I/O.
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(COUNTER_NAMES, 0)
        self._sessions: set[_Session] = set()
        # Replaced, never mutated, so broadcast reads it without the lock.
        self._watchers: tuple[_Watcher, ...] = ()
        self._closing = threading.Event()
        self._closed = False
        self._listener: socket.socket | None = None
        self._wake: tuple[socket.socket, socket.socket] | None = None
        self._accept_thread: threading.Thread | None = None
        self._identity: tuple[int, int] | None = None  # (st_dev, st_ino) of our socket file

    # -- life cycle ------------------------------------------------------------------------------

    def start(self) -> ControlServer:
        """Bind the socket, set its mode and group, and start accepting clients.

        A socket file left by a dead daemon is removed; one that something still listens on is
        not, nor is any other kind of file.

        Raises
        ------
        ControlSocketError
            Path in use or not a socket, unknown group, or the group cannot be given.
        OSError
            Binding failed (directory missing or not writable).
        """
        if self._listener is not None or self._closed:
            raise RuntimeError("a ControlServer starts once")
        group_gid = None if self._group is None else _group_id(self._group, "group")
        if self._operator_group is not None:
            self._operator_gid = _group_id(self._operator_group, "operator_group")
        self._remove_stale()
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        bound = False
        try:
            listener.bind(os.fspath(self.path))
            bound = True
            # Nobody can connect before listen(), so the mode and group are in place first.
            os.chmod(self.path, self._mode)
            if group_gid is not None:
                try:
                    os.chown(self.path, -1, group_gid)
                except OSError as error:
                    raise ControlSocketError(
                        f"group: cannot give the socket to group {self._group!r}: {error.strerror}"
                    ) from None
            info = os.lstat(self.path)
            self._identity = (info.st_dev, info.st_ino)
            listener.listen(min(self._max_clients, socket.SOMAXCONN))
            listener.setblocking(False)
        except BaseException:
            listener.close()
            if bound:  # our own file; a failed bind may have met someone else's
                with contextlib.suppress(OSError):
                    self.path.unlink()
            raise
        self._listener = listener
        self._wake = socket.socketpair()
        self._accept_thread = threading.Thread(
            target=self._accept_loop, name="control-accept", daemon=True
        )
        self._accept_thread.start()
        logger.info("control socket listening on %s (mode %04o)", self.path, self._mode)
        return self

    def _remove_stale(self) -> None:
        try:
            info = os.lstat(self.path)
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(info.st_mode):
            raise ControlSocketError(f"path: {self.path} exists and is not a socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        probe.settimeout(1.0)
        try:
            probe.connect(os.fspath(self.path))
        except ConnectionRefusedError:  # nobody listens: a dead daemon's socket
            logger.info("removing stale control socket %s", self.path)
            self.path.unlink(missing_ok=True)
            return
        except FileNotFoundError:
            return
        except OSError as error:  # a listener with a full backlog answers EAGAIN or times out
            raise ControlSocketError(
                f"path: {self.path} is in use ({error.strerror or 'no answer'})"
            ) from None
        finally:
            probe.close()
        raise ControlSocketError(f"path: {self.path} is in use by a running process")

    def close(self) -> None:
        """Stop accepting, disconnect every client and unlink the socket file. Safe twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            sessions = list(self._sessions)
            watchers = self._watchers
        self._closing.set()
        if self._wake is not None:
            with contextlib.suppress(OSError):
                self._wake[1].send(b"x")
        if self._accept_thread is not None:
            self._accept_thread.join()
        if self._listener is not None:
            self._listener.close()
            self._unlink_own_socket()
        if self._wake is not None:
            for end in self._wake:
                end.close()
        # A watcher sends what it has queued, then meets the end mark; a request session
        # blocked reading is woken by the shutdown.
        streaming = set()
        for watcher in watchers:
            try:
                watcher.lines.put_nowait(None)
                streaming.add(watcher.conn)
            except queue.Full:
                pass
        for session in sessions:
            if session.conn not in streaming:
                _shut(session.conn)
        deadline = time.monotonic() + _CLOSE_JOIN_S
        for session in sessions:
            if session.thread is not None:
                session.thread.join(max(0.0, deadline - time.monotonic()))
                if session.thread.is_alive():  # a watcher stuck sending to its client
                    _shut(session.conn)
        logger.info("control socket %s closed", self.path)

    def _unlink_own_socket(self) -> None:
        # Only our own file: a successor may already have bound a new socket at this path.
        try:
            info = os.lstat(self.path)
        except FileNotFoundError:
            return
        if (info.st_dev, info.st_ino) == self._identity:
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> ControlServer:
        return self if self._listener is not None else self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- what the service calls ------------------------------------------------------------------

    def broadcast(self, report: Mapping[str, Any]) -> None:
        """Queue ``report`` for every watch client due one; never blocks.

        A client whose queue is full is dropped (its connection shut) and counted in
        ``watchers_dropped``. Call it from one thread (the cycle's). A report that has no JSON
        form is logged and skipped.
        """
        watchers = self._watchers
        if not watchers:
            return
        line: bytes | None = None
        for watcher in watchers:
            if watcher.dropped:
                continue
            watcher.seen += 1
            if watcher.seen % watcher.every:
                continue
            if line is None:
                try:
                    line = encode_line(report)
                except (TypeError, ValueError):
                    logger.exception("control: a report could not be encoded; not broadcast")
                    return
            try:
                watcher.lines.put_nowait(line)
            except queue.Full:
                self._drop(watcher)

    @property
    def watching(self) -> bool:
        """Whether a watch client is connected now (the cycle asks before building a report).

        Read without the lock: the watchers are a tuple replaced whole, never changed in place.
        """
        return bool(self._watchers)

    def counters(self) -> dict[str, int]:
        """The server's `COUNTER_NAMES`: clients and watchers now, the rest since start."""
        with self._lock:
            counts = dict(self._counts)
            counts["clients"] = len(self._sessions)
            counts["watchers"] = len(self._watchers)
        return counts

    # -- accepting -------------------------------------------------------------------------------

    def _count(self, name: str) -> None:
        with self._lock:
            self._counts[name] += 1

    def _accept_loop(self) -> None:
        assert self._listener is not None and self._wake is not None
        listener, wake = self._listener, self._wake[0]
        while not self._closing.is_set():
            readable, _, _ = select.select([listener, wake], [], [])
            if wake in readable:
                return
            try:
                conn, _ = listener.accept()
            except (BlockingIOError, InterruptedError):
                continue
            except OSError as error:  # out of file descriptors: back off instead of spinning
                logger.warning("control: accept failed: %s", error)
                self._closing.wait(0.1)
                continue
            self._admit(conn)

    def _admit(self, conn: socket.socket) -> None:
        session = _Session(conn)
        with self._lock:
            busy = len(self._sessions) >= self._max_clients
            if busy:
                self._counts["busy"] += 1
            else:
                self._sessions.add(session)
                self._counts["connections"] += 1
        if busy:
            logger.warning("control: refused a client, %d connected", self._max_clients)
            with contextlib.suppress(OSError):
                conn.setblocking(False)
                conn.send(
                    _error_line(
                        CODE_REFUSED,
                        f"busy: {self._max_clients} clients connected (limit max_clients="
                        f"{self._max_clients})",
                    )
                )
            conn.close()
            return
        session.thread = threading.Thread(
            target=self._serve, args=(session,), name="control-client", daemon=True
        )
        session.thread.start()

    # -- one client ------------------------------------------------------------------------------

    def _caller(self, conn: socket.socket) -> Caller:
        pid, uid, gid = _peer(conn)
        may_write = uid in self._privileged or (
            self._operator_gid is not None and in_group(uid, gid, self._operator_gid)
        )
        return Caller(uid=uid, gid=gid, pid=pid, may_write=may_write)

    def _serve(self, session: _Session) -> None:
        conn = session.conn
        try:
            caller = self._caller(conn)
            logger.debug("control: client pid %d uid %d connected", caller.pid, caller.uid)
            self._converse(conn, caller)
        except Exception:  # one client's trouble must not reach the others
            logger.exception("control: a client session failed")
        finally:
            conn.close()
            with self._lock:
                self._sessions.discard(session)

    def _send(self, conn: socket.socket, line: bytes) -> bool:
        """Send one line within the request timeout; False when the client is gone or stuck."""
        try:
            conn.settimeout(self._request_timeout_s)
            conn.sendall(line)
        except TimeoutError:
            self._count("timeouts")
            return False
        except OSError:
            return False
        return True

    def _converse(self, conn: socket.socket, caller: Caller) -> None:
        reader = LineReader(conn, self._max_request_bytes)
        while not self._closing.is_set():
            try:
                line = reader.readline(time.monotonic() + self._request_timeout_s)
            except LineTooLong:
                self._count("requests")
                self._count("bad_requests")
                limit = self._max_request_bytes
                self._send(
                    conn,
                    _error_line(
                        CODE_USAGE,
                        f"request: longer than {limit} bytes (limit max_request_bytes={limit})",
                    ),
                )
                return
            except TimeoutError:
                self._count("timeouts")
                timeout = self._request_timeout_s
                self._send(
                    conn,
                    _error_line(
                        CODE_USAGE,
                        f"request: none complete within {timeout:g} s "
                        f"(limit request_timeout_s={timeout:g})",
                    ),
                )
                return
            except OSError:
                return
            if line is None:
                return
            self._count("requests")
            answer = self._answer(line, caller)
            if isinstance(answer, _WatchRequest):
                self._stream(conn, caller, answer.every)
                return
            if not self._send(conn, answer):
                return

    def _answer(self, line: bytes, caller: Caller) -> bytes | _WatchRequest:
        """The reply line to one request line, or the watch it asks for."""
        command = "?"
        try:
            command, fields = self._parse(line)
            if command == WATCH:
                every = optional_int(fields, "every", low=1, high=MAX_WATCH_EVERY)
                return _WatchRequest(1 if every is None else every)
            if self._commands[command] and not caller.may_write:
                raise ControlRefused(
                    f"{command}: not permitted for uid {caller.uid} (write commands are for "
                    f"{self._who_may_write()})"
                )
            reply = self._handler(command, MappingProxyType(fields), caller)
            if not isinstance(reply, dict):
                raise TypeError(f"the handler returned a {type(reply).__name__}, not a dict")
            return encode_line({"ok": True, **{k: v for k, v in reply.items() if k != "ok"}})
        except ControlRefused as refusal:
            self._count("refused")
            # a refusal is the protocol working (the caller is told); the log keeps a record
            logger.info(
                "control: %s refused to uid %d pid %d: %s",
                command,
                caller.uid,
                caller.pid,
                refusal,
            )
            return _error_line(CODE_REFUSED, str(refusal))
        except ControlUsage as usage:
            self._count("bad_requests")
            logger.info("control: bad request from uid %d: %s", caller.uid, usage)
            return _error_line(CODE_USAGE, str(usage))
        except Exception as error:
            self._count("internal_errors")
            logger.exception("control: command %s from uid %d failed", command, caller.uid)
            return _error_line(
                CODE_INTERNAL,
                f"{command}: internal error in the daemon ({type(error).__name__}: {error}); "
                "see its log",
            )

    def _parse(self, line: bytes) -> tuple[str, dict[str, Any]]:
        """(command, fields) of one request line; ControlUsage for anything else."""
        try:
            text = line.decode("utf-8")
        except UnicodeDecodeError as error:
            raise ControlUsage(
                f"request: not UTF-8 text (byte {error.start} is {line[error.start]:#04x})"
            ) from None
        if not text.strip():
            raise ControlUsage('request: empty line (a request is {"cmd": NAME, ...})')
        try:
            request = json.loads(text)
        except RecursionError:
            raise ControlUsage("request: JSON nested too deeply") from None
        except ValueError as error:  # JSONDecodeError, or an integer of too many digits
            raise ControlUsage(f"request: not valid JSON ({one_line(str(error))})") from None
        if not isinstance(request, dict):
            raise ControlUsage(
                f"request: a JSON {type(request).__name__} is not allowed "
                '(a JSON object {"cmd": NAME, ...})'
            )
        command = request.pop("cmd", None)
        if command is None:
            raise ControlUsage('cmd: missing (a request is {"cmd": NAME, ...})')
        known = ", ".join(sorted([*self._commands, WATCH]))
        if not isinstance(command, str) or (command != WATCH and command not in self._commands):
            raise ControlUsage(f"cmd: unknown command {_show(command)} (known: {known})")
        return command, request

    def _who_may_write(self) -> str:
        who = ["root" if uid == 0 else f"uid {uid}" for uid in sorted(self._privileged)]
        if self._operator_group is not None:
            who.append(f"members of group {self._operator_group!r}")
        if not who:
            return "nobody"
        return who[0] if len(who) == 1 else ", ".join(who[:-1]) + " or " + who[-1]

    # -- watch -----------------------------------------------------------------------------------

    def _stream(self, conn: socket.socket, caller: Caller, every: int) -> None:
        watcher = _Watcher(conn, caller, every, queue.Queue(maxsize=self._watch_queue))
        # Registered before the ack, so a report broadcast once the client has the ack reaches it.
        with self._lock:
            if self._closed:  # close() has handed out its end marks already
                return
            self._watchers = (*self._watchers, watcher)
        try:
            if not self._send(conn, encode_line({"ok": True, "watching": True, "every": every})):
                return
            self._pump(conn, watcher)
        finally:
            with self._lock:
                self._watchers = tuple(w for w in self._watchers if w is not watcher)
            if watcher.dropped:
                logger.warning(
                    "control: dropped watch client pid %d uid %d (it read too slowly)",
                    caller.pid,
                    caller.uid,
                )

    def _pump(self, conn: socket.socket, watcher: _Watcher) -> None:
        """Send the watcher's queued reports until it goes away, is dropped or we close."""
        while not watcher.dropped:
            try:
                line = watcher.lines.get(timeout=_WATCH_POLL_S)
            except queue.Empty:
                if self._closing.is_set() or self._peer_gone(conn):
                    return
                continue
            if line is None:  # close(): everything queued before it has been sent
                return
            try:
                conn.settimeout(self._request_timeout_s)
                conn.sendall(line)
            except TimeoutError:  # the client stopped reading and its socket buffer is full
                self._drop(watcher)
                return
            except OSError:
                return

    def _peer_gone(self, conn: socket.socket) -> bool:
        """Whether the watch client closed its end; what it sends meanwhile is discarded."""
        try:
            readable, _, _ = select.select([conn], [], [], 0)
            return bool(readable) and not conn.recv(_RECV_BYTES)
        except OSError:
            return True

    def _drop(self, watcher: _Watcher) -> None:
        with self._lock:
            if watcher.dropped:
                return
            watcher.dropped = True
            self._counts["watchers_dropped"] += 1
        # Wakes the client's thread if it is blocked sending; shutdown itself never blocks.
        _shut(watcher.conn)


def _shut(conn: socket.socket) -> None:
    """Shut both directions of a connection another thread may be using; close stays theirs."""
    with contextlib.suppress(OSError):
        conn.shutdown(socket.SHUT_RDWR)
