"""Make ``capture.log`` and ``capture.toml``: a recorded simulated flight with a fault.

The simulated rig of ``accelgw simulate`` (nine CANopen nodes following the SYNC) and the
gateway service as ``accelgw run`` runs it (SYNC producer at 200 Hz, sample times from its
clock, publishing its frames) meet on a python-can ``virtual`` channel; a third station on
that channel writes every frame in candump ``-L`` form, as ``candump -L can0`` would. The
flight is the simulator's (a burn along +x with lateral pulses), 10 s long, with a stuck
sensor and a scale-factor step, so that the gateway's Health frames carry a fault's isolation
and its confirmation. ``capture.toml`` is the gateway's configuration, for
``accelgw replay capture.log --config capture.toml``.

Run from the repository root (it takes about 15 s of wall clock)::

    python tests/data/make_capture.py            # writes tests/data/capture.{log,toml}
    python tests/data/make_capture.py --out DIR
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

# The repository's own packages, not a copy installed elsewhere: run as a script, Python puts
# this file's directory first on the path, not the repository.
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import can

from gateway.config import GatewayConfig
from gateway.demo import answer_deadline_s
from gateway.service import GatewayService
from gateway.simulate import RigSimulation, SimulationConfig

#: The flight: seconds, Hz, seed, and the injected faults (``accelgw simulate --fault`` forms).
DURATION_S = 10.0
RATE_HZ = 200.0
SEED = 2026
FAULTS = ("stuck:z':3",)
CHANNEL = "can0"
#: How long the gateway may take to see the rig's nodes, and the flight to end, at most.
START_TIMEOUT_S = 30.0
FLIGHT_TIMEOUT_S = 120.0
#: Cycles the gateway goes on after the rig's flight ended (its last answers come in).
TAIL_CYCLES = 20


def capture_config() -> GatewayConfig:
    """The gateway's configuration, as written to ``capture.toml``."""
    return GatewayConfig().replace(
        source={
            "interface": "virtual",
            "channel": CHANNEL,
            "node_ids": list(range(1, 10)),
            "sync_rate_hz": RATE_HZ,
            # generous, as the demo's: the nodes are threads of this process
            "deadline_s": answer_deadline_s(RATE_HZ),
            "ready_nodes": 9,
            "ready_timeout_s": START_TIMEOUT_S,
        },
        layout={"preset": "seed-9"},
        fdir={"noise_sigma": 2e-3},
        writeback={"policy": "auto", "min_interval_s": 0.0},
        control={"socket": ""},
    )


def make_capture(out_dir: Path) -> tuple[Path, Path]:
    """Record one flight; return the paths of the log and the configuration."""
    log_path = out_dir / "capture.log"
    config_path = out_dir / "capture.toml"
    config = capture_config()
    config_path.write_text(
        "# The gateway configuration of capture.log (made by make_capture.py).\n"
        + config.to_toml(),
        encoding="ascii",
    )
    rig_config = SimulationConfig(
        interface="virtual",
        channel=CHANNEL,
        duration_s=DURATION_S,
        rate_hz=RATE_HZ,
        seed=SEED,
        faults=FAULTS,
    )
    with tempfile.TemporaryDirectory(prefix="accelgw-capture-") as workdir:
        live = config.replace(state={"journal": f"{workdir}/journal.jsonl"})
        recorder = can.Bus(
            interface="virtual", channel=CHANNEL, receive_own_messages=False, ignore_config=True
        )
        writer = can.Logger(str(log_path))
        notifier = can.Notifier(recorder, [writer], timeout=0.05)
        try:
            with RigSimulation(rig_config) as rig, GatewayService(live) as service:
                deadline = time.monotonic() + FLIGHT_TIMEOUT_S
                while not rig.finished.is_set():
                    if time.monotonic() > deadline:
                        raise RuntimeError("the rig's flight did not end in time")
                    service.cycle(timeout=0.1)
                for _ in range(TAIL_CYCLES):
                    service.cycle(timeout=0.1)
                cycles = service.counters.cycles
                events = list(service.events)
        finally:
            notifier.stop()
            writer.stop()
            recorder.shutdown()
    print(f"{log_path}: {cycles} samples processed live, {len(events)} events", flush=True)
    for event in events:
        print(f"  {event.t:8.3f} s  {event.kind:<12} sensor {event.sensor} {event.fault}")
    return log_path, config_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent, help="directory (tests/data)"
    )
    args = parser.parse_args(argv)
    if not args.out.is_dir():
        print(f"make_capture: --out: {str(args.out)!r} is not a directory", file=sys.stderr)
        return 2
    make_capture(args.out)
    return 0


if __name__ == "__main__":
    threading.current_thread().name = "make-capture"
    sys.exit(main())
