"""The systemd service notification protocol (``sd_notify``) in plain stdlib socket code.

A ``Type=notify`` service tells the service manager how it is doing by sending datagrams of
``KEY=value`` lines to the Unix socket named by the ``NOTIFY_SOCKET`` environment variable:
``READY=1`` once it serves, ``STATUS=...`` a line for ``systemctl status``, ``WATCHDOG=1`` to
keep the watchdog (``WatchdogSec=``) from killing it, ``RELOADING=1`` and ``STOPPING=1``
around a reload and a shutdown. Outside systemd the variable is absent and every call is a
no-op, so the daemon runs the same code from a shell.

```python
notifier = SystemdNotifier()          # NOTIFY_SOCKET from the environment, or disabled
notifier.ready("9/9 nodes answering")
interval = watchdog_interval_s()      # None without WatchdogSec=
notifier.watchdog()                   # from the cycle loop, about every interval / 2
```

Sending never raises and never blocks: a datagram the manager cannot take now is dropped,
counted in :attr:`SystemdNotifier.send_errors` and logged the first time only (a daemon must
not stall its cycle loop, nor fill its journal, because the service manager is busy).
"""

from __future__ import annotations

import logging
import os
import re
import socket
import threading
import time

__all__ = ["STATUS_MAX_CHARS", "SystemdNotifier", "watchdog_interval_s"]

logger = logging.getLogger(__name__)

#: Longest STATUS= text sent; longer lines are cut (``systemctl status`` shows one line).
STATUS_MAX_CHARS = 200
#: Longest socket path a Unix socket address can hold (``sun_path`` less its NUL).
_SUN_PATH_MAX = 107
#: Variable names the protocol uses: upper-case letters, digits and underscores.
_KEY = re.compile(r"[A-Z][A-Z0-9_]*\Z")
#: C0 and C1 control characters and DEL: never part of a status line.
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]+")


def _address(path: str) -> str:
    """The socket address of ``path``: ``@name`` is ``name`` in the abstract namespace."""
    return "\0" + path[1:] if path.startswith("@") else path


def _check_path(path: str) -> str | None:
    """Why ``path`` cannot be a notification socket, or None when it can."""
    if not (path.startswith("/") or path.startswith("@")):
        return "must be an absolute path or '@' and an abstract socket name"
    if path == "@":
        return "names no abstract socket after '@'"
    if "\0" in path:
        return "contains a NUL character"
    if len(path.encode()) > _SUN_PATH_MAX:
        return f"is {len(path.encode())} bytes long, at most {_SUN_PATH_MAX}"
    return None


