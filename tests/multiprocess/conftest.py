"""The cross-process tier: fixtures (from harness.py) and the logs of a failing test.

See harness.py for what the tier runs and how its timeouts scale.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

# `pytest` run as a script (not `python -m pytest`) does not put the checkout on sys.path
_ROOT = str(Path(__file__).resolve().parents[2])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from tests.multiprocess.harness import (  # noqa: E402
    add_process_logs,
    bus_address,
    monitor,
    processes,
    scale,
    scale_header,
)

__all__ = ["bus_address", "monitor", "processes", "scale"]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Iterator[None]:  # a hookwrapper: what it yields is given the outcome back
    """A failing test's report carries the stdout and stderr of every process it started."""
    outcome: Any = yield
    add_process_logs(item, outcome.get_result())


def pytest_report_header(config: pytest.Config) -> str:
    return scale_header()
