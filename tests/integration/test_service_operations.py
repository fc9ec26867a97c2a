"""The operator's CLI against a running service, and device writes that do not land.

The service cycles in the test's thread; each CLI command runs in a worker thread (its request
is served between two samples), exactly as a second shell would talk to the daemon.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from dbc import SCALE_EVENT, Codec
from gateway import cli
from gateway.service import GatewayService
from gateway.simulate import RigSimulation, SimulationConfig
from gateway.systemd import SystemdNotifier
from tests.helpers import wait_until
from tests.integration.helpers import RATE_HZ, service_config

pytestmark = [pytest.mark.integration, pytest.mark.slow]

S1 = 6
ABORT_READ_ONLY = 0x06010002  # CiA 301: attempt to write a read-only object


def _rig(tmp: Path, channel: str, faults: tuple[str, ...]) -> RigSimulation:
    (tmp / "nvm").mkdir(exist_ok=True)
    return RigSimulation(
        SimulationConfig(
            interface="virtual",
            channel=channel,
            duration_s=60.0,
            faults=faults,
            nvm_dir=str(tmp / "nvm"),
            loop=True,
        )
    )


def _cycle_until(service: GatewayService, done: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        service.cycle(timeout=0.05)
    return True


@pytest.fixture
def running(tmp_path: Path) -> Iterator[tuple[GatewayService, str]]:
    channel = "test-operations"
    with _rig(tmp_path, channel, ()):
        config = service_config(tmp_path, channel)
        service = GatewayService(config, sample_rate_hz=RATE_HZ)
        with service:
            assert _cycle_until(service, lambda: service.counters.cycles > 100, 60.0)
            yield service, config.control.socket


def _cli(
    service: GatewayService,
    capsys: pytest.CaptureFixture[str],
    *argv: str,
    timeout: float = 60.0,
) -> tuple[int, str, str]:
    """Run ``accelgw ARGV`` in a worker thread while the service cycles."""
    result: list[int] = []
    capsys.readouterr()
    worker = threading.Thread(target=lambda: result.append(cli.main(list(argv))))
    worker.start()
    assert _cycle_until(service, lambda: not worker.is_alive(), timeout)
    worker.join()
    out, err = capsys.readouterr()
    return result[0], out, err


def test_every_operator_command_against_the_running_service(
    running: tuple[GatewayService, str], capsys: pytest.CaptureFixture[str]
) -> None:
    service, sock = running
    opt = ("--socket", sock)
    code, out, _ = _cli(service, capsys, "status", *opt)
    assert code == 0 and "NOMINAL" in out
    # the source's own counters, per node as 0/0/... in the text, as numbers in the JSON
    assert "samples_dropped=0" in out and "missing=" in out
    code, out, _ = _cli(service, capsys, "status", "--json", *opt)
    assert code == 0 and '"mode"' in out
    source = json.loads(out)["source"]
    assert source["cycles"] > 0 and len(source["received"]) == 9
    code, out, _ = _cli(service, capsys, "scale", "get", "S2", *opt)
    assert code == 0 and "S2" in out
    # a write within the limits lands in the node, read back and stored
    code, out, err = _cli(service, capsys, "scale", "set", "S2", "1.001", *opt)
    assert code == 0, err
    node = service.source.store.read(7)  # type: ignore[union-attr]
    assert node.scale == pytest.approx(1.001, rel=1e-7)
    assert _cycle_until(
        service,
        lambda: float(service.pipeline.scale_factors[7]) == pytest.approx(1.001, rel=1e-7),  # type: ignore[union-attr]
        10.0,
    )
    # beyond the plausibility limit: refused, one line, exit 1; forced: written
    code, _, err = _cli(service, capsys, "scale", "set", "S2", "1.5", *opt)
    assert code == 1 and err.count("\n") == 1 and "S2" in err
    code, _, err = _cli(service, capsys, "scale", "set", "S2", "1.03", "--force", *opt)
    assert code == 0, err
    # unknown sensor: usage, exit 2
    code, _, err = _cli(service, capsys, "exclude", "S9", *opt)
    assert code == 2 and err.count("\n") == 1 and "S9" in err
    code, _, _ = _cli(service, capsys, "exclude", "x", *opt)
    assert code == 0 and service.pipeline is not None and service.pipeline.status[0] == "EXCLUDED"
    code, _, _ = _cli(service, capsys, "include", "x", *opt)
    assert code == 0 and service.pipeline.status[0] == "OK"
    code, _, _ = _cli(service, capsys, "reset-faults", *opt)
    assert code == 0
    # an eq. 6 window on a healthy sensor: its K and uncertainty, nothing written
    code, out, err = _cli(service, capsys, "recalibrate", "y", "--window", "1", *opt)
    assert code == 0, err
    assert "y" in out
    # the daemon absent: exit 3, one line
    code, _, err = _cli(service, capsys, "status", "--socket", sock + ".absent")
    assert code == 3 and err.count("\n") == 1


class _ScaleEvents(can.Listener):
    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.frame_id = codec.frame_id(SCALE_EVENT)
        self.reasons: list[str] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.frame_id:
            self.reasons.append(str(self.codec.decode(msg.arbitration_id, msg.data)["Reason"]))


def test_a_refused_device_write_is_not_believed(tmp_path: Path) -> None:
    """Node 7 refuses 0x2100: the pipeline keeps the device's K and says WRITE_REFUSED."""
    channel = "test-refused"
    events = _ScaleEvents(Codec())
    with (
        _rig(tmp_path, channel, ("scale:S1:4:0.005",)) as rig,
        can.Bus(interface="virtual", channel=channel, ignore_config=True) as bus,
    ):
        rig.rig[S1].refuse(0x2100, 0, ABORT_READ_ONLY)
        notifier = can.Notifier(bus, [events], timeout=0.05)
        try:
            service = GatewayService(service_config(tmp_path, channel), sample_rate_hz=RATE_HZ)
            with service:
                assert _cycle_until(service, lambda: service.counters.writes_failed > 0, 120.0)
                assert service.pipeline is not None
                assert float(service.pipeline.scale_factors[S1]) == 1.0
                assert service.pipeline.status[S1] in ("FAILED", "CALIBRATING")
                assert float(rig.rig[S1].value(0x2100)) == 1.0
                kinds = [e.kind for e in service.events if e.sensor == S1]
                assert "recalibrated" in kinds and "restored" in kinds
                assert _cycle_until(service, lambda: "WRITE_REFUSED" in events.reasons, 10.0)
                assert "RECALIBRATED" not in events.reasons
        finally:
            notifier.stop()


