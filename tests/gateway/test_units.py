"""The systemd units and ``accelgw install-units``: directives, ExecStart, systemd-analyze."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from gateway import cli
from gateway.cli import UsageError
from gateway.commands.units import UNIT_DIR, UNIT_NAMES, install_units, render_unit

SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
needs_systemd_analyze = pytest.mark.skipif(
    SYSTEMD_ANALYZE is None, reason="systemd-analyze not installed (apt-get install systemd)"
)


@pytest.fixture
def program(tmp_path: Path) -> Path:
    """A stand-in for the installed accelgw script (ExecStart must name an executable)."""
    path = tmp_path / "bin" / "accelgw"
    path.parent.mkdir()
    path.write_text("#!/bin/sh\nexit 0\n")
    path.chmod(0o755)
    return path


def directives(text: str) -> dict[str, list[str]]:
    """``Key`` -> its values, in order, over every section (comments skipped)."""
    found: dict[str, list[str]] = {}
    for line in text.splitlines():
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, _, value = line.partition("=")
        found.setdefault(key, []).append(value)
    return found


COMMON = {
    "Type": ["notify"],
    "NotifyAccess": ["main"],
    "ExecReload": ["/bin/kill -HUP $MAINPID"],
    "Restart": ["on-failure"],
    "ProtectSystem": ["strict"],
    "ProtectHome": ["yes"],
    "PrivateTmp": ["yes"],
    "NoNewPrivileges": ["yes"],
    "CapabilityBoundingSet": [""],
    "AmbientCapabilities": [""],
    "RestrictAddressFamilies": ["AF_UNIX AF_CAN AF_NETLINK"],
    "SupplementaryGroups": ["accelgw"],
    "WantedBy": ["multi-user.target"],
}


@pytest.mark.parametrize(
    ("name", "config", "state", "runtime"),
    [
        ("accelgw.service", "/etc/accelgw/accelgw.toml", "accelgw", "accelgw"),
        ("accelgw@.service", "/etc/accelgw/%i.toml", "accelgw/%i", "accelgw/%i"),
    ],
)
def test_units_carry_the_directives(
    program: Path, name: str, config: str, state: str, runtime: str
) -> None:
    found = directives(render_unit(name, program))
    for key, value in COMMON.items():
        assert found.get(key) == value, key
    assert found["ExecStart"] == [f"{program} run --config {config}"]
    assert found["StateDirectory"] == [state] and found["RuntimeDirectory"] == [runtime]
    assert len(found["WatchdogSec"]) == 1 and found["WatchdogSec"][0].endswith("s")
    assert "@ACCELGW@" not in render_unit(name, program)


def test_install_writes_both_units_under_the_prefix(
    tmp_path: Path, program: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    prefix = tmp_path / "root"
    argv = ["install-units", "--prefix", str(prefix), "--program", str(program)]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    for name in UNIT_NAMES:
        path = prefix / UNIT_DIR / name
        assert path.read_text() == render_unit(name, program)
        assert path.stat().st_mode & 0o777 == 0o644
        assert f"wrote {path} (new; ExecStart {program})" in out
    assert "systemctl daemon-reload" in out
    assert "systemctl enable --now accelgw.service" in out
    assert "systemctl enable --now accelgw@can0.service" in out
    assert f"staged under {prefix}" in out
    # a second run finds them in place
    assert cli.main(argv) == 0
    assert out.count("(new;") == 2 and capsys.readouterr().out.count("(unchanged;") == 2


def test_dry_run_prints_the_units_and_writes_nothing(
    tmp_path: Path, program: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    prefix = tmp_path / "root"
    argv = ["install-units", "--dry-run", "--prefix", str(prefix), "--program", str(program)]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert not prefix.exists()
    assert f"would write {prefix / UNIT_DIR / 'accelgw.service'} (new):" in out
    assert f"    ExecStart={program} run --config /etc/accelgw/%i.toml" in out


def test_a_changed_unit_is_replaced(tmp_path: Path, program: Path) -> None:
    target = tmp_path / UNIT_DIR / "accelgw.service"
    target.parent.mkdir(parents=True)
    target.write_text("[Service]\nExecStart=/old/accelgw run\n")
    lines = install_units(tmp_path, program)
    assert any(line.startswith(f"wrote {target} (replaced;") for line in lines)
    assert target.read_text() == render_unit("accelgw.service", program)


def test_default_program_is_the_script_beside_this_python(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gateway.commands.units import installed_program

    try:
        program = installed_program()
    except UsageError as error:  # a checkout run without the package installed
        pytest.skip(str(error))
    assert cli.main(["install-units", "--prefix", str(tmp_path)]) == 0
    unit = (tmp_path / UNIT_DIR / "accelgw.service").read_text()
    assert f"ExecStart={program} run --config" in unit
    assert program.is_absolute() and os.access(program, os.X_OK)
    capsys.readouterr()


@pytest.mark.parametrize(
    ("program", "words"),
    [
        ("bin/accelgw", ["'bin/accelgw'", "absolute path"]),
        ("/no/such/accelgw", ["'/no/such/accelgw'", "not an executable file"]),
    ],
)
def test_bad_program_is_one_line_exit_2(
    tmp_path: Path, program: str, words: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["install-units", "--prefix", str(tmp_path), "--program", program]
    assert cli.main(argv) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("accelgw install-units: error: program: ") and err.count("\n") == 1
    for word in words:
        assert word in err
    assert not (tmp_path / UNIT_DIR).exists()


def test_program_path_that_execstart_would_split_is_refused(tmp_path: Path) -> None:
    spaced = tmp_path / "my venv" / "accelgw"
    spaced.parent.mkdir()
    spaced.write_text("#!/bin/sh\n")
    spaced.chmod(0o755)
    with pytest.raises(UsageError, match="contains a space"):
        render_unit("accelgw.service", spaced)


def test_percent_in_the_program_path_is_escaped(tmp_path: Path) -> None:
    odd = tmp_path / "100%" / "accelgw"
    odd.parent.mkdir()
    odd.write_text("#!/bin/sh\n")
    odd.chmod(0o755)
    assert f"ExecStart={tmp_path}/100%%/accelgw run" in render_unit("accelgw.service", odd)


def test_unwritable_prefix_is_refused_with_exit_1(
    tmp_path: Path, program: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "etc"
    blocker.write_text("a file where a directory must go\n")
    argv = ["install-units", "--prefix", str(tmp_path), "--program", str(program)]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("accelgw install-units: refused: ") and err.count("\n") == 1


# ------------------------------------------------------------------- systemd's own checks
def _analyze(*args: str) -> subprocess.CompletedProcess[str]:
    assert SYSTEMD_ANALYZE is not None
    return subprocess.run(
        [SYSTEMD_ANALYZE, *args], capture_output=True, text=True, timeout=120, check=False
    )


@needs_systemd_analyze
def test_systemd_analyze_verify_accepts_the_installed_units(tmp_path: Path, program: Path) -> None:
    install_units(tmp_path, program)
    directory = tmp_path / UNIT_DIR
    # a template is verified through an instance of it
    (directory / "accelgw@can0.service").symlink_to("accelgw@.service")
    for name in ("accelgw.service", "accelgw@.service", "accelgw@can0.service"):
        result = _analyze("verify", "--man=no", str(directory / name))
        # verify exits 0 on a misspelt directive too: any word from it is a finding
        assert result.returncode == 0 and not result.stderr.strip(), (name, result.stderr)


@needs_systemd_analyze
def test_systemd_analyze_verify_catches_a_broken_unit(tmp_path: Path, program: Path) -> None:
    # the check above would see this: a misspelt value and an unknown key
    install_units(tmp_path, program)
    unit = tmp_path / UNIT_DIR / "accelgw.service"
    unit.write_text(unit.read_text().replace("Type=notify", "Type=notifyy\nWatchDogSec=5"))
    result = _analyze("verify", "--man=no", str(unit))
    assert "notifyy" in result.stderr and "WatchDogSec" in result.stderr


@needs_systemd_analyze
def test_systemd_analyze_security_rates_the_unit_ok(tmp_path: Path, program: Path) -> None:
    install_units(tmp_path, program)
    unit = tmp_path / UNIT_DIR / "accelgw.service"
    result = _analyze("security", "--offline=yes", "--threshold=20", "--no-pager", str(unit))
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr
    assert "Overall exposure level for accelgw.service: 1." in result.stdout


#: The drop-ins docs/deployment.md documents (a serial board; the udp_multicast interface).
DOCUMENTED_DROP_INS = {
    "accelgw.service.d/serial.conf": "[Service]\nDeviceAllow=/dev/ttyUSB0 rw\n"
    "SupplementaryGroups=dialout\n",
    "accelgw.service.d/udp-multicast.conf": "[Service]\nRestrictAddressFamilies=AF_INET AF_INET6\n"
    "IPAddressDeny=\n",
    "accelgw@.service.d/can-device.conf": "[Unit]\nBindsTo=sys-subsystem-net-devices-%i.device\n"
    "After=sys-subsystem-net-devices-%i.device\n",
}


def test_the_documented_drop_ins_are_the_ones_in_the_docs() -> None:
    docs = (Path(__file__).resolve().parents[2] / "docs" / "deployment.md").read_text()
    for name, text in DOCUMENTED_DROP_INS.items():
        assert f"# /etc/systemd/system/{name}\n{text}" in docs, name


@needs_systemd_analyze
def test_systemd_analyze_verify_accepts_the_documented_drop_ins(
    tmp_path: Path, program: Path
) -> None:
    install_units(tmp_path, program)
    directory = tmp_path / UNIT_DIR
    (directory / "accelgw@can0.service").symlink_to("accelgw@.service")
    for name, text in DOCUMENTED_DROP_INS.items():
        (directory / name).parent.mkdir(exist_ok=True)
        (directory / name).write_text(text)
    # drop-ins are read from the unit search path: put the staged directory first on it
    env = dict(os.environ, SYSTEMD_UNIT_PATH=f"{directory}:")
    for unit in ("accelgw.service", "accelgw@can0.service"):
        assert SYSTEMD_ANALYZE is not None
        result = subprocess.run(
            [SYSTEMD_ANALYZE, "verify", "--man=no", unit],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
            env=env,
        )
        assert result.returncode == 0 and not result.stderr.strip(), (unit, result.stderr)
