"""The client and the operator's commands against a running control server with a fake daemon."""

from __future__ import annotations

import grp
import json
import logging
import os
import shutil
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest

from gateway import cli
from gateway.client import DEFAULT_SOCKET, ControlClient, ControlFailed, DaemonUnreachable
from gateway.commands.operator import ENV_SOCKET, socket_path
from gateway.control import (
    Caller,
    ControlRefused,
    ControlServer,
    ControlUsage,
    flag,
    in_group,
    optional_float,
    optional_str,
    require_float,
    require_str,
)
from tests.helpers import wait_until

DEADLINE_S = 30.0  # generous: the machine's cores may all be busy
LABELS = ("S1", "S2", "S3")
COMMANDS = {
    "status": False,
    "scale-get": False,
    "recalibrate": True,
    "scale-set": True,
    "exclude": True,
    "include": True,
    "reset-faults": True,
}


class FakeDaemon:
    """The daemon's side of every command, on three sensors, recording each request."""

    def __init__(self) -> None:
        self.requests: list[tuple[str, dict[str, Any]]] = []
        self.scale = dict.fromkeys(LABELS, 1.0)
        self.excluded: set[str] = set()
        self.fail_next = False

    def sensor(self, request: Mapping[str, Any], *, optional: bool = False) -> str | None:
        given = optional_str(request, "sensor") if optional else require_str(request, "sensor")
        if given is None:
            return None
        if given.isdigit() and int(given) < len(LABELS):
            return LABELS[int(given)]
        if given not in LABELS:
            raise ControlUsage(f"sensor: unknown sensor {given!r} (S1 to S3, or 0 to 2)")
        return given

    def __call__(self, command: str, request: Mapping[str, Any], caller: Caller) -> dict[str, Any]:
        self.requests.append((command, dict(request)))
        if self.fail_next:
            raise KeyError("sensor table")
        if command == "status":
            return {
                "t": 12.5,
                "mode": "DEGRADED",
                "valid": True,
                "samples": 2500,
                "sensors": [
                    {
                        "label": label,
                        "status": "EXCLUDED" if label in self.excluded else "OK",
                        "fault": None,
                        "scale_factor": self.scale[label],
                        "evidence": 0.25,
                    }
                    for label in LABELS
                ],
                "counters": {"cycles": 2500, "missed": 0},
            }
        if command == "scale-get":
            chosen = self.sensor(request, optional=True)
            return {
                "sensors": [
                    {"label": label, "scale_factor": self.scale[label], "factory": 1.0}
                    for label in LABELS
                    if chosen in (None, label)
                ]
            }
        if command == "reset-faults":
            chosen = self.sensor(request, optional=True)
            return {"reset": [chosen] if chosen else list(LABELS)}
        label = self.sensor(request)
        assert label is not None
        if command == "scale-set":
            value = require_float(request, "value", low=0.1, high=10.0)
            force = flag(request, "force")
            if abs(value - 1.0) > 0.02 and not force:
                raise ControlRefused(
                    f"value: {value:g} is beyond the plausibility limit [0.98, 1.02] of {label}"
                )
            old, self.scale[label] = self.scale[label], value
            return {"sensor": label, "old": old, "scale_factor": value, "forced": force}
        if command == "recalibrate":
            window = optional_float(request, "window_s", low=0.5, high=600.0)
            apply = flag(request, "apply")
            accepted = label != "S3"
            return {
                "sensor": label,
                "window_s": window or 5.0,
                "scale_factor": 1.004946,
                "sigma": 1.45e-5,
                "accepted": accepted,
                "reason": None if accepted else "window too short: 400 of 1000 samples",
                "applied": apply and accepted,
            }
        if command == "exclude":
            self.excluded.add(label)
        else:
            self.excluded.discard(label)
        return {"sensor": label, "excluded": label in self.excluded}


