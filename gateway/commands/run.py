"""``accelgw run --config FILE``: the gateway daemon.

Reads the nine channels, runs the FDIR pipeline on every sample, publishes the gateway's
frames, writes accepted scale factors into the devices (journalled, read back) and serves the
control socket. Under systemd (``Type=notify``) it says READY once the nodes answered, sends
STATUS lines and watchdog pings while cycles complete; SIGHUP reloads the configuration
(a bad file is refused and the running one kept), SIGTERM and SIGINT stop it gracefully (a
second one stops at once).

Exit codes: 0 stopped on request, 1 could not start or failed while running, 2 bad
configuration.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType
from typing import Any

from gateway.config import ConfigError, load_config
from gateway.logsetup import set_level

DEFAULT_CONFIG = "/etc/accelgw/accelgw.toml"

logger = logging.getLogger(__name__)


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "run",
        help="the gateway daemon: source, FDIR, publisher, write-back, control socket",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--config", default=DEFAULT_CONFIG, help=f"configuration file (default {DEFAULT_CONFIG})"
    )
    parser.set_defaults(func=run)


@contextlib.contextmanager
def service_signals(stop: threading.Event, reload: Any) -> Iterator[None]:
    """SIGTERM/SIGINT set ``stop`` (a second one exits at once); SIGHUP calls ``reload``.

    The previous handlers come back on exit.
    """

    def on_stop(signum: int, frame: FrameType | None) -> None:
        if stop.is_set():
            raise SystemExit(128 + signum)
        logger.info("%s: stopping", signal.Signals(signum).name)
        stop.set()

    def on_hup(signum: int, frame: FrameType | None) -> None:
        reload()

    previous = {
        sig: signal.signal(sig, handler)
        for sig, handler in (
            (signal.SIGTERM, on_stop),
            (signal.SIGINT, on_stop),
            (signal.SIGHUP, on_hup),
        )
    }
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run(args: argparse.Namespace) -> int:
    from gateway.service import GatewayService, ServiceError

    try:
        config = load_config(args.config)
    except ConfigError as error:
        for problem in error.problems:
            print(f"accelgw run: error: {problem}", file=sys.stderr)
        return 2
    if getattr(args, "log_level", None) is None:  # --log-level, when given, wins
        set_level(config.service.log_level)
    stop = threading.Event()
    try:
        service = GatewayService(config)
    except ServiceError as error:
        print(f"accelgw run: error: {error}", file=sys.stderr)
        return 2
    with service_signals(stop, lambda: service.request_reload(args.config)):
        try:
            service.start()
        except ServiceError as error:
            print(f"accelgw run: error: {error}", file=sys.stderr)
            return 1
        try:
            service.run(stop)
        finally:
            service.close()
    return 0
