"""The import rules between the packages (CONTRIBUTING.md, "Layout"), read from the source.

Every `import` under shared/, server/ and client/ counts for the layering rules, including
those inside functions and under `if TYPE_CHECKING:`. Cycles count only the imports that run
when their module is imported (module level, not under TYPE_CHECKING); importing
`a.b.c` also runs the packages `a` and `a.b`, so those are edges too.
"""

from __future__ import annotations

import ast
import graphlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("shared", "server", "client")

# (importer, imported): no module inside the first may import one inside the second
FORBIDDEN = (
    ("shared", "server"),
    ("shared", "client"),
    ("client", "server"),
    # the server's floors: api/ -> services/ (and the worker) -> store/ and learning/;
    # nothing below reaches up, and the store and learning do not import each other
    ("server.store", "server.learning"),
    ("server.store", "server.api"),
    ("server.store", "server.services"),
    ("server.learning", "server.store"),
    ("server.learning", "server.services"),
    ("server.learning", "server.api"),
    ("server.services", "server.api"),
    ("server.auth", "server.api"),
)


@dataclass(frozen=True)
class Import:
    source: str
    target: str
    runs_on_import: bool  # module level and not under TYPE_CHECKING


def within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def project_modules(root: Path, packages: tuple[str, ...] = PACKAGES) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the packages under root."""
    modules = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _statements(
    nodes: Iterable[ast.AST], runs: bool = True
) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Each import statement among nodes, and whether it runs when the module is imported."""
    for node in nodes:
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node, runs
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            yield from _statements(ast.iter_child_nodes(node), False)
        elif isinstance(node, ast.If) and _is_type_checking(node.test):
            yield from _statements(node.body, False)
            yield from _statements(node.orelse, runs)
        else:
            yield from _statements(ast.iter_child_nodes(node), runs)


def _names(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """The dotted names the statement imports (`from a import b` names `a.b`)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:
        parts = module.split(".")[: len(module.split(".")) - node.level + is_package]
        base = ".".join([*parts, *([node.module] if node.module else [])])
    return [f"{base}.{alias.name}" for alias in node.names]


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The longest project module the dotted name starts with (None: not the project's)."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        if ".".join(parts[:end]) in modules:
            return ".".join(parts[:end])
    return None


def _with_packages(target: str, source: str) -> Iterator[str]:
    """The target and the packages above it that importing it runs (not the source's own)."""
    parts = target.split(".")
    for end in range(1, len(parts) + 1):
        name = ".".join(parts[:end])
        if name == target or not within(source, name):
            yield name


def imports_of(modules: dict[str, Path]) -> list[Import]:
    """Every import of a project module by a project module."""
    found = []
    for source, path in modules.items():
        is_package = path.name == "__init__.py"
        for node, runs in _statements(ast.parse(path.read_text(), str(path)).body):
            for name in _names(node, source, is_package):
                target = _resolve(name, modules)
                if target is not None:
                    found.append(Import(source, target, runs))
    return found


def violations(imports: list[Import]) -> list[str]:
    return [
        f"{item.source} imports {item.target}"
        for item in imports
        for importer, imported in FORBIDDEN
        if within(item.source, importer) and within(item.target, imported)
    ]


def import_cycle(imports: list[Import]) -> list[str] | None:
    """One cycle of imports that run on import (None when there is none)."""
    graph: dict[str, set[str]] = {}
    for item in imports:
        if item.runs_on_import:
            edges = graph.setdefault(item.source, set())
            edges.update(_with_packages(item.target, item.source))
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as error:
        return list(error.args[1])
    return None


@pytest.fixture(scope="module")
def project_imports() -> list[Import]:
    return imports_of(project_modules(ROOT))


def test_no_package_imports_across_the_forbidden_lines(project_imports: list[Import]) -> None:
    assert violations(project_imports) == []


def test_no_import_cycles_among_the_project_modules(project_imports: list[Import]) -> None:
    assert import_cycle(project_imports) is None


def test_the_checker_reads_the_real_imports(project_imports: list[Import]) -> None:
    assert Import("server.api.jobs", "server.store.jobs", True) in project_imports
    assert Import("server.services.adaptation", "server.store.adaptations", True) in project_imports
    assert Import("client.commands.run", "client.adaptation", False) in project_imports


def _write(root: Path, files: dict[str, str]) -> dict[str, Path]:
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    return project_modules(root)


def test_the_checker_finds_a_forbidden_import_anywhere(tmp_path: Path) -> None:
    modules = _write(
        tmp_path,
        {
            "shared/__init__.py": "",
            "shared/a.py": "def f():\n    from server import b\n",
            "server/__init__.py": "",
            "server/b.py": "from client import c\n",
            "server/store/__init__.py": "from ..learning import d\n",
            "server/learning/d.py": "",
            "client/c.py": "from typing import TYPE_CHECKING\nfrom shared.a import f\n"
            "if TYPE_CHECKING:\n    from server.b import X\n",
        },
    )
    assert sorted(violations(imports_of(modules))) == [
        "client.c imports server.b",
        "server.store imports server.learning.d",
        "shared.a imports server.b",
    ]


def test_the_checker_finds_a_cycle_that_runs_on_import(tmp_path: Path) -> None:
    modules = _write(
        tmp_path,
        {
            "shared/__init__.py": "",
            "shared/a.py": "from shared import b\n",
            "shared/b.py": "def f():\n    import shared.a\n",
            "shared/p/__init__.py": "from shared.p.c import X\n",
            "shared/p/c.py": "X = 1\n",
            "shared/p/d.py": "from shared.p import c\n",
        },
    )
    assert import_cycle(imports_of(modules)) is None  # b imports a inside a function only
    (tmp_path / "shared/p/c.py").write_text("import shared.a\n")
    (tmp_path / "shared/b.py").write_text("import shared.p.d\n")
    # a -> b -> p.d, and importing p.d runs p's __init__, which imports p.c -> a
    cycle = import_cycle(imports_of(modules))
    assert cycle is not None and {"shared.a", "shared.b", "shared.p", "shared.p.c"} <= set(cycle)


def test_no_test_module_imports_another() -> None:
    """Helpers two test modules share live in a helper module (or a conftest), so that
    importing one test module never runs another's module-level code."""
    modules = project_modules(ROOT, ("tests",))
    crossing = [
        f"{item.source} imports {item.target}"
        for item in imports_of(modules)
        if item.target.rsplit(".", 1)[-1].startswith("test_") and item.target != item.source
    ]
    assert crossing == []