@pytest.fixture
def short_dir() -> Iterator[Path]:
    path = Path(tempfile.mkdtemp(prefix="accelgw-test-"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def daemon() -> FakeDaemon:
    return FakeDaemon()


@pytest.fixture
def make_server(short_dir: Path, daemon: FakeDaemon) -> Iterator[Callable[..., ControlServer]]:
    servers: list[ControlServer] = []

    def make(**options: Any) -> ControlServer:
        path = short_dir / f"control{len(servers)}.sock"
        server = ControlServer(path, daemon, commands=COMMANDS, **options).start()
        servers.append(server)
        return server

    yield make
    for server in servers:
        server.close()


@pytest.fixture
def server(make_server: Callable[..., ControlServer]) -> ControlServer:
    return make_server()


Run = Callable[..., tuple[int, str, str]]


@pytest.fixture
def run(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> Run:
    """``accelgw ARGS --socket PATH`` in process: (exit code, stdout, stderr)."""

    def run_cli(
        *argv: str, socket_at: str | os.PathLike[str] | None = None
    ) -> tuple[int, str, str]:
        capsys.readouterr()
        # the daemon side runs in this process: its log is not the CLI's output
        monkeypatch.setattr(logging.getLogger("gateway.control"), "disabled", True)
        args = [*argv] if socket_at is None else [*argv, "--socket", os.fspath(socket_at)]
        code = cli.main(args)
        out, err = capsys.readouterr()
        return code, out, err

    return run_cli


def one_line(err: str) -> str:
    assert err.count("\n") == 1, f"not one line: {err!r}"
    return err.strip()


# -- every command -------------------------------------------------------------------------------


def test_status_prints_mode_and_one_line_per_sensor(server: ControlServer, run: Run) -> None:
    code, out, err = run("status", socket_at=server.path)
    assert code == 0 and err == ""
    lines = out.splitlines()
    assert "mode      DEGRADED" in lines and "valid     yes" in lines
    assert "counters  cycles=2500 missed=0" in lines
    header = next(line for line in lines if line.startswith("sensor"))
    assert header.split() == ["sensor", "status", "fault", "K", "statistic"]
    assert any(line.split() == ["S2", "OK", "-", "1.000000", "0.25"] for line in lines)


def test_status_json_is_the_reply(server: ControlServer, run: Run, daemon: FakeDaemon) -> None:
    code, out, _ = run("status", "--json", socket_at=server.path)
    reply = json.loads(out)
    assert code == 0 and reply["mode"] == "DEGRADED" and len(reply["sensors"]) == 3
    assert daemon.requests == [("status", {})]


def test_status_of_an_unexpected_shape_still_prints(
    make_server: Callable[..., ControlServer], run: Run, daemon: FakeDaemon
) -> None:
    server = ControlServer(
        make_server().path.with_name("odd.sock"),
        lambda command, request, caller: {"mode": "NOMINAL", "sensors": ["S1", {"x": 1}]},
        commands=COMMANDS,
    ).start()
    try:
        code, out, _ = run("status", socket_at=server.path)
    finally:
        server.close()
    assert code == 0 and "NOMINAL" in out and "S1" in out and "x" in out


@pytest.mark.parametrize("as_json", [False, True])
def test_status_watch_prints_every_nth_report_until_the_stream_ends(
    server: ControlServer, run: Run, as_json: bool
) -> None:
    result: list[tuple[int, str, str]] = []
    argv = ["status", "--watch", "--every", "2", *(["--json"] if as_json else [])]
    watcher = threading.Thread(target=lambda: result.append(run(*argv, socket_at=server.path)))
    watcher.start()
    wait_until(
        lambda: server.counters()["watchers"] > 0 or not watcher.is_alive(),
        DEADLINE_S,
        what="the status command's watch",
    )
    assert watcher.is_alive()
    for index in range(6):
        server.broadcast(
            {"t": index / 10, "mode": "NOMINAL", "sensors": [{"label": "S1", "status": "OK"}]}
        )
    server.close()  # the stream ends: the daemon went away
    watcher.join(DEADLINE_S)
    [(code, out, err)] = result
    assert code == 3 and "the daemon closed the stream" in one_line(err)
    lines = out.splitlines()
    if as_json:
        assert [json.loads(line)["t"] for line in lines] == [0.1, 0.3, 0.5]
    else:
        assert lines == [f"t={t} mode=NOMINAL S1=OK" for t in ("0.1", "0.3", "0.5")]


def test_recalibrate_prints_k_its_uncertainty_and_sends_the_window(
    server: ControlServer, run: Run, daemon: FakeDaemon
) -> None:
    code, out, err = run("recalibrate", "S1", "--window", "2.5", socket_at=server.path)
    assert code == 0 and err == ""
    assert daemon.requests == [("recalibrate", {"sensor": "S1", "window_s": 2.5, "apply": False})]
    lines = [line.split() for line in out.splitlines()]
    assert ["scale_factor", "1.004946"] in lines and ["sigma", "1.45e-05"] in lines
    assert ["applied", "no"] in lines


def test_recalibrate_apply_refused_by_the_daemon_exits_1(server: ControlServer, run: Run) -> None:
    code, out, err = run("recalibrate", "S3", "--apply", socket_at=server.path)
    assert code == 1 and "window too short" in out  # the estimate is shown all the same
    assert (
        one_line(err) == "accelgw recalibrate: not applied: window too short: 400 of 1000 samples"
    )
    code, _, _ = run("recalibrate", "1", "--apply", socket_at=server.path)
    assert code == 0


def test_scale_get_all_and_one(server: ControlServer, run: Run, daemon: FakeDaemon) -> None:
    code, out, _ = run("scale", "get", socket_at=server.path)
    rows = [line.split() for line in out.splitlines()]
    assert code == 0 and rows[0] == ["sensor", "K", "factory"] and len(rows) == 4
    code, out, _ = run("scale", "get", "2", "--json", socket_at=server.path)
    assert code == 0 and json.loads(out)["sensors"][0]["label"] == "S3"
    assert daemon.requests == [("scale-get", {"sensor": None}), ("scale-get", {"sensor": "2"})]


def test_scale_set_within_limits_forced_and_refused(
    server: ControlServer, run: Run, daemon: FakeDaemon
) -> None:
    code, out, _ = run("scale", "set", "S1", "1.001", "--reason", "bench", socket_at=server.path)
    assert code == 0 and ["scale_factor", "1.001000"] in [line.split() for line in out.splitlines()]
    code, out, err = run("scale", "set", "S2", "1.5", socket_at=server.path)
    assert code == 1 and out == ""
    assert one_line(err) == (
        "accelgw scale set: refused: value: 1.5 is beyond the plausibility limit [0.98, 1.02] of S2"
    )
    code, _, _ = run("scale", "set", "S2", "1.5", "--force", socket_at=server.path)
    assert code == 0 and daemon.scale["S2"] == 1.5
    assert daemon.requests[0] == (
        "scale-set",
        {"sensor": "S1", "value": 1.001, "force": False, "reason": "bench"},
    )
    assert daemon.requests[-1][1]["force"] is True


def test_exclude_include_reset_faults(server: ControlServer, run: Run, daemon: FakeDaemon) -> None:
    assert run("exclude", "S2", socket_at=server.path)[0] == 0
    assert daemon.excluded == {"S2"}
    code, out, _ = run("include", "S2", "--json", socket_at=server.path)
    assert code == 0 and json.loads(out) == {"sensor": "S2", "excluded": False}
    code, out, _ = run("reset-faults", socket_at=server.path)
    assert code == 0 and "S1, S2, S3" in out
    assert run("reset-faults", "0", socket_at=server.path)[0] == 0
    assert [r for _, r in daemon.requests] == [
        {"sensor": "S2"},
        {"sensor": "S2"},
        {"sensor": None},
        {"sensor": "0"},
    ]


# -- refusals ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ("exclude", "S7"),
        ("include", "x"),
        ("reset-faults", "S7"),
        ("scale", "get", "S7"),
        ("scale", "set", "S7", "1.0"),
        ("recalibrate", "9"),
    ],
)
def test_unknown_sensor_is_a_usage_error(
    server: ControlServer, run: Run, argv: tuple[str, ...]
) -> None:
    code, out, err = run(*argv, socket_at=server.path)
    assert code == 2 and out == ""
    assert "error: sensor: unknown sensor" in one_line(err)


def test_write_commands_not_permitted_exit_1_naming_the_uid(
    make_server: Callable[..., ControlServer], run: Run, daemon: FakeDaemon
) -> None:
    outsider = next(
        (g.gr_name for g in grp.getgrall() if not in_group(os.geteuid(), os.getegid(), g.gr_gid)),
        None,
    )
    if outsider is None:
        pytest.skip("this user is in every group")
    server = make_server(operator_group=outsider, privileged_uids=())
    for argv in (
        ("exclude", "S1"),
        ("include", "S1"),
        ("reset-faults",),
        ("scale", "set", "S1", "1.0"),
        ("recalibrate", "S1", "--apply"),
    ):
        code, out, err = run(*argv, socket_at=server.path)
        assert code == 1 and out == ""
        label = "scale set" if argv[0] == "scale" else argv[0]
        assert one_line(err).startswith(f"accelgw {label}: refused: ")
        assert f"not permitted for uid {os.geteuid()}" in err
    assert run("status", socket_at=server.path)[0] == 0
    assert [command for command, _ in daemon.requests] == ["status"]


def test_daemon_absent_exits_3(run: Run, short_dir: Path) -> None:
    code, out, err = run("status", socket_at=short_dir / "absent.sock")
    assert code == 3 and out == ""
    assert one_line(err).startswith("accelgw status: daemon unreachable: no control socket at")


def test_stale_socket_exits_3(run: Run, short_dir: Path) -> None:
    stale = short_dir / "stale.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as dead:
        dead.bind(os.fspath(stale))
    code, _, err = run("scale", "get", socket_at=stale)
    assert code == 3 and "nothing listens on" in one_line(err)


def test_internal_error_of_the_daemon_exits_1(
    server: ControlServer, run: Run, daemon: FakeDaemon
) -> None:
    daemon.fail_next = True
    code, _, err = run("status", socket_at=server.path)
    assert code == 1
    assert one_line(err).startswith("accelgw status: daemon error: status: internal error")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("scale", "set", "S1", "nan"), "VALUE: nan is not allowed"),
        (("scale", "set", "S1", "-1"), "VALUE: -1 is not allowed (a scale factor, finite and > 0)"),
        (
            ("recalibrate", "S1", "--window", "0"),
            "--window: 0 s is not allowed (seconds in (0, 86400])",
        ),
        (("status", "--every", "3"), "--every: 3 given without --watch"),
        (
            ("status", "--watch", "--every", "0"),
            "--every: 0 is not allowed (an integer in [1, 1000000])",
        ),
    ],
)
def test_bad_arguments_exit_2_before_any_request(
    server: ControlServer, run: Run, daemon: FakeDaemon, argv: tuple[str, ...], message: str
) -> None:
    code, _, err = run(*argv, socket_at=server.path)
    assert code == 2 and message in one_line(err)
    assert daemon.requests == []


