"""SIGTERM ends a command the way Ctrl-C does: its resources are released on the way out."""

from __future__ import annotations

import os
import selectors
import signal
import subprocess
import time
from pathlib import Path

import pytest

from gateway import cli
from tests.helpers import ACCELGW

ROOT = Path(__file__).resolve().parents[2]


def test_sigterm_raises_terminated_and_the_handler_is_restored() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(cli.Terminated) as stop, cli.stop_signals_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:  # the handler runs between bytecodes
            time.sleep(0.001)
    assert stop.value.signum == signal.SIGTERM
    assert isinstance(stop.value, KeyboardInterrupt)  # unwinds like Ctrl-C
    assert signal.getsignal(signal.SIGTERM) == before


def test_main_maps_terminated_to_128_plus_the_signal(monkeypatch: pytest.MonkeyPatch) -> None:
    from gateway.commands import analyze

    def stopped(_args: object) -> int:
        raise cli.Terminated(signal.SIGTERM)

    monkeypatch.setattr(analyze, "run", stopped)
    assert cli.main(["analyze"]) == 128 + signal.SIGTERM


def _wait_for_line(proc: subprocess.Popen[str], needle: str, limit_s: float) -> list[str]:
    """Lines of ``proc``'s stdout up to the first holding ``needle``; fails after limit_s."""
    assert proc.stdout is not None
    lines: list[str] = []
    with selectors.DefaultSelector() as selector:
        selector.register(proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + limit_s
        while time.monotonic() < deadline:
            if not selector.select(timeout=deadline - time.monotonic()):
                continue
            line = proc.stdout.readline()
            if not line:
                break  # the demo ended on its own: a failure, reported below
            lines.append(line)
            if needle in line:
                return lines
    raise AssertionError(f"no line with {needle!r} within {limit_s} s: {lines}")


@pytest.mark.slow
@pytest.mark.integration
def test_sigterm_during_the_demo_removes_its_temporary_directory(tmp_path: Path) -> None:
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    env = {**os.environ, "TMPDIR": str(scratch), "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [*ACCELGW, "demo", "--duration", "600", "--speed", "1"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # the status header: the rig, the source and the nodes' directory are all up
        _wait_for_line(proc, "t [s]", limit_s=120.0)
        (made,) = scratch.iterdir()
        assert made.name.startswith("accelgw-demo-")
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err
    assert list(scratch.iterdir()) == []