class SystemdNotifier:
    """Sends service notifications to systemd (or does nothing outside it).

    Parameters
    ----------
    socket_path : str, optional
        The notification socket: an absolute path, or ``@name`` for the abstract namespace.
        By default the ``NOTIFY_SOCKET`` environment variable; when that is absent or empty
        the notifier is disabled and every call returns False without doing anything. A bad
        ``NOTIFY_SOCKET`` is logged and disables the notifier (the daemon still runs).

    Attributes
    ----------
    enabled : bool
        True when there is a socket to send to.
    socket_path : str or None
        The socket sent to.
    sent : int
        Datagrams sent.
    send_errors : int
        Datagrams that could not be sent (and messages refused before sending).

    Raises
    ------
    ValueError
        When an explicit ``socket_path`` is not a usable socket address.
    """

    def __init__(self, socket_path: str | None = None) -> None:
        explicit = socket_path is not None
        path = socket_path if explicit else os.environ.get("NOTIFY_SOCKET", "")
        problem = _check_path(path) if path else None
        if problem is not None:
            if explicit:
                raise ValueError(f"socket_path: {path!r} {problem}")
            logger.warning("NOTIFY_SOCKET %r %s: systemd notifications disabled", path, problem)
            path = ""
        self.socket_path: str | None = path or None
        self.enabled: bool = self.socket_path is not None
        self.sent = 0
        self.send_errors = 0
        self._lock = threading.Lock()
        self._socket: socket.socket | None = None
        self._error_logged = False

    # ---------------------------------------------------------------- the messages
    def notify(self, **fields: str | int) -> bool:
        """Send one datagram of ``KEY=value`` lines, in the order given.

        Returns True when the datagram was handed to the socket; False when disabled, when a
        field is not sendable (a key not upper case, a value with a newline), or when the send
        failed. Never raises.
        """
        if not self.enabled or not fields:
            return False
        lines = []
        for key, value in fields.items():
            text = str(value)
            if not _KEY.match(key) or "\n" in text:
                self._failed(f"field {key}={text!r} is not a KEY=value line")
                return False
            lines.append(f"{key}={text}")
        return self._send(("\n".join(lines) + "\n").encode())

    def ready(self, status: str | None = None) -> bool:
        """``READY=1``: start-up (or a reload) is complete; with an optional status line."""
        if status is None:
            return self.notify(READY=1)
        return self.notify(READY=1, STATUS=_status_line(status))

    def status(self, text: str) -> bool:
        """``STATUS=``: one line, control characters replaced by spaces, at most
        :data:`STATUS_MAX_CHARS` characters."""
        return self.notify(STATUS=_status_line(text))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the service is alive; send it more often than the watchdog interval."""
        return self.notify(WATCHDOG=1)

    def reloading(self) -> bool:
        """``RELOADING=1`` with ``MONOTONIC_USEC``: a reload began; send :meth:`ready` after it.

        systemd 253 and later want the monotonic time of the reload with it (to tell one reload
        from the next); older versions ignore the extra field.
        """
        usec = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        return self.notify(RELOADING=1, MONOTONIC_USEC=usec)

    def stopping(self) -> bool:
        """``STOPPING=1``: a shutdown began."""
        return self.notify(STOPPING=1)

    def close(self) -> None:
        """Close the socket (a later message opens a new one). Safe to call twice."""
        with self._lock:
            sock, self._socket = self._socket, None
        if sock is not None:
            sock.close()

    def __enter__(self) -> SystemdNotifier:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ---------------------------------------------------------------- plumbing
    def _send(self, payload: bytes) -> bool:
        assert self.socket_path is not None
        address = _address(self.socket_path)
        try:
            with self._lock:
                if self._socket is None:
                    # non-blocking: a busy service manager must never stall the cycle loop
                    self._socket = socket.socket(
                        socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC
                    )
                    self._socket.setblocking(False)
                self._socket.sendto(payload, address)
                self.sent += 1
        except OSError as error:
            self._failed(f"send to {self.socket_path}: {error}")
            return False
        return True

    def _failed(self, why: str) -> None:
        with self._lock:
            self.send_errors += 1
            first = not self._error_logged
            self._error_logged = True
        if first:  # once: a manager that went away must not flood the log at the cycle rate
            logger.warning("systemd notification not sent (%s); further failures only counted", why)


def _status_line(text: str) -> str:
    """``text`` as one status line: control characters become spaces, then cut to length."""
    line = _CONTROL.sub(" ", str(text)).strip()
    if len(line) > STATUS_MAX_CHARS:
        line = line[: STATUS_MAX_CHARS - 3].rstrip() + "..."
    return line


def watchdog_interval_s() -> float | None:
    """The service watchdog interval from the environment, in seconds; None without one.

    systemd sets ``WATCHDOG_USEC`` (microseconds) when the unit has ``WatchdogSec=``, and
    ``WATCHDOG_PID`` to the process that must send ``WATCHDOG=1``: when that is another
    process (a child that inherited the environment) there is no watchdog for this one.
    Unparsable or non-positive values mean no watchdog (and are logged).
    """
    raw_usec = os.environ.get("WATCHDOG_USEC", "").strip()
    if not raw_usec:
        return None
    raw_pid = os.environ.get("WATCHDOG_PID", "").strip()
    if raw_pid:
        try:
            pid = int(raw_pid)
        except ValueError:
            logger.warning("WATCHDOG_PID: %r is not a process id; no watchdog", raw_pid)
            return None
        if pid != os.getpid():
            return None
    try:
        usec = int(raw_usec)
    except ValueError:
        logger.warning("WATCHDOG_USEC: %r is not an integer; no watchdog", raw_usec)
        return None
    if usec <= 0:
        logger.warning("WATCHDOG_USEC: %d must be > 0; no watchdog", usec)
        return None
    return usec / 1e6
