"""Heartbeat and NMT supervision on its own, on a fake clock (times passed in by the test)."""

from __future__ import annotations

import pytest

from drivers import device_profile as P
from drivers.errors import DriverConfigError
from drivers.supervision import RESTART_INTERVAL_S, HeartbeatVerdict, NodeSupervisor

HEARTBEAT = bytes([P.NMT_OPERATIONAL])
BOOT_UP = bytes([P.NMT_BOOTUP])
PRE_OPERATIONAL = bytes([P.NMT_PRE_OPERATIONAL])


class FakeClock:
    """Monotonic seconds that move only when the test says so."""

    def __init__(self, start: float = 100.0) -> None:
        self.now = start

    def advance(self, seconds: float) -> float:
        self.now += seconds
        return self.now


def _supervisor(n: int = 3, timeout_s: float | None = 0.3) -> tuple[NodeSupervisor, FakeClock]:
    clock = FakeClock()
    supervisor = NodeSupervisor(n, timeout_s=timeout_s, restart_nodes=True)
    supervisor.begin(clock.now)
    return supervisor, clock


def test_a_silent_node_is_lost_once_after_the_timeout() -> None:
    supervisor, clock = _supervisor()
    for _ in range(5):  # nodes 0 and 2 keep sending, node 1 never does
        clock.advance(0.1)
        assert supervisor.heartbeat(0, HEARTBEAT, clock.now) is HeartbeatVerdict.ALIVE
        assert supervisor.heartbeat(2, HEARTBEAT, clock.now) is HeartbeatVerdict.ALIVE
        lost = supervisor.lost(clock.now)
        assert lost == ([1] if clock.now == pytest.approx(100.4) else [])
    assert supervisor.lost(clock.advance(10.0)) == [0, 2]  # now the others fell silent too
    assert supervisor.lost(clock.advance(10.0)) == []  # edge-triggered: not named again


def test_not_lost_at_exactly_the_timeout() -> None:
    supervisor, clock = _supervisor(n=1, timeout_s=0.5)
    assert supervisor.lost(clock.advance(0.5)) == []
    assert supervisor.lost(clock.advance(1e-6)) == [0]


def test_a_node_back_is_lost_again_only_after_a_new_silence() -> None:
    supervisor, clock = _supervisor(n=1)
    assert supervisor.lost(clock.advance(0.5)) == [0]
    assert supervisor.heartbeat(0, HEARTBEAT, clock.advance(0.1)) is HeartbeatVerdict.ALIVE
    assert supervisor.node_states() == ("OPERATIONAL",)
    assert supervisor.lost(clock.advance(0.2)) == []  # back: its heartbeat is fresh
    assert supervisor.lost(clock.advance(0.2)) == [0]  # silent again for 0.4 s


def test_boot_up_is_counted_and_asks_for_calibration_and_start() -> None:
    supervisor, clock = _supervisor()
    assert supervisor.node_states() == (None, None, None)
    assert supervisor.heartbeat(1, BOOT_UP, clock.advance(0.1)) is HeartbeatVerdict.BOOTED
    assert supervisor.boots == [0, 1, 0]
    assert supervisor.node_states() == (None, "BOOT-UP", None)
    # pre-operational right after its boot-up: the start is already under way, no second one
    verdict = supervisor.heartbeat(1, PRE_OPERATIONAL, clock.advance(0.1))
    assert verdict is HeartbeatVerdict.ALIVE
    assert supervisor.node_states()[1] == "PRE-OPERATIONAL"


def test_a_node_not_running_is_restarted_at_most_once_an_interval() -> None:
    supervisor, clock = _supervisor(n=1)
    supervisor.started(0, clock.now)
    step = 0.125  # exact in binary, so the interval's boundary is hit exactly
    verdicts = [supervisor.heartbeat(0, PRE_OPERATIONAL, clock.advance(step)) for _ in range(24)]
    restarted_at = [
        round((k + 1) * step, 3)
        for k, v in enumerate(verdicts)
        if v is HeartbeatVerdict.NOT_RUNNING
    ]
    # none within RESTART_INTERVAL_S of the start (1.0 s itself is not beyond it), then one
    # each time the interval since the last has passed
    assert RESTART_INTERVAL_S == 1.0
    assert restarted_at == [1.125, 2.25]


def test_no_restart_when_told_not_to_start_nodes() -> None:
    supervisor = NodeSupervisor(1, timeout_s=None, restart_nodes=False)
    supervisor.begin(0.0)
    assert supervisor.heartbeat(0, PRE_OPERATIONAL, 5.0) is HeartbeatVerdict.ALIVE
    assert supervisor.lost(1e6) == []  # no timeout: heartbeats not supervised


def test_a_heartbeat_of_the_wrong_length_is_counted_and_ignored() -> None:
    supervisor, clock = _supervisor(n=2)
    verdict = supervisor.heartbeat(1, b"\x05\x00", clock.advance(0.1))
    assert verdict is HeartbeatVerdict.MALFORMED
    assert supervisor.heartbeat(1, b"", clock.now) is HeartbeatVerdict.MALFORMED
    assert supervisor.heartbeat_errors == [0, 2]
    assert supervisor.node_states() == (None, None)
    assert supervisor.lost(clock.advance(0.25)) == [0, 1]  # a bad frame is no sign of life


def test_the_toggle_bit_is_ignored_and_unknown_states_shown_in_hex() -> None:
    supervisor, clock = _supervisor(n=2)
    supervisor.heartbeat(0, bytes([0x80 | P.NMT_OPERATIONAL]), clock.now)
    supervisor.heartbeat(1, b"\x33", clock.now)
    assert supervisor.node_states() == ("OPERATIONAL", "0x33")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n": 0, "timeout_s": 1.0}, "n: value 0 must be an integer >= 1"),
        ({"n": 9, "timeout_s": 0.0}, "timeout_s: value 0.0 must be > 0 and finite"),
        ({"n": 9, "timeout_s": float("inf")}, "timeout_s: value inf must be > 0 and finite"),
    ],
)
def test_bad_arguments_name_the_field(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(DriverConfigError, match=message):
        NodeSupervisor(restart_nodes=True, **kwargs)  # type: ignore[arg-type]
