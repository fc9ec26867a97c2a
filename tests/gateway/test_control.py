"""The control server with a fake handler: round trips, permissions, bounds, watch, bad input."""

from __future__ import annotations

import contextlib
import grp
import json
import logging
import os
import shutil
import socket
import stat
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.control import (
    COUNTER_NAMES,
    Caller,
    ControlRefused,
    ControlServer,
    ControlSocketError,
    ControlUsage,
    flag,
    in_group,
    optional_float,
    optional_str,
    require_float,
    require_str,
)
from tests.helpers import wait_until

#: The commands of the daemon, and whether each needs write permission.
COMMANDS = {
    "status": False,
    "scale-get": False,
    "recalibrate": True,
    "scale-set": True,
    "exclude": True,
    "include": True,
    "reset-faults": True,
    "crash": False,
    "not-a-dict": False,
    "wait": False,
}
SENSORS = ("S1", "S2", "S3")
DEADLINE_S = 30.0  # generous: the machine's cores may all be busy


class FakeHandler:
    """Answers like the daemon would, records every call."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, dict[str, Any], Caller]] = []
        self.lock = threading.Lock()
        self.gate: threading.Barrier | None = None

    def __call__(self, command: str, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        with self.lock:
            self.calls.append((command, dict(request), caller))
        if command == "status":
            return {"mode": "NOMINAL", "valid": True, "t": np.float64(1.5), "bad": float("nan")}
        if command == "crash":
            raise RuntimeError("the fake handler fails\non two lines")
        if command == "not-a-dict":
            return [1, 2]  # type: ignore[return-value]
        if command == "wait":
            assert self.gate is not None
            self.gate.wait(DEADLINE_S)
            return {}
        if command == "scale-get":
            sensor = optional_str(request, "sensor")
            return {
                "sensors": [
                    {"label": s, "scale_factor": 1.0} for s in SENSORS if sensor in (None, s)
                ]
            }
        sensor = require_str(request, "sensor")
        if sensor not in SENSORS:
            raise ControlUsage(f"sensor: unknown sensor {sensor!r} (one of S1, S2, S3)")
        if command == "scale-set":
            value = require_float(request, "value", low=0.5, high=2.0)
            force = flag(request, "force")
            if abs(value - 1.0) > 0.02 and not force:
                raise ControlRefused(f"value: {value} is beyond +-2 % of the factory K 1.0")
            return {"sensor": sensor, "scale_factor": value}
        if command == "recalibrate":
            window = optional_float(request, "window_s", low=0.1, high=600.0)
            return {"sensor": sensor, "window_s": window, "scale_factor": 1.001}
        return {"sensor": sensor}


@pytest.fixture
def short_dir() -> Iterator[Path]:
    """A directory of a short path: a Unix socket path holds at most 107 bytes."""
    path = Path(tempfile.mkdtemp(prefix="accelgw-test-"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def handler() -> FakeHandler:
    return FakeHandler()


ServerFactory = Callable[..., ControlServer]


@pytest.fixture
def make_server(short_dir: Path, handler: FakeHandler) -> Iterator[ServerFactory]:
    servers: list[ControlServer] = []

    def make(**options: Any) -> ControlServer:
        options.setdefault("commands", COMMANDS)
        path = options.pop("path", short_dir / f"control{len(servers)}.sock")
        server = ControlServer(path, options.pop("handler", handler), **options).start()
        servers.append(server)
        return server

    yield make
    for server in servers:
        server.close()


@pytest.fixture
def server(make_server: ServerFactory) -> ControlServer:
    return make_server()


def connect(server: ControlServer) -> socket.socket:
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    conn.settimeout(DEADLINE_S)
    conn.connect(os.fspath(server.path))
    return conn


def exchange(conn: socket.socket, raw: bytes) -> dict[str, Any]:
    conn.sendall(raw)
    return read_reply(conn)


def read_reply(conn: socket.socket) -> dict[str, Any]:
    data = bytearray()
    while not data.endswith(b"\n"):
        chunk = conn.recv(65536)
        assert chunk, f"connection closed after {bytes(data)!r}"
        data += chunk
    assert data.count(b"\n") == 1, "one reply is one line"
    reply = json.loads(data)
    assert isinstance(reply, dict)
    return reply


def ask(server: ControlServer, request: Mapping[str, Any]) -> dict[str, Any]:
    with connect(server) as conn:
        return exchange(conn, json.dumps(request).encode() + b"\n")


def closed_by_peer(conn: socket.socket) -> bool:
    """Whether the server closed the connection (what it still sends is read and dropped)."""
    try:
        while True:
            if not conn.recv(65536):
                return True
    except ConnectionResetError:
        return True


def group_without_me() -> str | None:
    """A group the test process's user is not in (by primary or supplementary membership)."""
    for group in grp.getgrall():
        if not in_group(os.geteuid(), os.getegid(), group.gr_gid):
            return group.gr_name
    return None


