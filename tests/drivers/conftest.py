"""Shared fixtures for the drivers tests: every test must leave no bus, thread or fd behind."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import canopen
import pytest

from tests.helpers import failing_on_leaks, poll_until

_names = itertools.count()


@pytest.fixture(autouse=True)
def _no_leaks() -> Iterator[None]:
    with failing_on_leaks():
        yield


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    """A virtual CAN channel name unique to this test."""
    return f"drivers-{request.node.name}-{next(_names)}"


def virtual_bus(channel: str) -> can.BusABC:
    bus: can.BusABC = can.Bus(
        interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
    )
    return bus


class Client:
    """The test's own station on a virtual channel: a canopen network that records frames."""

    def __init__(self, channel: str) -> None:
        self.bus = virtual_bus(channel)
        self.frames: list[tuple[float, int, bytes]] = []
        self._cond = threading.Condition()
        self.network: Any = canopen.Network(self.bus)
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.listeners.append(self._record)
        self.network.connect()

    def _record(self, msg: can.Message) -> None:
        with self._cond:
            self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))
            self._cond.notify_all()

    def send(self, can_id: int, data: bytes = b"") -> None:
        self.network.send_message(can_id, data)

    def of(self, can_id: int) -> list[bytes]:
        with self._cond:
            return [data for _, cid, data in self.frames if cid == can_id]

    def close(self) -> None:
        self.network.disconnect()


@pytest.fixture
def client(channel: str) -> Iterator[Client]:
    """A recording canopen station on this test's channel."""
    station = Client(channel)
    yield station
    station.close()


@pytest.fixture
def until() -> Callable[..., bool]:
    """``until(predicate, timeout=30.0)``: poll until true; False on timeout.

    The deadline is generous (tests.helpers.WAIT_TIMEOUT_S): a wait that passes ends as soon
    as the predicate holds, and a machine with every core busy may need seconds.
    """
    return poll_until
