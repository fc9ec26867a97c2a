"""The daemon's configuration: one TOML file, every key with a default and a one-line meaning.

The schema is the dataclasses below: one per TOML table, one field per key. Each field's
metadata holds its description and its check, so `example` (the commented file that
``accelgw config example`` prints) and `load` (which ``accelgw run`` and ``accelgw config
check`` use) can never disagree. `load` reports every problem at once, each naming the key,
the value and the admissible range; unknown tables and keys are errors.

```python
config = load_config("/etc/accelgw/accelgw.toml")   # raises ConfigError(problems)
config.source.interface, config.writeback.policy, config.control.socket
```
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.canopen_source import SourceConfig as CanopenSourceConfig
from drivers.errors import DriverConfigError

__all__ = [
    "MAX_CONFIG_BYTES",
    "ConfigError",
    "GatewayConfig",
    "example_config",
    "load_config",
    "parse_config",
]

#: A configuration file larger than this is refused unread.
MAX_CONFIG_BYTES = 1 << 20

Check = Callable[[Any], str | None]


class ConfigError(ValueError):
    """A configuration that cannot be used; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("; ".join(problems))
        self.problems = problems


# -- checks: each returns None when the value is admissible, else what is wrong --------------


def _number(low: float, high: float, *, integer: bool = False) -> Check:
    def check(value: Any) -> str | None:
        if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)):
            return f"is not {'an integer' if integer else 'a number'}"
        if not (math.isfinite(value) and low <= value <= high):
            return f"outside [{low:g}, {high:g}]"
        return None

    return check


def _choice(*allowed: str) -> Check:
    def check(value: Any) -> str | None:
        if value not in allowed:
            return f"is not one of {', '.join(allowed)}"
        return None

    return check


def _text(*, empty: bool = True, max_len: int = 4096) -> Check:
    def check(value: Any) -> str | None:
        if not isinstance(value, str):
            return "is not a string"
        if not empty and not value:
            return "is empty; give a value"
        if len(value) > max_len or any(ord(c) < 32 for c in value):
            return f"is not at most {max_len} printable characters"
        return None

    return check


def _flag(value: Any) -> str | None:
    return None if isinstance(value, bool) else "is not true or false"


def _node_ids(value: Any) -> str | None:
    if not isinstance(value, list | tuple) or not 4 <= len(value) <= 32:
        return "is not a list of 4 to 32 node ids"
    for node in value:
        if isinstance(node, bool) or not isinstance(node, int) or not 1 <= node <= 127:
            return f"has node id {node!r} outside [1, 127]"
    if len(set(value)) != len(value):
        return "repeats a node id"
    return None


def _mode(value: Any) -> str | None:
    if not isinstance(value, str) or len(value) > 4:
        return 'is not an octal string such as "0660"'
    try:
        mode = int(value, 8)
    except ValueError:
        return 'is not an octal string such as "0660"'
    return None if 0 <= mode <= 0o777 else "outside 0000..0777"


def _key(default: Any, description: str, check: Check) -> Any:
    """A configuration key: its default, one line of meaning, and its check."""
    meta = {"description": description, "check": check}
    return field(default=default, metadata=meta)


# -- the schema ------------------------------------------------------------------------------