# -- round trips ---------------------------------------------------------------------------------

ROUND_TRIPS = [
    ("status", {}),
    ("scale-get", {"sensor": None}),
    ("scale-get", {"sensor": "S2"}),
    ("recalibrate", {"sensor": "S1", "window_s": 2.0, "apply": False}),
    ("scale-set", {"sensor": "S1", "value": 1.001, "force": False, "reason": "bench"}),
    ("exclude", {"sensor": "S3"}),
    ("include", {"sensor": "S3"}),
    ("reset-faults", {"sensor": "S1"}),
]


@pytest.mark.parametrize(("command", "fields"), ROUND_TRIPS)
def test_every_command_round_trips_to_the_handler(
    server: ControlServer, handler: FakeHandler, command: str, fields: dict[str, Any]
) -> None:
    reply = ask(server, {"cmd": command, **fields})
    assert reply["ok"] is True and next(iter(reply)) == "ok"
    [(seen, request, caller)] = handler.calls
    assert seen == command and request == fields
    assert (caller.uid, caller.gid, caller.pid) == (os.geteuid(), os.getegid(), os.getpid())
    assert caller.may_write  # the daemon's own uid


def test_replies_are_strict_json(server: ControlServer) -> None:
    reply = ask(server, {"cmd": "status"})
    assert reply == {"ok": True, "mode": "NOMINAL", "valid": True, "t": 1.5, "bad": None}


def test_requests_pipelined_on_one_connection_are_answered_in_order(
    server: ControlServer,
) -> None:
    with connect(server) as conn:
        conn.sendall(b'{"cmd": "exclude", "sensor": "S1"}\n{"cmd": "include", "sensor": "S2"}\n')
        replies = conn.makefile("rb")
        first, second = json.loads(replies.readline()), json.loads(replies.readline())
    assert (first["sensor"], second["sensor"]) == ("S1", "S2")


