"""Helpers shared by the test packages: waiting, a leak check, a fake terminal, probes.

Import them as ``from tests.helpers import wait_until`` (pytest runs with
``--import-mode=importlib`` from the repository root, where ``tests`` is a namespace package).

A test that depends on another thread or process never asserts a state after a fixed sleep: it
waits for the state with :func:`wait_until`, whose deadline is generous (a machine whose cores
are all busy may take seconds for what an idle one does in milliseconds), and which fails with
what it waited for.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from drivers.testing import LeakCheck

#: The repository root: where ``python -c`` probes run, so they import this tree's packages.
REPO_ROOT = Path(__file__).resolve().parents[1]

#: Default deadline of :func:`wait_until`: long enough for a machine with every core busy.
WAIT_TIMEOUT_S = 30.0

#: Start-up code that gives a child Python's own Ctrl-C handler before it runs the CLI. A
#: child of a shell script's background job inherits SIGINT ignored (POSIX shells do that
#: when job control is off, as in `make test &` or a CI runner's script) and Python keeps an
#: ignored SIGINT ignored: a test that interrupts a child as Ctrl-C at a terminal would must
#: not depend on how the test run itself was started.
WITH_CTRL_C = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)"
#: The command line of this source tree in a child process (not whichever accelgw is
#: installed), Ctrl-C handled as at a terminal.
ACCELGW = [
    sys.executable,
    "-c",
    f"{WITH_CTRL_C}; import sys; from gateway.cli import main; sys.exit(main())",
]

#: How often :func:`wait_until` looks again (short: a passing wait costs little more than the
#: time the condition takes to become true).
_POLL_S = 0.005


def poll_until(
    predicate: Callable[[], object], timeout: float = WAIT_TIMEOUT_S, poll_s: float = _POLL_S
) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` seconds have passed.

    Parameters
    ----------
    predicate
        Called repeatedly; truthy ends the wait.
    timeout
        Seconds to wait at the most (> 0).
    poll_s
        Seconds between two calls.

    Returns
    -------
    bool
        Whether the predicate became true in time (it is called once more at the deadline,
        so a condition met just then still counts).
    """
    if not timeout > 0:
        raise ValueError(f"timeout: {timeout!r} s is not > 0")
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return bool(predicate())
        time.sleep(poll_s)
    return True


def wait_until(
    predicate: Callable[[], object],
    timeout: float = WAIT_TIMEOUT_S,
    what: str = "the condition",
    poll_s: float = _POLL_S,
) -> None:
    """Wait until ``predicate`` is true; fail the test, saying what it waited for, if not.

    Parameters
    ----------
    predicate
        Called repeatedly; truthy ends the wait.
    timeout
        Seconds to wait at the most (> 0); keep it generous, a passing wait ends early.
    what
        What the predicate means, for the failure message ("node 5 OPERATIONAL").
    poll_s
        Seconds between two calls.

    Raises
    ------
    AssertionError
        When the deadline passed with the predicate still false.
    """
    if not poll_until(predicate, timeout, poll_s):
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


@contextlib.contextmanager
def failing_on_leaks() -> Iterator[None]:
    """Fail the test when the block leaves a bus, notifier, thread or file descriptor behind.

    For an autouse fixture of the directories whose tests open buses (``yield`` inside it):
    a leaked virtual channel would let later tests see each other's traffic.
    """
    check = LeakCheck()
    yield
    leaks = check.leaks()
    if leaks:
        pytest.fail("resource leak: " + "; ".join(leaks), pytrace=False)


class Terminal:
    """A stand-in stderr that says it is a terminal and keeps what is written to it."""

    def __init__(self) -> None:
        self.text = ""

    def isatty(self) -> bool:
        """Yes: the code under test takes its terminal branch."""
        return True

    def write(self, text: str) -> int:
        """Keep ``text``; return its length as a stream does."""
        self.text += text
        return len(text)

    def flush(self) -> None:
        """Nothing buffered."""


def run_probe(code: str, env: dict[str, str] | None = None, timeout: float = 120.0) -> str:
    """Run ``code`` in a fresh interpreter at the repository root and return its stdout.

    A fresh process is what shows which modules an import loads (this process has loaded
    everything already).

    Parameters
    ----------
    code
        The program, given to ``python -c``.
    env
        Its environment (None: this process's).
    timeout
        Seconds the process may take (numpy's and scipy's imports are slow on a busy machine).

    Returns
    -------
    str
        Its standard output.

    Raises
    ------
    subprocess.CalledProcessError
        When it exits with a code other than 0.
    """
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=True,
    )
    return proc.stdout
