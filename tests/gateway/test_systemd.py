"""The sd_notify protocol against a fake NOTIFY_SOCKET, and the watchdog environment."""

from __future__ import annotations

import logging
import os
import socket
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway import systemd
from gateway.systemd import STATUS_MAX_CHARS, SystemdNotifier, watchdog_interval_s


class FakeManager:
    """The service manager's end: a datagram socket that records what it receives."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind("\0" + path[1:] if path.startswith("@") else path)

    def receive(self, timeout: float = 10.0) -> dict[str, str]:
        self.sock.settimeout(timeout)
        data = self.sock.recv(65536).decode()
        assert data.endswith("\n"), data
        return dict(line.split("=", 1) for line in data.splitlines())

    def nothing_pending(self) -> bool:
        self.sock.setblocking(False)
        try:
            self.sock.recv(65536)
        except BlockingIOError:
            return True
        return False

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def manager(tmp_path: Path) -> Iterator[FakeManager]:
    fake = FakeManager(str(tmp_path / "notify.sock"))
    yield fake
    fake.close()


@pytest.fixture
def abstract_manager() -> Iterator[FakeManager]:
    fake = FakeManager(f"@accelgw-test-{os.getpid()}-{uuid.uuid4().hex}")
    yield fake
    fake.close()


@pytest.fixture
def notifiers() -> Iterator[list[SystemdNotifier]]:
    """Notifiers made by a test, closed after it (each holds a socket once it sent)."""
    made: list[SystemdNotifier] = []
    yield made
    for notifier in made:
        notifier.close()


def test_every_message_reaches_a_path_socket(
    manager: FakeManager, monkeypatch: pytest.MonkeyPatch, notifiers: list[SystemdNotifier]
) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", manager.path)
    notifier = SystemdNotifier()
    notifiers.append(notifier)
    assert notifier.enabled and notifier.socket_path == manager.path
    assert notifier.ready("9/9 nodes")
    assert manager.receive() == {"READY": "1", "STATUS": "9/9 nodes"}
    assert notifier.ready()
    assert manager.receive() == {"READY": "1"}
    assert notifier.status("cycle 200 Hz, all OK")
    assert manager.receive() == {"STATUS": "cycle 200 Hz, all OK"}
    assert notifier.watchdog()
    assert manager.receive() == {"WATCHDOG": "1"}
    before = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    assert notifier.reloading()
    after = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    message = manager.receive()
    assert message["RELOADING"] == "1"
    assert before <= int(message["MONOTONIC_USEC"]) <= after
    assert notifier.stopping()
    assert manager.receive() == {"STOPPING": "1"}
    assert notifier.sent == 6 and notifier.send_errors == 0
    notifier.close()
    notifier.close()


def test_one_datagram_keeps_the_fields_in_order(
    manager: FakeManager, notifiers: list[SystemdNotifier]
) -> None:
    notifier = SystemdNotifier(manager.path)
    notifiers.append(notifier)
    assert notifier.notify(STATUS="x", ERRNO=5, MAINPID=os.getpid())
    manager.sock.settimeout(10.0)
    assert manager.sock.recv(4096) == f"STATUS=x\nERRNO=5\nMAINPID={os.getpid()}\n".encode()


def test_abstract_namespace_socket(
    abstract_manager: FakeManager, notifiers: list[SystemdNotifier]
) -> None:
    notifier = SystemdNotifier(abstract_manager.path)
    notifiers.append(notifier)
    assert notifier.watchdog()
    assert abstract_manager.receive() == {"WATCHDOG": "1"}


def test_abstract_namespace_from_the_environment(
    abstract_manager: FakeManager, monkeypatch: pytest.MonkeyPatch, notifiers: list[SystemdNotifier]
) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", abstract_manager.path)
    notifier = SystemdNotifier()
    notifiers.append(notifier)
    assert notifier.ready()
    assert abstract_manager.receive() == {"READY": "1"}


@pytest.mark.parametrize("value", [None, ""])
def test_without_notify_socket_nothing_is_sent(
    manager: FakeManager,
    monkeypatch: pytest.MonkeyPatch,
    value: str | None,
    notifiers: list[SystemdNotifier],
) -> None:
    if value is None:
        monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    else:
        monkeypatch.setenv("NOTIFY_SOCKET", value)
    notifier = SystemdNotifier()
    notifiers.append(notifier)
    assert not notifier.enabled and notifier.socket_path is None
    results = [
        notifier.ready("x"),
        notifier.status("x"),
        notifier.watchdog(),
        notifier.reloading(),
        notifier.stopping(),
        notifier.notify(READY=1),
    ]
    assert results == [False] * 6
    assert notifier.sent == 0 and notifier.send_errors == 0
    assert manager.nothing_pending()


def test_status_is_one_line_without_control_characters(
    manager: FakeManager, notifiers: list[SystemdNotifier]
) -> None:
    notifier = SystemdNotifier(manager.path)
    notifiers.append(notifier)
    assert notifier.status("S1 FAILED\nz' EXCLUDED\x1b[31m\ttab\x7f\x85end")
    assert manager.receive() == {"STATUS": "S1 FAILED z' EXCLUDED [31m tab end"}
    assert notifier.status("x" * 1000)
    status = manager.receive()["STATUS"]
    assert len(status) == STATUS_MAX_CHARS and status.endswith("...")


def test_unsendable_fields_are_refused_counted_and_logged_once(
    manager: FakeManager, caplog: pytest.LogCaptureFixture, notifiers: list[SystemdNotifier]
) -> None:
    notifier = SystemdNotifier(manager.path)
    notifiers.append(notifier)
    with caplog.at_level(logging.WARNING, logger=systemd.__name__):
        assert not notifier.notify(STATUS="two\nlines")
        assert not notifier.notify(lower=1)
    assert notifier.send_errors == 2 and notifier.sent == 0
    assert len(caplog.records) == 1
    assert manager.nothing_pending()


def test_a_vanished_manager_never_raises_and_is_logged_once(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, notifiers: list[SystemdNotifier]
) -> None:
    notifier = SystemdNotifier(str(tmp_path / "nobody-listens.sock"))
    notifiers.append(notifier)
    with caplog.at_level(logging.WARNING, logger=systemd.__name__):
        results = [notifier.watchdog() for _ in range(50)]
    assert results == [False] * 50
    assert notifier.send_errors == 50
    assert len(caplog.records) == 1 and "nobody-listens.sock" in caplog.records[0].getMessage()


def test_a_full_manager_queue_drops_instead_of_blocking(
    manager: FakeManager, notifiers: list[SystemdNotifier]
) -> None:
    notifier = SystemdNotifier(manager.path)
    notifiers.append(notifier)
    deadline = time.monotonic() + 60.0
    # the fake manager never reads: its queue fills and sends must fail, not block
    while notifier.send_errors == 0 and time.monotonic() < deadline:
        notifier.status("y" * STATUS_MAX_CHARS)
    assert notifier.send_errors >= 1 and notifier.sent >= 1


@pytest.mark.parametrize(
    ("path", "why"),
    [
        ("relative/notify.sock", "absolute path"),
        ("@", "names no abstract socket"),
        ("/" + "x" * 200, "at most 107"),
        ("/a\0b", "NUL"),
    ],
)
def test_bad_explicit_socket_path_is_one_line_error(path: str, why: str) -> None:
    with pytest.raises(ValueError, match="socket_path") as error:
        SystemdNotifier(path)
    assert why in str(error.value) and "\n" not in str(error.value)


def test_bad_notify_socket_in_environment_disables_with_a_warning(
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    notifiers: list[SystemdNotifier],
) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", "vsock:2:1234")
    with caplog.at_level(logging.WARNING, logger=systemd.__name__):
        notifier = SystemdNotifier()
    notifiers.append(notifier)
    assert not notifier.enabled and not notifier.ready()
    assert "NOTIFY_SOCKET" in caplog.text and "vsock:2:1234" in caplog.text


# ------------------------------------------------------------------- the watchdog environment
def test_watchdog_interval_from_usec(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "5000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    assert watchdog_interval_s() == 5.0


def test_watchdog_interval_for_our_pid_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "2500000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert watchdog_interval_s() == 2.5
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid() + 1))
    assert watchdog_interval_s() is None


def test_no_watchdog_without_usec(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert watchdog_interval_s() is None
    monkeypatch.setenv("WATCHDOG_USEC", "")
    assert watchdog_interval_s() is None


@pytest.mark.parametrize(("usec", "pid"), [("abc", ""), ("0", ""), ("-5", ""), ("100", "me")])
def test_unparsable_watchdog_environment_means_none(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, usec: str, pid: str
) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", usec)
    monkeypatch.setenv("WATCHDOG_PID", pid)
    with caplog.at_level(logging.WARNING, logger=systemd.__name__):
        assert watchdog_interval_s() is None
    assert "WATCHDOG_" in caplog.text