@dataclass(frozen=True)
class SourceConfig:
    """[source]: where the nine channels come from."""

    kind: str = _key(
        "canopen", "canopen (CAN nodes) or serial (UART board)", _choice("canopen", "serial")
    )
    interface: str = _key(
        "socketcan",
        "python-can interface: socketcan, slcan, virtual, udp_multicast, pcan, ...",
        _text(empty=False, max_len=64),
    )
    channel: str = _key(
        "can0", "python-can channel (can0, /dev/ttyACM0@1000000, ...)", _text(empty=False)
    )
    bitrate: int = _key(
        0,
        "bit/s given to the interface; 0 leaves the interface's own",
        _number(0, 8_000_000, integer=True),
    )
    node_ids: tuple[int, ...] = _key(
        tuple(range(1, 10)), "CANopen node id of each sensor, in layout order", _node_ids
    )
    sync_rate_hz: float = _key(200.0, "SYNC (sample) rate, Hz", _number(1.0, 1000.0))
    sync_producer: bool = _key(
        True, "send SYNC (true) or follow another SYNC producer (false)", _flag
    )
    deadline_s: float = _key(
        0.0,
        "answers later than this after SYNC count as missing; 0: two periods",
        _number(0.0, 1.0),
    )
    heartbeat_ms: int = _key(
        100,
        "heartbeat period written to every node; 0: no supervision",
        _number(0, 10_000, integer=True),
    )
    sdo_timeout_s: float = _key(
        0.1,
        "how long to wait for each SDO answer (3 attempts); longer on a slow bus or node, s",
        _number(0.001, 10.0),
    )
    ready_nodes: int = _key(
        9, "nodes that must answer before the service says READY", _number(0, 32, integer=True)
    )
    ready_timeout_s: float = _key(
        30.0, "how long to wait for them at start, s", _number(0.0, 3600.0)
    )
    multicast_port: int = _key(
        43113,
        "udp_multicast only: UDP port (processes on one port meet; another port keeps apart)",
        _number(1024, 65535, integer=True),
    )
    multicast_hop_limit: int = _key(
        0,
        "udp_multicast only: IP hop limit; 0 keeps the traffic inside this host",
        _number(0, 255, integer=True),
    )
    serial_url: str = _key("/dev/ttyUSB0", "serial board: any pyserial URL", _text(empty=False))
    baudrate: int = _key(115200, "serial board: baud rate", _number(1200, 4_000_000, integer=True))


@dataclass(frozen=True)
class LayoutConfig:
    """[layout]: the sensors' axes."""

    preset: str = _key(
        "seed-9", "preset layout name (accelgw analyze lists them)", _text(empty=False, max_len=64)
    )
    file: str = _key(
        "", "a JSON layout file instead of the preset (accelgw analyze explains it)", _text()
    )


@dataclass(frozen=True)
class FdirConfig:
    """[fdir]: diagnosis and self-calibration. Reloaded on SIGHUP."""

    method: str = _key(
        "combined",
        "diagnosis method: combined, glt, sequential, relations",
        _text(empty=False, max_len=64),
    )
    noise_sigma: float = _key(
        2e-3, "noise standard deviation of one sensor, m/s^2", _number(1e-7, 1.0)
    )
    false_alarm_budget: float = _key(
        0.01, "false alarms per hour the tests may spend", _number(1e-6, 100.0)
    )
    admissible_error: float = _key(
        0.01, "admissible additive error of one sensor, m/s^2", _number(1e-6, 100.0)
    )
    admissible_scale_error: float = _key(
        1e-3, "relative scale-factor error at which a sensor has failed", _number(1e-6, 0.5)
    )
    healthy_scale_error: float = _key(
        3e-4, "largest scale-factor error of a healthy sensor", _number(0.0, 0.5)
    )
    pair_scale_limit: float = _key(
        1e-2,
        "5 sensors in service: an offset that 2 others' scale errors up to this explain"
        " is unisolated (0: off)",
        _number(0.0, 1.0),
    )
    confirm_samples: int = _key(
        5, "blamed samples that confirm a fault", _number(1, 100_000, integer=True)
    )
    clear_samples: int = _key(
        40, "clean samples that clear a suspicion", _number(1, 100_000, integer=True)
    )
    self_calibration: bool = _key(
        True, "recompute the scale factor of a sensor failed by a scale fault", _flag
    )


@dataclass(frozen=True)
class WritebackConfig:
    """[writeback]: when a new scale factor goes into a device. Reloaded on SIGHUP."""

    policy: str = _key(
        "auto",
        "auto (write accepted recalibrations), manual (operator only) or off",
        _choice("auto", "manual", "off"),
    )
    max_relative_change: float = _key(
        0.02, "plausibility: |K / factory K - 1| at most this, unless forced", _number(1e-6, 0.5)
    )
    min_interval_s: float = _key(
        60.0, "rate limit: seconds between automatic writes to one sensor", _number(0.0, 86_400.0)
    )
    attempts: int = _key(
        3,
        "tries of one idempotent write (download, read back, store)",
        _number(1, 10, integer=True),
    )
    trust_at_start: str = _key(
        "device",
        "device K unlike the journal's: adopt the device's (device) or re-write it (journal)",
        _choice("device", "journal"),
    )


