"""The CLI runs numpy's BLAS on one thread unless the user chose a count; --help and the
operator commands load no numpy."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from unittest import mock

import pytest

from gateway import cli
from tests.helpers import run_probe

#: Imports the CLI module the way the ``accelgw`` entry point does, then reports whether numpy
#: was already loaded, the variables, and the thread count OpenBLAS really uses (-1 when numpy
#: runs on another BLAS, whose count is not read here).
_PROBE = """
import ctypes, json, os, sys
import gateway.cli
loaded_before = "numpy" in sys.modules
import numpy
threads = -1
for line in open("/proc/self/maps"):
    if "openblas" in line.lower():
        lib = ctypes.CDLL(line.split()[-1])
        for name in ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_",
                     "openblas_get_num_threads"):
            if hasattr(lib, name):
                threads = int(getattr(lib, name)())
                break
        break
names = gateway.cli.BLAS_THREAD_VARIABLES
print(json.dumps({"numpy_before": loaded_before, "threads": threads,
                  "env": {n: os.environ.get(n) for n in names}}))
"""


def _probe(**chosen: str) -> dict[str, object]:
    env = {k: v for k, v in os.environ.items() if k not in cli.BLAS_THREAD_VARIABLES}
    env.update(chosen)
    result: dict[str, object] = json.loads(run_probe(_PROBE, env=env))
    return result


def test_limit_sets_every_variable_when_none_is_set() -> None:
    environ = {"PATH": "/bin"}
    assert cli.limit_blas_threads(environ) is True
    assert {n: environ[n] for n in cli.BLAS_THREAD_VARIABLES} == dict.fromkeys(
        cli.BLAS_THREAD_VARIABLES, "1"
    )


def test_limit_keeps_the_users_choice() -> None:
    environ = {"OMP_NUM_THREADS": "4"}
    assert cli.limit_blas_threads(environ) is False
    assert environ == {"OMP_NUM_THREADS": "4"}


def test_importing_the_cli_limits_blas_before_numpy_loads() -> None:
    report = _probe()
    assert report["numpy_before"] is False
    assert report["env"] == dict.fromkeys(cli.BLAS_THREAD_VARIABLES, "1")
    assert report["threads"] in (1, -1)


def test_a_thread_count_set_by_the_user_is_left_alone() -> None:
    report = _probe(OPENBLAS_NUM_THREADS="2")
    env = report["env"]
    assert isinstance(env, dict)
    assert env["OPENBLAS_NUM_THREADS"] == "2" and env["OMP_NUM_THREADS"] is None
    assert report["threads"] in (2, -1)


def test_help_loads_no_numpy() -> None:
    probe = (
        "import contextlib, io, sys\n"
        "from gateway import cli\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
        "    cli.main(['--help'])\n"
        "print('numpy' in sys.modules)\n"
    )
    assert run_probe(probe).strip() == "False"


def test_operator_commands_load_neither_numpy_nor_scipy(tmp_path: Path) -> None:
    """`accelgw status` and `scale get` (here without a daemon) start without numpy or scipy:
    under software emulation (the vcan tier's VM) numpy alone costs such a command seconds."""
    probe = (
        "import contextlib, io, sys\n"
        "from gateway import cli\n"
        "codes = []\n"
        f"for args in (['status', '--socket', {str(tmp_path / 'none.sock')!r}],\n"
        f"             ['scale', 'get', 'S1', '--socket', {str(tmp_path / 'none.sock')!r}]):\n"
        "    with contextlib.redirect_stderr(io.StringIO()):\n"
        "        codes.append(cli.main(args))\n"
        "print(codes, sorted(m for m in ('numpy', 'scipy') if m in sys.modules))\n"
    )
    assert run_probe(probe).strip() == "[3, 3] []"


def test_an_fdir_refusal_is_still_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    """Without importing fdir for it, main() still tells fdir's refusal of bad input apart."""
    from fdir.errors import ConfigurationError

    def refuse(args: object) -> int:
        raise ConfigurationError("window: 0 is below its limit 1")

    namespace = argparse.Namespace(func=refuse, command="analyze", log_level=None)
    with mock.patch.object(argparse.ArgumentParser, "parse_args", return_value=namespace):
        assert cli.main(["analyze"]) == cli.EXIT_USAGE
    assert capsys.readouterr().err.strip() == (
        "accelgw analyze: error: window: 0 is below its limit 1"
    )
