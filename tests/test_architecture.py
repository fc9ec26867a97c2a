"""The import graph of the project's packages: no cycle, and dependencies only the allowed way.

The graph is read from the source with ``ast`` (nothing is imported), and every import
statement counts: at module level, under ``if TYPE_CHECKING:`` and inside functions alike, since
an import hidden in a function or a type-checking block still ties the two modules together.
Inside functions only a short, named list of heavy modules may be imported (to keep start-up
fast); an import of the project's own modules there would hide a cycle or a layering problem.
The packages and the arrows between them are described in docs/architecture.md.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The project's packages, each a directory at the repository's root.
PACKAGES: tuple[str, ...] = ("fdir", "drivers", "dbc", "gateway", "evaluation")

#: Package -> the project packages it may import (besides itself).
ALLOWED: Mapping[str, frozenset[str]] = {
    "fdir": frozenset(),
    "drivers": frozenset(),
    "dbc": frozenset(),
    "evaluation": frozenset({"fdir"}),
    "gateway": frozenset({"fdir", "drivers", "dbc", "evaluation"}),
}

#: Top-level modules a function may import, and why each is deferred.
DEFERRED_IMPORTS: Mapping[str, str] = {
    "matplotlib": "optional dependency (the plots extra), needed only for --plots",
    "scipy": "costs about 0.3 s to load; only some computations need it (test_lazy_imports)",
}

#: Modules of the command line that defer imports on purpose (the module itself or, ending in
#: a dot, every module under it), and why: ``accelgw`` loads only what the chosen subcommand
#: needs, and numpy only after the BLAS thread count is set (tests/gateway/test_cli_blas.py).
#: A deferred import there still counts for the cycle and direction rules.
DEFERRING_MODULES: Mapping[str, str] = {
    "gateway.cli": "importlib.metadata only for --version (about 0.1 s to load and read)",
    "gateway.commands.": "a subcommand's dependencies load when it runs, not when --help lists it",
    "gateway.bench.": "`accelgw bench` imports every target to list its options; each loads "
    "its own dependencies when it runs",
}


@dataclass(frozen=True)
class Import:
    """One import statement's edge: ``importer`` names ``target`` at ``line``."""

    importer: str
    target: str
    line: int
    in_function: bool


def module_name(path: Path) -> str:
    """The dotted module name of a source file under ROOT (a package's __init__ is the package)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    """Every module of the project's packages: dotted name -> source file."""
    modules: dict[str, Path] = {}
    for package in PACKAGES:
        directory = ROOT / package
        if directory.is_dir():
            for path in sorted(directory.rglob("*.py")):
                modules[module_name(path)] = path
    return modules


def _absolute(module: str | None, level: int, importer: str, is_package: bool) -> str:
    """The absolute module an ``from ... import`` statement starts from."""
    if level == 0:
        return module or ""
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join([*base, module] if module else base)


def _statements(tree: ast.AST) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import statement of ``tree`` and whether a function body holds it."""

    Statement = tuple[ast.Import | ast.ImportFrom, bool]

    def walk(node: ast.AST, in_function: bool) -> Iterator[Statement]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import | ast.ImportFrom):
                yield child, in_function
            else:
                inside = in_function or isinstance(
                    child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda
                )
                yield from walk(child, inside)

    yield from walk(tree, False)


def imports_of(name: str, path: Path, known: Mapping[str, Path]) -> list[Import]:
    """The imports of one module: project modules by their module, others by their top name."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    edges: list[Import] = []
    for statement, in_function in _statements(tree):
        targets: list[str] = []
        if isinstance(statement, ast.Import):
            targets = [alias.name for alias in statement.names]
        else:
            base = _absolute(statement.module, statement.level, name, is_package)
            for alias in statement.names:
                # ``from fdir import parity`` imports the module fdir.parity
                submodule = f"{base}.{alias.name}"
                targets.append(submodule if submodule in known else base)
        for target in targets:
            if target != name:
                edges.append(Import(name, target, statement.lineno, in_function))
    return edges


def all_imports() -> list[Import]:
    known = project_modules()
    return [edge for name, path in known.items() for edge in imports_of(name, path, known)]


def _project_target(target: str, known: Mapping[str, Path]) -> str | None:
    """The project module ``target`` names (``import fdir.x.y`` of a missing y: fdir.x)."""
    while target:
        if target in known:
            return target
        target = target.rpartition(".")[0]
    return None