@dataclass(frozen=True)
class StateConfig:
    """[state]: files that outlive the process."""

    journal: str = _key(
        "/var/lib/accelgw/journal.jsonl",
        "append-only journal of every scale-factor change and exclusion",
        _text(empty=False),
    )
    calibration_file: str = _key(
        "/var/lib/accelgw/calibration.json",
        "serial board: the scale factors' file (the board keeps none)",
        _text(empty=False),
    )


@dataclass(frozen=True)
class ControlConfig:
    """[control]: the operators' socket."""

    socket: str = _key(
        "/run/accelgw/control.sock", "Unix socket of the control protocol; empty: none", _text()
    )
    mode: str = _key("0660", "permissions of the socket file (octal)", _mode)
    group: str = _key("", "group owning the socket file; empty: the service's", _text(max_len=64))
    operator_group: str = _key(
        "",
        "members may write (recalibrate, scale set, exclude); root always may",
        _text(max_len=64),
    )


@dataclass(frozen=True)
class PublishConfig:
    """[publish]: the gateway's own frames."""

    enabled: bool = _key(
        True, "send SpecificForce, Health, Diagnosis and ScaleFactorEvent frames", _flag
    )
    interface: str = _key(
        "",
        "python-can interface of the bus the frames go to; empty: the CANopen source's own bus "
        "(a serial source has none: set interface and channel to publish its estimates)",
        _text(empty=True),
    )
    channel: str = _key(
        "", "channel of that bus (can0, ...); needed with interface", _text(empty=True)
    )


@dataclass(frozen=True)
class ServiceConfig:
    """[service]: the process. Reloaded on SIGHUP."""

    log_level: str = _key(
        "info", "debug, info, warning or error", _choice("debug", "info", "warning", "error")
    )
    status_interval_s: float = _key(
        5.0, "seconds between systemd STATUS= lines and status log lines", _number(0.5, 3600.0)
    )


#: TOML table name -> its dataclass, in the order the example file shows them.
SECTIONS: dict[str, type[Any]] = {
    "source": SourceConfig,
    "layout": LayoutConfig,
    "fdir": FdirConfig,
    "writeback": WritebackConfig,
    "state": StateConfig,
    "control": ControlConfig,
    "publish": PublishConfig,
    "service": ServiceConfig,
}

#: Tables whose keys a SIGHUP reload may change; a change elsewhere needs a restart.
RELOADABLE = ("fdir", "writeback", "service")


