"""Shared pieces of the service tests on the virtual bus."""

from __future__ import annotations

from pathlib import Path

from gateway.config import GatewayConfig

#: The flight's sample rate and how much faster the virtual bus replays it.
RATE_HZ = 200.0
SPEED = 2.0


def service_config(tmp: Path, channel: str) -> GatewayConfig:
    """The daemon's configuration for a virtual-bus test: files in ``tmp``, writes at once."""
    return GatewayConfig().replace(
        source={
            "interface": "virtual",
            "channel": channel,
            "sync_rate_hz": RATE_HZ * SPEED,
            "deadline_s": 0.125,
            "ready_timeout_s": 60.0,
        },
        writeback={"policy": "auto", "min_interval_s": 0.0},
        state={"journal": str(tmp / "journal.jsonl")},
        control={"socket": str(tmp / "control.sock")},
    )