def test_several_clients_are_served_at_once(server: ControlServer, handler: FakeHandler) -> None:
    clients = 6
    handler.gate = threading.Barrier(clients)  # each handler call waits for all of them
    replies: list[dict[str, Any]] = []
    threads = [
        threading.Thread(target=lambda: replies.append(ask(server, {"cmd": "wait"})))
        for _ in range(clients)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(DEADLINE_S)
    assert not handler.gate.broken
    assert [r["ok"] for r in replies] == [True] * clients
    assert server.counters()["requests"] == clients


def test_more_clients_than_the_limit_are_refused_busy(make_server: ServerFactory) -> None:
    server = make_server(max_clients=2)
    with connect(server), connect(server):
        wait_until(lambda: server.counters()["clients"] == 2, DEADLINE_S, what="two clients")
        with connect(server) as third:
            reply = read_reply(third)
            assert reply["code"] == "refused" and "max_clients=2" in reply["error"]
            assert closed_by_peer(third)
    assert server.counters()["busy"] == 1
    wait_until(lambda: server.counters()["clients"] == 0, DEADLINE_S, what="the clients to leave")
    assert ask(server, {"cmd": "status"})["ok"]


# -- permissions ---------------------------------------------------------------------------------


def test_write_commands_refused_to_a_caller_outside_the_operator_group(
    make_server: ServerFactory, handler: FakeHandler
) -> None:
    outsider = group_without_me()
    if outsider is None:
        pytest.skip("this user is in every group")
    server = make_server(operator_group=outsider, privileged_uids=())
    reply = ask(server, {"cmd": "exclude", "sensor": "S1"})
    assert reply["ok"] is False and reply["code"] == "refused"
    assert f"uid {os.geteuid()}" in reply["error"] and repr(outsider) in reply["error"]
    assert ask(server, {"cmd": "status"})["ok"]  # read commands stay open
    assert [call[0] for call in handler.calls] == ["status"]
    assert server.counters()["refused"] == 1


def test_write_commands_open_to_the_operator_group(make_server: ServerFactory) -> None:
    mine = grp.getgrgid(os.getegid()).gr_name
    server = make_server(operator_group=mine, privileged_uids=())
    assert ask(server, {"cmd": "exclude", "sensor": "S1"})["ok"]


def test_nobody_may_write_without_group_or_privileged_uid(make_server: ServerFactory) -> None:
    server = make_server(privileged_uids=())
    reply = ask(server, {"cmd": "scale-set", "sensor": "S1", "value": 1.0})
    assert reply["code"] == "refused" and "nobody" in reply["error"]


def test_group_membership_of_an_unknown_uid_is_false() -> None:
    assert in_group(2_000_000_001, 2_000_000_001, 0) is False
    assert in_group(2_000_000_001, 5, 5) is True  # the primary group of the process


def _connect_as_nobody(path: Path, go: int, out: int) -> None:
    """In a forked child: become uid/gid 65534, wait for ``go``, send two requests, write the
    replies to ``out``. Only system calls: the child of a fork must not touch Python's locks."""
    try:
        os.setgroups([])
        os.setgid(65534)
        os.setuid(65534)
        os.read(go, 1)
        conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        conn.settimeout(DEADLINE_S)
        conn.connect(os.fspath(path))
        conn.sendall(b'{"cmd": "status"}\n{"cmd": "exclude", "sensor": "S1"}\n')
        received = b""
        while received.count(b"\n") < 2 and (chunk := conn.recv(65536)):
            received += chunk
        os.write(out, received)
    finally:
        os._exit(0)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to connect as another user")
def test_peer_credentials_of_another_user_are_checked(
    make_server: ServerFactory, short_dir: Path
) -> None:
    short_dir.chmod(0o755)
    path = short_dir / "shared.sock"
    go_read, go_write = os.pipe()
    out_read, out_write = os.pipe()
    child = os.fork()  # before the server's threads exist
    if child == 0:
        _connect_as_nobody(path, go_read, out_write)
    os.close(out_write)
    make_server(path=path, mode=0o666, operator_group=grp.getgrgid(0).gr_name)
    os.write(go_write, b"x")
    received = b""
    while chunk := os.read(out_read, 65536):
        received += chunk
    os.waitpid(child, 0)
    for descriptor in (go_read, go_write, out_read):
        os.close(descriptor)
    status, exclude = (json.loads(line) for line in received.splitlines())
    assert status["ok"] is True
    assert exclude["code"] == "refused" and "uid 65534" in exclude["error"]


def test_socket_file_gets_the_mode_and_group(make_server: ServerFactory) -> None:
    group = grp.getgrgid(os.getegid()).gr_name
    server = make_server(mode=0o640, group=group)
    info = server.path.lstat()
    assert stat.S_ISSOCK(info.st_mode) and stat.S_IMODE(info.st_mode) == 0o640
    assert info.st_gid == os.getegid()


def test_unknown_group_is_refused_naming_the_key(make_server: ServerFactory) -> None:
    with pytest.raises(ControlSocketError, match=r"operator_group: unknown group 'no-such-grp'"):
        make_server(operator_group="no-such-grp")


# -- life cycle ----------------------------------------------------------------------------------


def test_stale_socket_is_replaced_and_a_live_one_is_not(
    make_server: ServerFactory, short_dir: Path
) -> None:
    stale = short_dir / "stale.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as dead:
        dead.bind(os.fspath(stale))  # bound and closed without listening: a dead daemon's file
    assert stale.is_socket()
    live = make_server(path=stale)
    assert ask(live, {"cmd": "status"})["ok"]
    with pytest.raises(ControlSocketError, match="in use"):
        make_server(path=stale)
    assert ask(live, {"cmd": "status"})["ok"]


def test_a_socket_bound_by_another_process_meanwhile_is_not_removed(
    short_dir: Path, handler: FakeHandler, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = short_dir / "raced.sock"
    rival = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)

    def rival_binds_first(self: ControlServer) -> None:  # between the stale check and bind
        rival.bind(os.fspath(path))

    monkeypatch.setattr(ControlServer, "_remove_stale", rival_binds_first)
    with rival, pytest.raises(OSError, match="Address already in use"):
        ControlServer(path, handler, commands=COMMANDS).start()
    assert path.is_socket()


def test_a_file_that_is_not_a_socket_is_left_alone(
    make_server: ServerFactory, short_dir: Path
) -> None:
    precious = short_dir / "notes.txt"
    precious.write_text("keep me")
    with pytest.raises(ControlSocketError, match="not a socket"):
        make_server(path=precious)
    assert precious.read_text() == "keep me"


def test_close_twice_unlinks_and_disconnects(server: ControlServer) -> None:
    with connect(server) as idle:
        wait_until(lambda: server.counters()["clients"] == 1, DEADLINE_S, what="the client")
        server.close()
        server.close()
        assert closed_by_peer(idle)
    assert not server.path.exists()
    wait_until(lambda: server.counters()["clients"] == 0, DEADLINE_S, what="the client's thread")


def test_close_before_start_is_harmless(short_dir: Path, handler: FakeHandler) -> None:
    path = short_dir / "never.sock"
    server = ControlServer(path, handler, commands=COMMANDS)
    server.close()
    server.close()  # and twice
    assert not path.exists()  # never bound, nothing to unlink
    assert server.counters()["clients"] == 0


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"mode": 0o1777}, "mode: 1023 is not allowed"),
        ({"max_request_bytes": 10}, r"max_request_bytes: 10 is not allowed \(an integer in \[64"),
        ({"request_timeout_s": 0}, r"request_timeout_s: 0 is not allowed"),
        ({"max_clients": 0}, "max_clients: 0"),
        ({"watch_queue": True}, "watch_queue: True"),
        ({"commands": {"watch": False}}, "commands: 'watch' is not allowed"),
        ({"path": "x" * 200}, r"path: .* is 200 bytes long \(a Unix socket path is 1 to 107"),
    ],
)
def test_bad_options_name_the_option_value_and_limit(
    short_dir: Path, handler: FakeHandler, options: dict[str, Any], message: str
) -> None:
    options.setdefault("commands", COMMANDS)
    path = options.pop("path", short_dir / "bad.sock")
    with pytest.raises(ValueError, match=message):
        ControlServer(path, handler, **options)


