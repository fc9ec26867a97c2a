"""One logging setup for every command: ``--log-level``, a format with time, level and logger
name on stderr, third-party records capped, ``--version`` from the package metadata."""

from __future__ import annotations

import logging
import re
from importlib import metadata

import pytest

from gateway import cli
from gateway.logsetup import LEVEL_NAMES, LoggingSetup, held_on_terminal, level_number
from tests.helpers import Terminal

LINE = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d{3} (?P<level>[A-Z]+) +(?P<name>\S+): ")


def records(err: str) -> list[tuple[str, str, str]]:
    """(level, logger, message) of every formatted line on stderr."""
    out = []
    for line in err.splitlines():
        match = LINE.match(line)
        assert match, f"not in the log format: {line!r}"
        out.append((match["level"], match["name"], line[match.end() :]))
    return out


def test_version_comes_from_the_package_metadata(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"accelgw {metadata.version('accelgw')}"


def test_format_and_threshold(capsys: pytest.CaptureFixture[str]) -> None:
    log = logging.getLogger("gateway.test_logsetup")
    with LoggingSetup("info"):
        log.debug("not shown")
        log.info("shown with %d args", 2)
    log.warning("after restore: not through the command's handler")
    assert records(capsys.readouterr().err) == [
        ("INFO", "gateway.test_logsetup", "shown with 2 args")
    ]


def test_library_noise_is_capped(capsys: pytest.CaptureFixture[str]) -> None:
    sdo = logging.getLogger("canopen.sdo.client")
    bus = logging.getLogger("can.interfaces.virtual")
    with LoggingSetup("warning"):
        sdo.error("Transfer aborted by client with code 0x%08X", 0x05040000)
        logging.getLogger("canopen.network").error("No actual Network object was assigned")
        bus.warning("python-can chatter")
        logging.getLogger("drivers.sdo_store").warning("node 3: write failed")
    assert [r[1] for r in records(capsys.readouterr().err)] == ["drivers.sdo_store"]
    with LoggingSetup("info"):
        sdo.error("still below info")
        bus.warning("shown at info")
    assert records(capsys.readouterr().err) == [("INFO", "can.interfaces.virtual", "shown at info")]
    with LoggingSetup("debug"):
        sdo.error("Transfer aborted by client with code 0x%08X", 0x05040000)
    assert records(capsys.readouterr().err) == [
        ("DEBUG", "canopen.sdo.client", "Transfer aborted by client with code 0x05040000")
    ]


def test_capping_leaves_other_handlers_the_original(caplog: pytest.LogCaptureFixture) -> None:
    with LoggingSetup("debug"):
        logging.getLogger("canopen.sdo.client").error("abort")
    assert [r.levelname for r in caplog.records if r.name == "canopen.sdo.client"] == ["ERROR"]


def test_restore_puts_the_root_logger_back() -> None:
    root = logging.getLogger()
    level, handlers = root.level, list(root.handlers)
    with LoggingSetup("debug"):
        assert root.level == logging.DEBUG and len(root.handlers) == len(handlers) + 1
    assert root.level == level and root.handlers == handlers


def test_log_level_is_a_global_option(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--log-level", "DEBUG", "analyze", "seed-4"]) == 0
    found = records(capsys.readouterr().err)
    assert ("DEBUG", "fdir.analysis", "analyze: seed-4 n=4") in found
    assert cli.main(["analyze", "seed-4"]) == 0  # the default shows warnings only
    assert capsys.readouterr().err == ""


def test_bad_log_level_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--log-level", "loud", "analyze"])
    assert exit_info.value.code == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--log-level" in err and "'loud'" in err
    with pytest.raises(ValueError, match="--log-level: 'loud' is not one of debug, info"):
        level_number("loud")
    assert [level_number(n) for n in LEVEL_NAMES] == [10, 20, 30, 40, 50]


@pytest.mark.parametrize(
    ("argv", "chosen"),
    [
        (["--log-level", "debug", "demo"], "demo"),
        (["--log-level=info", "analyze", "seed-9"], "analyze"),
        (["--log-level", "analyze"], None),  # "analyze" is the option's value here
    ],
)
def test_global_option_values_are_not_the_subcommand(argv: list[str], chosen: str | None) -> None:
    assert cli._chosen_command(argv) == chosen


def test_a_full_screen_view_keeps_log_lines_until_it_ends(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    terminal = Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    log = logging.getLogger("gateway.test_logsetup")
    with LoggingSetup("info"):
        with held_on_terminal(limit=2):
            log.info("first")
            log.warning("second")
            log.error("third")
            assert terminal.text == ""  # nothing drawn over the screen
        log.info("after the view")
    lines = terminal.text.splitlines()
    assert [line.split(": ", 1)[1] for line in lines] == ["second", "third", "after the view"]


def test_with_stderr_redirected_log_lines_are_written_at_once(
    capsys: pytest.CaptureFixture[str],
) -> None:
    log = logging.getLogger("gateway.test_logsetup")
    with LoggingSetup("info"), held_on_terminal():
        log.info("at once")
        assert "at once" in capsys.readouterr().err
