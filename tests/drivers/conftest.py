"""Shared fixtures for the drivers tests: every test must leave no bus, thread or fd behind."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import pytest

from drivers.testing import LeakCheck

_names = itertools.count()


@pytest.fixture(autouse=True)
def _no_leaks() -> Iterator[None]:
    check = LeakCheck()
    yield
    leaks = check.leaks()
    if leaks:
        pytest.fail("resource leak: " + "; ".join(leaks), pytrace=False)


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    """A virtual CAN channel name unique to this test."""
    return f"drivers-{request.node.name}-{next(_names)}"
