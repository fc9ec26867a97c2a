"""Hypothesis profiles for the whole suite.

``default`` (what ``make test`` runs) and ``ci`` are short and derandomised, so a run is
reproducible and bounded on a busy machine; ``long`` is for fuzzing sessions: many examples,
random seeds, no deadline. Pick one with pytest's ``--hypothesis-profile=long`` (the suite's
per-test timeout of 300 s still applies; add ``--timeout=0`` for longer sessions). A test that
sets ``max_examples`` itself keeps it in the short profiles; the fuzz tests in
``tests/drivers/test_fuzz.py`` take theirs from the profile.

``--interface`` and ``--channel`` choose the bus of the cross-process tier (tests/multiprocess):
by default each test has a udp_multicast group of its own; ``--interface socketcan --channel
can0`` runs the same tests on a real bus (docs/testing.md, "On a bench rig").
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, settings

_SHORT = {
    "max_examples": 100,
    "derandomize": True,
    "deadline": None,  # time limits per example would fail on a machine whose cores are busy
    "suppress_health_check": [HealthCheck.too_slow],
}

settings.register_profile("default", **_SHORT)
settings.register_profile("ci", **_SHORT)
settings.register_profile(
    "long",
    max_examples=5_000,  # about a minute per fuzz test on one core
    derandomize=False,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("accelgw", "the bus of the cross-process tier (tests/multiprocess)")
    group.addoption(
        "--interface",
        default="udp_multicast",
        help="python-can interface of the rig, the daemon and the monitor (udp_multicast: "
        "a group and port of each test's own; socketcan, pcan, ...: a real or virtual bus)",
    )
    group.addoption(
        "--channel",
        default="",
        help="channel on --interface (can0, vcan0, PCAN_USBBUS1; udp_multicast: a group)",
    )


def pytest_configure(config: pytest.Config) -> None:
    """Load ``default`` unless ``--hypothesis-profile`` chose another (hypothesis loads it)."""
    if not config.getoption("--hypothesis-profile", default=None):
        settings.load_profile("default")
