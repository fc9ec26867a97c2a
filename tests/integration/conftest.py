"""Integration tests on the python-can virtual bus, in one process.

Every test here must leave no bus, notifier, thread or file descriptor behind: a leaked virtual
channel would let later tests see each other's traffic.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.helpers import failing_on_leaks


@pytest.fixture(autouse=True)
def _no_leaks() -> Iterator[None]:
    with failing_on_leaks():
        yield
