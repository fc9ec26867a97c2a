"""``DemoConfig``: every option combination it accepts gives a CANopen source that starts.

The demo derives the answer deadline from the SYNC rate; the source refuses a deadline that
keeps more cycles open than half the SYNC counter range. Both must follow one rule, so the
whole accepted speed range is walked here (constructing configurations, not running demos).
"""

from __future__ import annotations

import numpy as np
import pytest

from drivers.canopen_source import SourceConfig
from gateway.demo import DemoConfig, answer_deadline_s


def source_for(config: DemoConfig) -> SourceConfig:
    """The source configuration run_demo builds for ``config`` (seed-9: nine nodes)."""
    sync_hz = config.rate_hz * config.speed
    return SourceConfig(
        node_ids=tuple(range(1, 10)),
        sync_rate_hz=sync_hz,
        deadline_s=answer_deadline_s(sync_hz),
        sample_queue=2048,
    )


@pytest.mark.parametrize("speed", [float(s) for s in np.round(np.arange(0.1, 10.0001, 0.05), 2)])
def test_every_accepted_speed_gives_a_valid_source(speed: float) -> None:
    config = DemoConfig(speed=speed)
    source = source_for(config)
    assert source.max_open_cycles <= source.sync_counter_max // 2


@pytest.mark.parametrize("speed", [7.0, 8.0, 9.0, 9.99, 10.0])
def test_speeds_seven_to_ten_were_refused_by_the_source(speed: float) -> None:
    source = source_for(DemoConfig(speed=speed))
    # still at least a few SYNC periods for the answers of nodes on a busy machine
    assert source.deadline >= 10 * source.period_s


@pytest.mark.parametrize("rate_hz", [50.0, 100.0, 200.0, 400.0, 1000.0])
def test_other_sample_rates_over_their_accepted_speeds(rate_hz: float) -> None:
    for speed in np.linspace(0.1, 10.0, 34):
        try:
            config = DemoConfig(rate_hz=rate_hz, speed=float(speed))
        except ValueError as error:
            assert "speed" in str(error)  # refused by the demo's own limits, named
            continue
        source_for(config)


def test_default_deadline_is_unchanged() -> None:
    # 2x real time at 200 Hz: 50 SYNC periods at 400 Hz, below the 0.25 s cap
    assert answer_deadline_s(400.0) == pytest.approx(0.125)
    assert answer_deadline_s(20.0) == pytest.approx(0.25)