# -- bad requests --------------------------------------------------------------------------------

BAD_REQUESTS = [
    (b"this is not json\n", "request: not valid JSON"),
    (b"[1, 2]\n", "request: a JSON list is not allowed"),
    (b'"status"\n', "request: a JSON str is not allowed"),
    (b"\n", "request: empty line"),
    (b"\xff\xfe{}\n", "request: not UTF-8 text (byte 0 is 0xff)"),
    (b"{}\n", "cmd: missing"),
    (b'{"cmd": 5}\n', "cmd: unknown command 5"),
    (b'{"cmd": "reboot"}\n', "cmd: unknown command 'reboot' (known: crash, exclude"),
    (b"[" * 30000 + b"\n", "request: JSON nested too deeply"),
    (b'{"cmd": "watch", "every": 0}\n', "every: 0 is not allowed (an integer in [1, 1000000])"),
    (b'{"cmd": "exclude"}\n', "sensor: missing (a string of 1 to 64 characters)"),
    (b'{"cmd": "exclude", "sensor": 3}\n', "sensor: 3 is not allowed"),
    (b'{"cmd": "exclude", "sensor": "S9"}\n', "sensor: unknown sensor 'S9'"),
    (b'{"cmd": "scale-set", "sensor": "S1"}\n', "value: missing (a number in [0.5, 2.0])"),
    (b'{"cmd": "scale-set", "sensor": "S1", "value": true}\n', "value: True is not allowed"),
    (b'{"cmd": "scale-set", "sensor": "S1", "value": 1, "force": "y"}\n', "force: 'y'"),
]


