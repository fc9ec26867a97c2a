"""`SensorHealth` on its own: status changes, persistence, data checks, intermittent episodes."""

from __future__ import annotations

import numpy as np
import pytest

from fdir.health import EXCLUDED, FAILED, OFFLINE, OK, SUSPECT, Event
from fdir.sensor_health import HealthSettings, SensorHealth

N = 4
SETTINGS = HealthSettings(
    confirm_samples=3,
    clear_samples=4,
    offline_after=2,
    online_after=3,
    dead_after=2,
    stuck_after=3,
    intermittent_limit=3,
    intermittent_window_s=10.0,
)


class _Listener:
    """Records every status change reported to the owner."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, bool]] = []

    def __call__(self, j: int, service_changed: bool) -> None:
        self.calls.append((j, service_changed))


def _health(settings: HealthSettings = SETTINGS) -> tuple[SensorHealth, list[Event], _Listener]:
    events: list[Event] = []
    listener = _Listener()
    return SensorHealth(N, settings, events, listener), events, listener


def _kinds(events: list[Event]) -> list[tuple[str, int]]:
    return [(e.kind, e.sensor) for e in events]


def test_a_status_change_records_its_event_and_tells_the_owner() -> None:
    health, events, listener = _health()
    event = health.set_status(1, SUSPECT, "isolated", 2.0, size=0.5)
    assert health.names == ("OK", "SUSPECT", "OK", "OK")
    assert events == [event] and event.kind == "isolated" and event.size == 0.5
    assert listener.calls == [(1, False)]  # still in service
    health.set_status(1, EXCLUDED, "excluded", 3.0)
    assert listener.calls[-1] == (1, True)
    assert not health.healthy[1]


def test_blamed_samples_confirm_and_clean_samples_clear() -> None:
    health, events, _ = _health()
    ready = health.blame((2,), (0.1,), "scale", 0.0)
    assert int(health.status[2]) == SUSPECT and health.kinds[2] == "scale"
    assert not ready.any()
    health.blame((2,), (0.1,), "", 0.005)
    ready = health.blame((2,), (0.1,), "", 0.010)
    assert list(np.flatnonzero(ready)) == [2]  # blamed in confirm_samples = 3 samples
    # not confirmed by the state machine itself (the owner decides): clean samples clear it
    for k in range(SETTINGS.clear_samples):
        health.blame((), (), "", 0.015 + 0.005 * k)
    assert int(health.status[2]) == OK and health.kinds[2] == ""
    assert _kinds(events) == [("isolated", 2), ("cleared", 2)]


def test_a_blame_after_a_clean_sample_starts_the_clean_count_again() -> None:
    health, _, _ = _health()
    health.blame((0,), (), "", 0.0)
    for k in range(SETTINGS.clear_samples - 1):
        health.blame((), (), "", 0.01 * (k + 1))
    health.blame((0,), (), "", 1.0)
    for k in range(SETTINGS.clear_samples - 1):
        health.blame((), (), "", 1.0 + 0.01 * (k + 1))
    assert int(health.status[0]) == SUSPECT


def test_repeated_short_episodes_fail_a_sensor_as_intermittent() -> None:
    health, events, _ = _health()
    for episode in range(SETTINGS.intermittent_limit):
        t0 = 2.0 * episode
        health.blame((3,), (), "", t0)
        for k in range(SETTINGS.clear_samples):
            health.blame((), (), "", t0 + 0.1 * (k + 1))
    # the third episode within 10 s fails it at once, type "unknown" (the classifier names it)
    assert int(health.status[3]) == FAILED
    assert health.kinds[3] == "unknown" and health.intermittent[3]
    assert events[-1].kind == "confirmed" and "intermittent" in events[-1].detail


def test_episodes_outside_the_window_do_not_count() -> None:
    health, _, _ = _health()
    for episode in range(SETTINGS.intermittent_limit + 2):
        t0 = 20.0 * episode  # farther apart than the 10 s window
        health.blame((3,), (), "", t0)
        for k in range(SETTINGS.clear_samples):
            health.blame((), (), "", t0 + 0.1 * (k + 1))
    assert int(health.status[3]) == OK


def test_withdrawn_blame_is_not_counted_as_an_episode() -> None:
    health, events, _ = _health()
    for episode in range(SETTINGS.intermittent_limit):
        health.blame((1,), (), "scale", 1.0 * episode)
        assert int(health.status[1]) == SUSPECT  # never failed as intermittent
        health.withdraw(1, 1.0 * episode + 0.5, "shared with a twin")
    assert int(health.status[1]) == OK and not health.episodes[1]
    assert "confirmed" not in [e.kind for e in events]
    assert events[-1].kind == "cleared" and events[-1].detail == "shared with a twin"


def test_absent_samples_take_a_sensor_offline_and_present_ones_bring_it_back() -> None:
    health, events, _ = _health()
    present = np.array([True, False, True, True])
    for k in range(SETTINGS.offline_after):
        health.count_data(present, present, np.zeros(N, dtype=bool))
        health.check_data(0.01 * k)
    assert int(health.status[1]) == OFFLINE and health.dirty
    everyone = np.ones(N, dtype=bool)
    for k in range(SETTINGS.online_after):
        health.count_data(everyone, everyone, np.zeros(N, dtype=bool))
        health.check_data(1.0 + 0.01 * k)
    assert int(health.status[1]) == OK
    assert _kinds(events) == [("offline", 1), ("online", 1)]
    # the counters run down with the next sample: the owner's quick path is open again
    health.count_data(everyone, everyone, np.zeros(N, dtype=bool))
    assert not health.dirty


@pytest.mark.parametrize(
    ("usable_1", "repeat_1", "count", "kind"),
    [(False, False, SETTINGS.dead_after, "dead"), (True, True, SETTINGS.stuck_after, "stuck")],
)
def test_rejected_or_repeating_values_fail_and_exclude_a_sensor(
    usable_1: bool, repeat_1: bool, count: int, kind: str
) -> None:
    health, events, _ = _health()
    present = np.ones(N, dtype=bool)
    usable = np.array([True, usable_1, True, True])
    repeat = np.array([False, repeat_1, False, False])
    for k in range(count):
        health.count_data(present, usable, repeat)
        health.check_data(0.01 * k)
    assert int(health.status[1]) == EXCLUDED and health.kinds[1] == kind
    assert _kinds(events) == [("confirmed", 1), ("excluded", 1)]


def test_a_scale_fault_stays_failed_and_the_data_checks_still_name_a_stuck_output() -> None:
    health, events, _ = _health()
    health.fail(2, 0.0, "scale")
    assert int(health.status[2]) == FAILED  # a scale fault waits for recalibration
    present = np.ones(N, dtype=bool)
    repeat = np.array([False, False, True, False])
    for k in range(SETTINGS.stuck_after):
        health.count_data(present, present, repeat)
        health.check_data(0.01 * k)
    assert health.kinds[2] == "stuck" and int(health.status[2]) == EXCLUDED
    assert _kinds(events) == [("confirmed", 2), ("classified", 2), ("excluded", 2)]


def test_without_exclusion_other_faults_stay_failed() -> None:
    settings = HealthSettings(exclude_other_faults=False)
    health, events, listener = _health(settings)
    health.fail(0, 0.0, "bias")
    health.reclassify(0, 1.0, "noisy")
    assert int(health.status[0]) == FAILED and health.kinds[0] == "noisy"
    assert _kinds(events) == [("confirmed", 0), ("classified", 0)]
    assert listener.calls[-1] == (0, False)  # the owner refreshes what depends on the type


def test_reset_forgets_everything() -> None:
    health, _, _ = _health()
    health.blame((0,), (), "bias", 0.0)
    health.fail(1, 0.0, "dead")
    health.reset()
    assert health.names == ("OK",) * N and health.kinds == [""] * N
    assert health.healthy.all() and not health.hits.any() and not health.episodes[0]