def test_systemd_hears_ready_status_watchdog_reloading_stopping_in_order(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A fake NOTIFY_SOCKET records the service's life; a reload misses no cycle."""
    channel = "test-notify"
    sink = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sink.bind(str(tmp_path / "notify"))
    sink.settimeout(0.2)
    messages: list[str] = []
    listening = threading.Event()
    listening.set()

    def listen() -> None:  # as systemd does: read as they come (the notifier never waits)
        while listening.is_set():
            try:
                messages.append(sink.recv(4096).decode())
            except TimeoutError:
                continue

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    monkeypatch.setenv("WATCHDOG_USEC", "300000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    config = service_config(tmp_path, channel)
    seqs: list[int] = []
    with _rig(tmp_path, channel, ()):
        service = GatewayService(
            config,
            notifier=SystemdNotifier(str(tmp_path / "notify")),
            on_estimate=lambda sample, est: seqs.append(sample.seq),
            sample_rate_hz=RATE_HZ,
        )
        with service:
            assert _cycle_until(service, lambda: len(seqs) > 400, 60.0)
            # a changed threshold and policy: reloaded between two samples
            changed = config.replace(fdir={"confirm_samples": 7}, writeback={"policy": "manual"})
            path = tmp_path / "accelgw.toml"
            path.write_text(changed.to_toml())
            service.request_reload(str(path))
            assert _cycle_until(service, lambda: service.counters.reloads == 1, 30.0)
            assert service.pipeline is not None and service.pipeline.confirm_samples == 7
            assert service.writeback is not None and service.writeback.policy.mode == "manual"
            # a bad file is refused and the running configuration stays
            path.write_text("[fdir]\nconfirm_samples = -1\n")
            service.request_reload(str(path))
            assert _cycle_until(service, lambda: service.counters.reloads_refused == 1, 30.0)
            assert service.pipeline.confirm_samples == 7
            n_before = len(seqs)
            assert _cycle_until(service, lambda: len(seqs) > n_before + 200, 60.0)
    wait_until(
        lambda: bool(messages) and messages[-1].startswith("STOPPING"),
        30.0,
        what="the STOPPING notification",
    )
    listening.clear()
    listener.join(5.0)
    sink.close()
    firsts = [m.splitlines()[0].split("=")[0] for m in messages]
    order = [firsts.index(k) for k in ("READY", "WATCHDOG", "RELOADING")]
    assert order == sorted(order)
    assert firsts[-1] == "STOPPING", messages
    assert "STATUS" in firsts
    assert firsts.count("RELOADING") == 2 and firsts.count("READY") == 3
    # no missed cycle across the reloads: every SYNC cycle gave its sample, in order
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
