"""The client side of the control socket: one request and its reply, or a watch stream.

```python
client = ControlClient("/run/accelgw/control.sock")
reply = client.request("scale-get", sensor="S1")     # {"ok": True, ...}
for report in client.watch(every=10):                # one dict per 10th report
    ...
```

A reply with ``"ok": false`` becomes the exception of its code: ControlRefused (``refused``),
ControlUsage (``usage``), ControlFailed (``internal``); a daemon that cannot be reached or does
not speak the protocol becomes DaemonUnreachable. The protocol is in docs/control.md.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gateway.control import (
    CODE_REFUSED,
    CODE_USAGE,
    MAX_WATCH_EVERY,
    WATCH,
    ControlRefused,
    ControlUsage,
    LineReader,
    LineTooLong,
    encode_line,
    one_line,
)

__all__ = ["DEFAULT_SOCKET", "ControlClient", "ControlFailed", "DaemonUnreachable"]

#: Where the daemon listens unless configured otherwise (systemd's RuntimeDirectory=accelgw).
DEFAULT_SOCKET = "/run/accelgw/control.sock"

#: Longest reply line accepted: a status of nine sensors is a few kilobytes.
MAX_REPLY_BYTES = 16 * 1024 * 1024


class DaemonUnreachable(Exception):
    """No daemon answers at the socket, or what answers does not speak the protocol (exit 3)."""


class ControlFailed(Exception):
    """The daemon failed inside while serving the request (reply code ``internal``; exit 1)."""


class ControlClient:
    """Requests to the daemon's control socket, one connection each.

    Parameters
    ----------
    path : str or os.PathLike
        The daemon's control socket.
    timeout : float
        Seconds allowed to connect and to get each reply (a ``recalibrate`` waits for its
        window: give it the window plus a margin).
    """

    def __init__(self, path: str | os.PathLike[str], timeout: float = 10.0) -> None:
        if (
            isinstance(timeout, bool)
            or not isinstance(timeout, int | float)
            or not math.isfinite(timeout)
            or timeout <= 0
        ):
            raise ValueError(f"timeout: {timeout!r} is not allowed (seconds, finite and > 0)")
        self.path = Path(path)
        self.timeout = float(timeout)

    def request(self, cmd: str, **fields: Any) -> dict[str, Any]:
        """Send ``{"cmd": cmd, **fields}`` and return the reply (``"ok"`` is true in it).

        Raises
        ------
        DaemonUnreachable
            Nothing listens, the connection failed, or no reply came within the timeout.
        ControlRefused, ControlUsage, ControlFailed
            The daemon answered ``refused``, ``usage`` or ``internal``.
        """
        line = encode_line({"cmd": cmd, **fields})
        with self._connect() as conn:
            deadline = time.monotonic() + self.timeout
            self._send(conn, line)
            return self._reply(LineReader(conn, MAX_REPLY_BYTES), deadline)

    def watch(self, every: int = 1) -> Iterator[dict[str, Any]]:
        """Every ``every``-th report the daemon broadcasts, until it closes the stream.

        The connection is made at the first ``next()``. The stream ends (the iterator stops)
        when the daemon stops or drops this client for reading too slowly.

        Raises
        ------
        ValueError
            ``every`` is not an integer in [1, MAX_WATCH_EVERY].
        DaemonUnreachable, ControlRefused, ControlUsage, ControlFailed
            As for `request`, when the watch is not acknowledged.
        """
        if (
            isinstance(every, bool)
            or not isinstance(every, int)
            or not 1 <= every <= (MAX_WATCH_EVERY)
        ):
            raise ValueError(
                f"every: {every!r} is not allowed (an integer in [1, {MAX_WATCH_EVERY}])"
            )
        return self._stream(every)

    def _stream(self, every: int) -> Iterator[dict[str, Any]]:
        with self._connect() as conn:
            reader = LineReader(conn, MAX_REPLY_BYTES)
            self._send(conn, encode_line({"cmd": WATCH, "every": every}))
            self._reply(reader, time.monotonic() + self.timeout)
            while True:
                try:
                    line = reader.readline(None)  # reports come at the daemon's pace
                except (OSError, LineTooLong):
                    return
                if line is None:
                    return
                yield self._decode(line)

    # -- the wire --------------------------------------------------------------------------------

    def _connect(self) -> socket.socket:
        conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        conn.settimeout(self.timeout)
        try:
            conn.connect(os.fspath(self.path))
        except FileNotFoundError:
            conn.close()
            raise DaemonUnreachable(
                f"no control socket at {self.path} (is the daemon running?)"
            ) from None
        except ConnectionRefusedError:
            conn.close()
            raise DaemonUnreachable(
                f"nothing listens on {self.path} (the daemon stopped and left its socket)"
            ) from None
        except PermissionError:
            conn.close()
            raise DaemonUnreachable(
                f"permission denied on {self.path} (the socket is open to its group only)"
            ) from None
        except TimeoutError:
            conn.close()
            raise DaemonUnreachable(
                f"no answer from {self.path} within {self.timeout:g} s"
            ) from None
        except OSError as error:
            conn.close()
            raise DaemonUnreachable(
                f"cannot connect to {self.path}: {error.strerror or error}"
            ) from None
        return conn

    def _send(self, conn: socket.socket, line: bytes) -> None:
        try:
            conn.sendall(line)
        except TimeoutError:
            raise DaemonUnreachable(
                f"the daemon at {self.path} took no request within {self.timeout:g} s"
            ) from None
        except OSError as error:
            raise DaemonUnreachable(
                f"the daemon at {self.path} closed the connection ({error.strerror or error})"
            ) from None

    def _reply(self, reader: LineReader, deadline: float) -> dict[str, Any]:
        try:
            line = reader.readline(deadline)
        except TimeoutError:
            raise DaemonUnreachable(
                f"no reply from the daemon at {self.path} within {self.timeout:g} s"
            ) from None
        except LineTooLong:
            raise DaemonUnreachable(
                f"the daemon at {self.path} sent a reply longer than {MAX_REPLY_BYTES} bytes"
            ) from None
        except OSError as error:
            raise DaemonUnreachable(
                f"the connection to {self.path} failed ({error.strerror or error})"
            ) from None
        if line is None:
            raise DaemonUnreachable(
                f"the daemon at {self.path} closed the connection without a reply"
            )
        reply = self._decode(line)
        if reply.get("ok") is True:
            return reply
        message = one_line(str(reply.get("error") or "no reason given"))
        code = reply.get("code")
        if code == CODE_REFUSED:
            raise ControlRefused(message)
        if code == CODE_USAGE:
            raise ControlUsage(message)
        raise ControlFailed(message)

    def _decode(self, line: bytes) -> dict[str, Any]:
        try:
            message = json.loads(line)
        except (ValueError, RecursionError):
            raise DaemonUnreachable(
                f"what answers at {self.path} does not speak the control protocol "
                f"(not JSON: {line[:40]!r})"
            ) from None
        if not isinstance(message, dict):
            raise DaemonUnreachable(
                f"what answers at {self.path} does not speak the control protocol "
                f"(a JSON {type(message).__name__}, not an object)"
            )
        return message