@pytest.mark.parametrize(("raw", "message"), BAD_REQUESTS)
def test_bad_requests_get_a_one_line_usage_error_and_the_connection_stays(
    server: ControlServer, raw: bytes, message: str
) -> None:
    with connect(server) as conn:
        reply = exchange(conn, raw)
        assert reply["ok"] is False and reply["code"] == "usage"
        assert message in reply["error"] and "\n" not in reply["error"]
        assert exchange(conn, b'{"cmd": "status"}\n')["ok"]
    assert server.counters()["bad_requests"] == 1


def test_oversize_request_is_refused_and_the_connection_closed(
    make_server: ServerFactory,
) -> None:
    server = make_server(max_request_bytes=1024)
    with connect(server) as conn:
        reply = exchange(conn, b'{"cmd": "status", "pad": "' + b"x" * 2000)
        assert reply["code"] == "usage"
        assert reply["error"] == "request: longer than 1024 bytes (limit max_request_bytes=1024)"
        assert closed_by_peer(conn)
    assert ask(server, {"cmd": "status"})["ok"]


def test_a_request_of_exactly_the_limit_is_served(make_server: ServerFactory) -> None:
    server = make_server(max_request_bytes=1024)
    head = b'{"cmd": "status", "pad": "'
    line = head + b"x" * (1024 - len(head) - 2) + b'"}'
    assert len(line) == 1024
    with connect(server) as conn:
        assert exchange(conn, line + b"\n")["ok"]


def test_a_silent_client_is_disconnected_and_counted(make_server: ServerFactory) -> None:
    server = make_server(request_timeout_s=0.3)
    started = time.monotonic()
    with connect(server) as silent:
        reply = read_reply(silent)
        assert time.monotonic() - started >= 0.3
        assert reply["code"] == "usage" and "request_timeout_s=0.3" in reply["error"]
        assert closed_by_peer(silent)
    assert server.counters()["timeouts"] == 1


def test_a_client_dripping_a_request_runs_out_of_time(make_server: ServerFactory) -> None:
    server = make_server(request_timeout_s=0.3)
    with connect(server) as slow:
        deadline = time.monotonic() + DEADLINE_S
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            while time.monotonic() < deadline and server.counters()["timeouts"] == 0:
                slow.sendall(b" ")  # never a newline, always under the size limit
                time.sleep(0.01)
        assert server.counters()["timeouts"] == 1
        assert closed_by_peer(slow)


def test_a_handler_failure_is_internal_logged_and_the_server_carries_on(
    server: ControlServer, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.ERROR, logger="gateway.control"):
        reply = ask(server, {"cmd": "crash"})
    assert reply["code"] == "internal"
    assert reply["error"] == (
        "crash: internal error in the daemon (RuntimeError: the fake handler fails on two "
        "lines); see its log"
    )
    assert any(record.exc_info for record in caplog.records)
    assert ask(server, {"cmd": "not-a-dict"})["code"] == "internal"
    assert ask(server, {"cmd": "status"})["ok"]
    assert server.counters()["internal_errors"] == 2


def test_a_handler_refusal_is_refused_with_its_reason(server: ControlServer) -> None:
    reply = ask(server, {"cmd": "scale-set", "sensor": "S1", "value": 1.5})
    assert reply == {
        "ok": False,
        "error": "value: 1.5 is beyond +-2 % of the factory K 1.0",
        "code": "refused",
    }


# -- watch ---------------------------------------------------------------------------------------


def watch(server: ControlServer, every: int) -> socket.socket:
    conn = connect(server)
    ack = exchange(conn, json.dumps({"cmd": "watch", "every": every}).encode() + b"\n")
    assert ack == {"ok": True, "watching": True, "every": every}
    return conn


def test_watch_streams_every_nth_report(server: ControlServer) -> None:
    with watch(server, 3) as conn:
        assert server.counters()["watchers"] == 1
        for index in range(1, 10):
            server.broadcast({"index": index, "value": np.float32(0.5)})
        reports = conn.makefile("rb")
        assert [json.loads(reports.readline()) for _ in range(3)] == [
            {"index": i, "value": 0.5} for i in (3, 6, 9)
        ]