@pytest.mark.parametrize(
    "argv", [("scale",), ("scale", "set", "S1"), ("exclude",), ("scale", "set", "S1", "x")]
)
def test_malformed_command_lines_exit_2_in_one_line(
    capsys: pytest.CaptureFixture[str], argv: tuple[str, ...]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(list(argv))
    assert exit_info.value.code == 2
    one_line(capsys.readouterr().err)


# -- where the socket is -------------------------------------------------------------------------


def test_socket_path_option_then_environment_then_default(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    parser = cli.build_parser("status")
    monkeypatch.delenv(ENV_SOCKET, raising=False)
    assert socket_path(parser.parse_args(["status"])) == DEFAULT_SOCKET
    monkeypatch.setenv(ENV_SOCKET, "from-env.sock")
    assert socket_path(parser.parse_args(["status"])) == "from-env.sock"
    assert socket_path(parser.parse_args(["status", "--socket", "given.sock"])) == "given.sock"


def test_the_environment_reaches_the_daemon(
    server: ControlServer, run: Run, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(ENV_SOCKET, os.fspath(server.path))
    assert run("status")[0] == 0


# -- the client ----------------------------------------------------------------------------------


def test_client_raises_the_exception_of_each_code(
    server: ControlServer, daemon: FakeDaemon
) -> None:
    client = ControlClient(server.path)
    assert client.request("exclude", sensor="S1") == {"ok": True, "sensor": "S1", "excluded": True}
    with pytest.raises(ControlUsage, match="sensor: unknown sensor 'S9'"):
        client.request("exclude", sensor="S9")
    with pytest.raises(ControlRefused, match="plausibility"):
        client.request("scale-set", sensor="S1", value=3.0)
    daemon.fail_next = True
    with pytest.raises(ControlFailed, match="KeyError"):
        client.request("status")


def test_client_rejects_bad_arguments(short_dir: Path) -> None:
    with pytest.raises(ValueError, match=r"timeout: 0 is not allowed \(seconds, finite and > 0\)"):
        ControlClient(short_dir / "x.sock", timeout=0)
    with pytest.raises(
        ValueError, match=r"every: 0 is not allowed \(an integer in \[1, 1000000\]\)"
    ):
        ControlClient(short_dir / "x.sock").watch(0)


class RawPeer:
    """A listener that accepts and then either says nothing or says something not JSON."""

    def __init__(self, path: Path, says: bytes | None) -> None:
        self.listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.listener.bind(os.fspath(path))
        self.listener.listen(1)
        self.listener.settimeout(DEADLINE_S)
        self.says = says
        self.accepted: list[socket.socket] = []
        self.thread = threading.Thread(target=self._serve)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.listener.accept()
        self.accepted.append(conn)
        if self.says is not None:
            conn.sendall(self.says)

    def close(self) -> None:
        self.thread.join(DEADLINE_S)
        for conn in self.accepted:
            conn.close()
        self.listener.close()


@pytest.mark.parametrize(
    ("says", "message"),
    [
        (None, "no reply from the daemon at .* within 0.3 s"),
        (b"SSH-2.0-OpenSSH\n", "does not speak the control protocol"),
        (b"[1]\n", r"does not speak the control protocol \(a JSON list"),
    ],
)
def test_a_peer_that_is_not_the_daemon_is_unreachable(
    short_dir: Path, says: bytes | None, message: str
) -> None:
    peer = RawPeer(short_dir / "raw.sock", says)
    try:
        with pytest.raises(DaemonUnreachable, match=message):
            ControlClient(short_dir / "raw.sock", timeout=0.3).request("status")
    finally:
        peer.close()


def test_client_watch_yields_reports_and_ends_with_the_stream(server: ControlServer) -> None:
    reports = ControlClient(server.path).watch(every=1)
    received: list[dict[str, Any]] = []

    def consume() -> None:
        received.extend(reports)

    consumer = threading.Thread(target=consume)
    consumer.start()
    wait_until(lambda: server.counters()["watchers"] > 0, DEADLINE_S, what="the watch")
    server.broadcast({"n": 1})
    server.broadcast({"n": 2})
    server.close()
    consumer.join(DEADLINE_S)
    assert received == [{"n": 1}, {"n": 2}]
