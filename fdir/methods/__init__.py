"""Diagnosis methods, chosen by name: the registry.

``METHODS`` maps a name to a `fdir.methods.base.DiagnosisMethod` subclass; a module registers
its class with the `register_method` decorator and is listed in `METHOD_MODULES` under the name
it registers. `method_class` imports only the module of the name asked for, on first use (so
importing ``fdir`` stays cheap and free of cycles, and a Pipeline loads only its own method and
what that needs: the peer baselines bring scipy.signal); `load_methods` imports them all.

Built-in names:

- ``relations``: the document's logical diagnosis table over minimal relations (eq. 4).
- ``glt``: per-sample parity chi-square detection, generalised likelihood test isolation of up
  to two faults.
- ``sequential``: windowed scale-factor GLR plus a CUSUM for slow drift.
- ``combined`` (the default): ``glt`` for gross faults, ``sequential`` for drifts.
- ``px4``, ``ardupilot``: peer baselines re-implemented from the published redundancy logic
  of those flight stacks (fdir.methods.px4, fdir.methods.ardupilot), for the evaluation.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from fdir.errors import ConfigurationError
from fdir.methods.base import DiagnosisMethod

#: name -> method class (filled by `register_method`)
METHODS: dict[str, type[DiagnosisMethod]] = {}

#: Method name -> the module that registers it, imported by `method_class` on first use of
#: the name. Add yours here.
METHOD_MODULES: dict[str, str] = {
    "relations": "fdir.methods.relations",
    "glt": "fdir.methods.glt",
    "sequential": "fdir.methods.sequential",
    "combined": "fdir.methods.combined",
    "px4": "fdir.methods.px4",
    "ardupilot": "fdir.methods.ardupilot",
}

#: Modules that define methods; imported by `load_methods` (every module of `METHOD_MODULES`).
MODULES: tuple[str, ...] = tuple(dict.fromkeys(METHOD_MODULES.values()))

#: The method a Pipeline uses when none is named.
DEFAULT_METHOD = "combined"

_loaded = False


def register_method(name: str) -> Callable[[type[DiagnosisMethod]], type[DiagnosisMethod]]:
    """Class decorator: register a DiagnosisMethod subclass under ``name``."""
    if not name or not name.replace("-", "").replace("_", "").isalnum():
        raise ConfigurationError(f"method name {name!r}: use letters, digits, '-' and '_'")

    def decorate(cls: type[DiagnosisMethod]) -> type[DiagnosisMethod]:
        if not (isinstance(cls, type) and issubclass(cls, DiagnosisMethod)):
            raise ConfigurationError(f"method {name!r}: {cls!r} is not a DiagnosisMethod")
        existing = METHODS.get(name)
        if existing is not None and existing is not cls:
            raise ConfigurationError(
                f"method {name!r}: already registered by {existing.__module__}.{existing.__name__}"
            )
        cls.name = name
        METHODS[name] = cls
        return cls

    return decorate


def load_methods() -> dict[str, type[DiagnosisMethod]]:
    """Import every module of `MODULES` (once) and return the registry."""
    global _loaded
    if not _loaded:
        for module in MODULES:
            importlib.import_module(module)
        _loaded = True
    return METHODS


def method_class(name: str) -> type[DiagnosisMethod]:
    """The class registered as ``name``; ConfigurationError naming the choices otherwise.

    Only the module `METHOD_MODULES` gives for ``name`` is imported; every module is imported
    (to list the choices) only when the name is not known there.
    """
    cls = METHODS.get(name)
    if cls is None and name in METHOD_MODULES:
        importlib.import_module(METHOD_MODULES[name])
        cls = METHODS.get(name)
    if cls is not None:
        return cls
    methods = load_methods()
    try:
        return methods[name]
    except KeyError:
        raise ConfigurationError(
            f"method: {name!r} is not a diagnosis method; "
            f"choose one of {', '.join(sorted(methods)) or '(none registered)'}"
        ) from None


__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "METHOD_MODULES",
    "MODULES",
    "DiagnosisMethod",
    "load_methods",
    "method_class",
    "register_method",
]
