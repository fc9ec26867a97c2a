"""Integration tests on the python-can virtual bus, in one process.

Every test here must leave no bus, notifier, thread or file descriptor behind: a leaked virtual
channel would let later tests see each other's traffic.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from drivers.testing import LeakCheck


@pytest.fixture(autouse=True)
def _no_leaks() -> Iterator[None]:
    check = LeakCheck()
    yield
    leaks = check.leaks()
    if leaks:
        pytest.fail("resource leak: " + "; ".join(leaks), pytrace=False)