def cycles(edges: list[Import], known: Mapping[str, Path]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    graph: dict[str, set[str]] = {name: set() for name in known}
    for edge in edges:
        target = _project_target(edge.target, known)
        if target is not None and target != edge.importer:
            graph[edge.importer].add(target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in sorted(graph[node]):
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component: list[str] = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(found)


def _describe(edge: Import) -> str:
    path = project_modules()[edge.importer].relative_to(ROOT)
    return f"{path}:{edge.line} imports {edge.target}"


# -- the rules --------------------------------------------------------------------------------


def test_every_package_is_found() -> None:
    names = project_modules()
    for package in PACKAGES:
        assert package in names, f"{package}/__init__.py is missing"


def test_no_import_cycle() -> None:
    known = project_modules()
    found = cycles(all_imports(), known)
    assert found == [], "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def forbidden_directions(edges: list[Import]) -> list[Import]:
    """The imports of another project package that ALLOWED does not grant."""
    wrong = []
    for edge in edges:
        own = edge.importer.split(".")[0]
        other = edge.target.split(".")[0]
        if other in PACKAGES and other != own and other not in ALLOWED[own]:
            wrong.append(edge)
    return wrong


def test_packages_import_only_the_allowed_packages() -> None:
    wrong = [
        f"{_describe(edge)} ({edge.importer.split('.')[0]} may import "
        f"{sorted(ALLOWED[edge.importer.split('.')[0]]) or 'no other package'})"
        for edge in forbidden_directions(all_imports())
    ]
    assert wrong == [], "forbidden directions:\n" + "\n".join(wrong)


def _may_defer(module: str) -> bool:
    return any(
        module.startswith(name) if name.endswith(".") else module == name
        for name in DEFERRING_MODULES
    )


def test_functions_import_only_the_deferred_modules() -> None:
    wrong = sorted(
        {
            _describe(edge)
            for edge in all_imports()
            if edge.in_function
            and edge.target.split(".")[0] not in DEFERRED_IMPORTS
            and not _may_defer(edge.importer)
        }
    )
    assert wrong == [], (
        f"imports inside functions (allowed only for {sorted(DEFERRED_IMPORTS)}):\n"
        + "\n".join(wrong)
    )


def test_the_deferring_modules_exist() -> None:
    names = project_modules()
    for name in DEFERRING_MODULES:
        assert any(_may_defer(module) for module in names if module.startswith(name)), name


# -- the walk itself, on small made-up packages ---------------------------------------------


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from fdir import parity", ["fdir.parity"]),
        ("from fdir import SensorArray", ["fdir"]),
        ("import fdir.parity as p", ["fdir.parity"]),
        ("from . import parity", ["fdir.parity"]),
        ("from .methods.base import Block", ["fdir.methods.base"]),
        ("if TYPE_CHECKING:\n    from fdir.pipeline import Pipeline", ["fdir.pipeline"]),
        ("def f():\n    from fdir.parity import projector", ["fdir.parity"]),
    ],
)
def test_the_walk_resolves_imports(tmp_path: Path, source: str, expected: list[str]) -> None:
    path = tmp_path / "analysis.py"
    path.write_text(source + "\n", encoding="utf-8")
    known = {name: path for name in ("fdir", "fdir.parity", "fdir.methods.base", "fdir.pipeline")}
    assert [edge.target for edge in imports_of("fdir.analysis", path, known)] == expected


def test_the_walk_finds_a_cycle_closed_inside_a_function() -> None:
    known = {name: ROOT for name in ("a", "a.x", "a.y", "a.z")}
    edges = [
        Import("a.x", "a.y", 1, in_function=False),
        Import("a.y", "a.x", 9, in_function=True),
        Import("a.z", "a.x", 1, in_function=False),
    ]
    assert cycles(edges, known) == [["a.x", "a.y"]]


def test_the_direction_rule_on_made_up_imports() -> None:
    edges = [
        Import("fdir.pipeline", "gateway.cli", 1, in_function=True),
        Import("drivers.sample", "fdir.health", 1, in_function=False),
        Import("dbc.codec", "evaluation.trials", 1, in_function=False),
        Import("evaluation.runner", "drivers.sample", 1, in_function=False),
        Import("evaluation.runner", "fdir.pipeline", 1, in_function=False),
        Import("gateway.service", "evaluation.campaign", 1, in_function=False),
        Import("fdir.pipeline", "numpy", 1, in_function=False),
    ]
    assert forbidden_directions(edges) == edges[:4]


def test_the_architecture_page_names_every_module() -> None:
    # docs/architecture.md gives each module one line; a module added without one fails here
    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    missing = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            relative = path.relative_to(ROOT / package)
            if path.name == "__init__.py" or len(relative.parts) > 1:
                # a subpackage is named once, as `name/`
                top = relative.parts[0]
                if len(relative.parts) > 1 and f"`{top}/`" not in page:
                    missing.append(f"{package}/{top}/")
                continue
            if f"`{path.stem}`" not in page:
                missing.append(f"{package}/{relative}")
    assert sorted(set(missing)) == []


#: Modules whose functions must stay short, and the limit in lines (issue 13: a Pipeline of
#: small parts; a function over the limit is split by job, not by cutting it in halves).
SHORT_FUNCTION_MODULES: Mapping[str, int] = {"fdir/pipeline.py": 60}


def long_functions(source: str, limit: int) -> list[str]:
    """``name (lines)`` of every function or method in ``source`` longer than ``limit`` lines.

    A function's length runs from its ``def`` (decorators not counted) to its last line,
    docstring and comments included.
    """
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            end = node.end_lineno if node.end_lineno is not None else node.lineno
            length = end - node.lineno + 1
            if length > limit:
                found.append(f"{node.name} ({length} lines)")
    return found


@pytest.mark.parametrize(("module", "limit"), sorted(SHORT_FUNCTION_MODULES.items()))
def test_no_function_over_the_limit(module: str, limit: int) -> None:
    source = (ROOT / module).read_text(encoding="utf-8")
    assert long_functions(source, limit) == [], f"{module}: split by job"


def test_the_length_check_counts_a_methods_lines() -> None:
    body = "\n".join(f"        x = {k}" for k in range(60))
    source = f"class A:\n    def short(self):\n        pass\n\n    def long(self):\n{body}\n"
    assert long_functions(source, 60) == ["long (61 lines)"]
    assert long_functions(source, 61) == []
