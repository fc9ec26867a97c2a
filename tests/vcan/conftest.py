"""The vcan tier: real SocketCAN (vcan0), the rig, the daemon and the clients in separate processes.

Run by ``tests/vcan/run-tier.sh`` (``make test-vcan``), which provides vcan0, in a throwaway VM
when this kernel has no SocketCAN.

The product's processes (test_vcan_product.py) are started and logged by the cross-process
tier's helpers (tests/multiprocess/harness.py): each one's stdout and stderr go to files,
added to the report of a failing test, and every deadline of theirs, pytest-timeout's
per-test limit included, is multiplied by the factor `harness.timeout_scale` measures once
at the start of the session (a VM under software emulation measures 10 or more).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
# `pytest` run as a script (not `python -m pytest`) does not put the checkout on sys.path
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.multiprocess.harness import (  # noqa: E402
    BusAddress,
    add_process_logs,
    processes,
    scale,
    scale_header,
    timeout_scale,
)

__all__ = ["processes", "scale"]

CHANNEL = os.environ.get("ACCELGW_VCAN", "vcan0")


def _vcan_present() -> bool:
    return Path("/sys/class/net", CHANNEL).exists()


def pytest_report_header(config: pytest.Config) -> str:
    return scale_header()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """pytest-timeout's per-test limit (pyproject.toml) times the factor, for every test here."""
    limit = float(config.getini("timeout") or 300.0) * timeout_scale()
    for item in items:
        if Path(str(item.path)).is_relative_to(HERE):
            item.add_marker(pytest.mark.timeout(limit))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Iterator[None]:  # a hookwrapper: what it yields is given the outcome back
    """A failing test's report carries the stdout and stderr of every process it started."""
    outcome: Any = yield
    add_process_logs(item, outcome.get_result())


@pytest.fixture(scope="session", autouse=True)
def _require_vcan() -> None:
    if not _vcan_present():
        pytest.fail(
            f"{CHANNEL} does not exist: run this tier with tests/vcan/run-tier.sh", pytrace=False
        )


def _load_rig_module() -> object:
    spec = importlib.util.spec_from_file_location("rig_process", HERE / "rig_process.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def stream() -> Callable[[int, int], float]:
    """The rig process's raw-value function, computed independently in the test process."""
    fn: Callable[[int, int], float] = getattr(_load_rig_module(), "stream")  # noqa: B009
    return fn


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    return CHANNEL


@pytest.fixture(scope="session")
def vcan_bus() -> BusAddress:
    """vcan0 as the cross-process helpers name a bus."""
    return BusAddress("socketcan", CHANNEL)


class RigProcess:
    """The simulated rig in a child process (see rig_process.py)."""

    def __init__(self, store_dir: Path) -> None:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen(
            [sys.executable, str(HERE / "rig_process.py"), CHANNEL, str(store_dir)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline().strip()
        if line != "READY":
            self.stop()
            raise RuntimeError(f"rig process did not start: {line!r} {self.stderr}")
        self.stderr = ""

    def stop(self) -> None:
        """Close its stdin (the rig's signal to stop) and wait; pipes closed either way."""
        if self.proc.returncode is None:
            try:
                _, err = self.proc.communicate(timeout=30)  # closes stdin first
            except subprocess.TimeoutExpired:
                self.proc.kill()
                _, err = self.proc.communicate()
            self.stderr = err or ""


@pytest.fixture
def start_rig(tmp_path: Path) -> Iterator[Callable[[], RigProcess]]:
    started: list[RigProcess] = []

    def start() -> RigProcess:
        store = tmp_path / "store"
        store.mkdir(exist_ok=True)
        rig = RigProcess(store)
        started.append(rig)
        return rig

    yield start
    for rig in started:
        rig.stop()