@dataclass(frozen=True)
class GatewayConfig:
    """The whole validated configuration (each table's defaults where a key is absent)."""

    source: SourceConfig = field(default_factory=SourceConfig)
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    fdir: FdirConfig = field(default_factory=FdirConfig)
    writeback: WritebackConfig = field(default_factory=WritebackConfig)
    state: StateConfig = field(default_factory=StateConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    publish: PublishConfig = field(default_factory=PublishConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    #: the file it came from ("" for defaults)
    path: str = ""

    def replace(self, **tables: Mapping[str, Any]) -> GatewayConfig:
        """A copy with some keys changed, validated like a file (``replace(source={...})``)."""
        document: dict[str, dict[str, Any]] = {
            name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS
        }
        for name, keys in tables.items():
            document.setdefault(name, {}).update(keys)
        return parse_config(document, self.path)

    def to_toml(self) -> str:
        """The configuration as a file that `load_config` reads back equal."""
        lines: list[str] = []
        for name in SECTIONS:
            table = getattr(self, name)
            lines.append(f"[{name}]")
            lines += [
                f"{f.name} = {_toml_value(getattr(table, f.name))}"
                for f in dataclasses.fields(table)
            ]
            lines.append("")
        return "\n".join(lines)

    def changed_outside_reloadable(self, other: GatewayConfig) -> list[str]:
        """Keys that differ from ``other`` in tables a reload cannot change."""
        out = []
        for name in SECTIONS:
            if name in RELOADABLE:
                continue
            mine, theirs = getattr(self, name), getattr(other, name)
            for f in dataclasses.fields(mine):
                if getattr(mine, f.name) != getattr(theirs, f.name):
                    out.append(f"{name}.{f.name}")
        return out


def parse_config(document: Mapping[str, Any], path: str = "") -> GatewayConfig:
    """Validate a parsed TOML document; raise ConfigError with every problem at once."""
    where = f"{path}: " if path else ""
    problems: list[str] = []
    tables: dict[str, Any] = {}
    for name in document:
        if name not in SECTIONS:
            problems.append(f"{where}[{_name(name)}]: unknown table; known: {', '.join(SECTIONS)}")
    for name, cls in SECTIONS.items():
        given = document.get(name, {})
        if not isinstance(given, Mapping):
            problems.append(f"{where}{name}: expected a table, got {_shown(given)}")
            given = {}
        known = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {}
        for key, value in given.items():
            f = known.get(key)
            if f is None:
                problems.append(
                    f"{where}{name}.{_name(key)}: unknown key; known: {', '.join(known)}"
                )
                continue
            problem = f.metadata["check"](value)
            if problem is not None:
                problems.append(f"{where}{name}.{key}: value {_shown(value)} {problem}")
                continue
            values[key] = _typed(f.default, value)
        tables[name] = cls(**values)
    if not problems:
        problems.extend(_cross_checks(tables, where))
    if problems:
        raise ConfigError(problems)
    return GatewayConfig(**tables, path=path)


def _cross_checks(tables: Mapping[str, Any], where: str) -> list[str]:
    """Rules that involve more than one key."""
    source: SourceConfig = tables["source"]
    out = []
    if source.ready_nodes > len(source.node_ids):
        out.append(
            f"{where}source.ready_nodes: value {source.ready_nodes} above the "
            f"{len(source.node_ids)} nodes of source.node_ids"
        )
    publish: PublishConfig = tables["publish"]
    if publish.interface and not publish.channel:
        out.append(
            f"{where}publish.channel: empty; needed with publish.interface {publish.interface!r}"
        )
    if source.kind == "canopen":
        # the CANopen source's own rules (open SYNC cycles, node ids): one rule, not a copy
        try:
            CanopenSourceConfig(
                node_ids=tuple(source.node_ids),
                sync_rate_hz=source.sync_rate_hz,
                deadline_s=source.deadline_s or None,
                heartbeat_ms=source.heartbeat_ms or None,
            )
        except DriverConfigError as error:
            out.append(f"{where}source.{error}")
    return out


def load_config(path: str | os.PathLike[str]) -> GatewayConfig:
    """Read, parse and validate a configuration file (ConfigError on any problem)."""
    p = Path(path)
    try:
        with p.open("rb") as handle:
            data = handle.read(MAX_CONFIG_BYTES + 1)
    except OSError as error:
        raise ConfigError([f"{p}: cannot read: {error.strerror or error}"]) from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError([f"{p}: larger than {MAX_CONFIG_BYTES} bytes"])
    try:
        document = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as error:
        raise ConfigError([f"{p}: not UTF-8 text (byte {error.start})"]) from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError([f"{p}: not valid TOML: {error}"]) from None
    return parse_config(document, str(p))


def example_config() -> str:
    """A complete configuration file with every key at its default and its meaning."""
    lines = [
        "# accelgw configuration (accelgw run --config FILE). Every key is optional: the value",
        "# shown is its default. Check a file with: accelgw config check FILE",
    ]
    for name, cls in SECTIONS.items():
        lines += ["", f"# {(cls.__doc__ or '').split(':', 1)[1].strip()}", f"[{name}]"]
        instance = cls()
        for f in dataclasses.fields(cls):
            lines.append(f"# {f.metadata['description']}")
            lines.append(f"{f.name} = {_toml_value(getattr(instance, f.name))}")
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def _typed(default: Any, value: Any) -> Any:
    """A checked TOML value in the type of the key's default (int -> float, list -> tuple)."""
    if isinstance(default, float):
        return float(value)
    if isinstance(default, tuple):
        return tuple(value)
    return value


def _name(key: Any) -> str:
    """A key as messages show it: bare when it is a plain name, else quoted."""
    text = str(key)
    return text if text.replace("_", "").replace("-", "").isalnum() else _shown(key)


def _shown(value: Any) -> str:
    """A value as a message shows it: repr, control characters escaped, at most 60 chars."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
