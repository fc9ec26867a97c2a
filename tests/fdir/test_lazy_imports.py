"""Start-up cost: scipy loads only when a function needs it, a Pipeline loads only its method,
and `accelgw analyze` loads no scipy at all.

Each check runs in a fresh interpreter, since this test process has imported everything.
"""

from __future__ import annotations

import json

import pytest

from tests.helpers import run_probe

#: Every fdir module that used to import scipy at its top, those that import them, and the
#: evaluation layer (which imports them all).
_MODULES = (
    "fdir",
    "fdir.analysis",
    "fdir.chi2",
    "evaluation.campaign",
    "fdir.pipeline",
    "fdir.selfcal",
    "fdir.synthesis",
    "fdir.theory",
    "fdir.thresholds",
    "fdir.methods.ardupilot",
    "fdir.methods.combined",
    "fdir.methods.glt",
    "fdir.methods.px4",
    "fdir.methods.relations",
    "fdir.methods.sequential",
)


def _loaded_after(code: str) -> dict[str, list[str]]:
    """Run ``code`` in a new interpreter; the scipy and fdir.methods modules then loaded."""
    probe = (
        code
        + "\nimport json, sys\n"
        + "print(json.dumps({\n"
        + "    'scipy': sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.')),\n"
        + "    'methods': sorted(m for m in sys.modules if m.startswith('fdir.methods.')),\n"
        + "}))\n"
    )
    loaded: dict[str, list[str]] = json.loads(run_probe(probe).splitlines()[-1])
    return loaded


def test_importing_fdir_modules_loads_no_scipy() -> None:
    loaded = _loaded_after("\n".join(f"import {m}" for m in _MODULES))
    assert loaded["scipy"] == []


@pytest.mark.parametrize("options", [(), ("--json",), ("--relations",)])
def test_accelgw_analyze_loads_no_scipy(options: tuple[str, ...]) -> None:
    # every preset (one to six spare sensors), as the command runs them
    loaded = _loaded_after(
        "import contextlib, io\n"
        "from gateway.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    assert main(['analyze', *{list(options)!r}]) == 0\n"
    )
    assert loaded["scipy"] == []


@pytest.mark.slow
@pytest.mark.parametrize(
    ("method", "modules"),
    [
        ("glt", {"glt"}),
        ("combined", {"combined", "glt", "sequential"}),
        ("px4", {"px4"}),
    ],
)
def test_a_pipeline_imports_only_its_own_method(method: str, modules: set[str]) -> None:
    loaded = _loaded_after(
        "from fdir import Pipeline, SensorArray\n"
        f"Pipeline(SensorArray.preset('seed-9'), method={method!r})\n"
    )
    assert set(loaded["methods"]) == {"fdir.methods.base"} | {f"fdir.methods.{m}" for m in modules}
    # the peer baselines' filter is the only user of scipy.signal
    assert ("scipy.signal" in loaded["scipy"]) == (method == "px4")


def test_an_unknown_method_still_names_every_choice() -> None:
    from fdir.errors import ConfigurationError
    from fdir.methods import METHOD_MODULES, method_class

    with pytest.raises(ConfigurationError, match="not a diagnosis method") as info:
        method_class("no-such-method")
    for name in METHOD_MODULES:
        assert name in str(info.value)