def test_a_watch_client_that_reads_nothing_is_dropped_and_never_blocks_broadcast(
    make_server: ServerFactory,
) -> None:
    server = make_server(watch_queue=16)
    report = {"mode": "NOMINAL", "padding": "x" * 2000}  # 20 MB in all: more than any buffer
    with watch(server, 1):
        started = time.monotonic()
        for index in range(10_000):
            server.broadcast({**report, "index": index})
        elapsed = time.monotonic() - started
        assert server.counters()["watchers_dropped"] == 1
        wait_until(
            lambda: server.counters()["watchers"] == 0, DEADLINE_S, what="the dropped watcher to go"
        )
    assert elapsed < 20.0  # 10,000 calls that never wait; a blocked one would hang here
    assert ask(server, {"cmd": "status"})["ok"]


def test_a_watch_client_that_leaves_is_forgotten_without_reports(server: ControlServer) -> None:
    with watch(server, 1):
        assert server.counters()["watchers"] == 1
    wait_until(lambda: server.counters()["watchers"] == 0, DEADLINE_S, what="the watcher to go")
    assert server.counters()["watchers_dropped"] == 0


def test_watching_says_whether_a_watch_client_is_connected(server: ControlServer) -> None:
    # the cycle asks this before it builds a report for the watchers
    assert server.watching is False
    with watch(server, 1):
        assert server.watching is True
    wait_until(lambda: not server.watching, DEADLINE_S, what="the watcher to go")


def test_broadcast_skips_a_report_without_json_form(
    server: ControlServer, caplog: pytest.LogCaptureFixture
) -> None:
    with watch(server, 1) as conn, caplog.at_level(logging.ERROR, logger="gateway.control"):
        server.broadcast({"bad": object()})
        server.broadcast({"good": 1})
        assert json.loads(conn.makefile("rb").readline()) == {"good": 1}
    assert "could not be encoded" in caplog.text


def test_counters_have_every_documented_name(server: ControlServer) -> None:
    assert tuple(server.counters()) == COUNTER_NAMES


# -- property: any bytes -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sturdy_server() -> Iterator[ControlServer]:
    directory = Path(tempfile.mkdtemp(prefix="accelgw-test-"))
    server = ControlServer(
        directory / "sturdy.sock", FakeHandler(), commands=COMMANDS, max_request_bytes=256
    ).start()
    yield server
    server.close()
    shutil.rmtree(directory, ignore_errors=True)


_json_values = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner),
    max_leaves=8,
)
_requests = st.dictionaries(
    st.sampled_from(["sensor", "value", "force", "window_s", "every", "x"]), _json_values
).flatmap(
    lambda fields: st.sampled_from([*COMMANDS, "watch", "nope", 3]).map(
        lambda cmd: json.dumps({"cmd": cmd, **fields}).encode()
    )
)
_streams = st.lists(st.binary(max_size=300) | _requests, min_size=1, max_size=4).map(
    lambda parts: b"\n".join(parts)
)


@pytest.mark.slow
@settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(raw=_streams)
def test_any_bytes_are_answered_or_closed_and_others_still_served(
    sturdy_server: ControlServer, raw: bytes
) -> None:
    with connect(sturdy_server) as conn:
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            conn.sendall(raw)
            conn.shutdown(socket.SHUT_WR)  # end of the requests: what is pending is the last
        received = bytearray()
        with contextlib.suppress(ConnectionResetError):
            while chunk := conn.recv(65536):
                received += chunk
    for line in received.splitlines():
        reply = json.loads(line)
        assert isinstance(reply, dict) and isinstance(reply["ok"], bool)
        if not reply["ok"]:
            assert reply["code"] in ("usage", "refused", "internal") and reply["error"]
            assert reply["code"] != "internal" or reply["error"].startswith(
                ("crash:", "not-a-dict:", "wait:")
            )
    assert ask(sturdy_server, {"cmd": "status"})["ok"]
