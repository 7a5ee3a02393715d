"""No import cycles between rfgraph's modules, deferred (in-function) imports included: a
cycle works only as long as one side's import stays inside a function, and breaks the day
someone moves it to the top (report.py and the output worker once needed each other)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import rfgraph

PACKAGE = Path(rfgraph.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The rfgraph modules ``path`` imports anywhere but under ``if TYPE_CHECKING``."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(), str(path)))
    return {m for m in found if m in modules and m != name}


def _graph() -> dict[str, set[str]]:
    paths = list(PACKAGE.rglob("*.py"))
    modules = {_module_name(p) for p in paths}
    return {_module_name(p): _imports(p, modules) for p in paths}


def _cycle_through(graph: dict[str, set[str]], start: str) -> list[str] | None:
    """A shortest import cycle through ``start``, or None."""
    paths = [[start]]
    seen = {start}
    while paths:
        nxt = []
        for path in paths:
            for dep in sorted(graph[path[-1]]):
                if dep == start:
                    return [*path, start]
                if dep not in seen and not dep.startswith(start + "."):
                    seen.add(dep)
                    nxt.append([*path, dep])
        paths = nxt
    return None


def test_no_module_is_in_an_import_cycle() -> None:
    graph = _graph()
    # a package's __init__ importing its own modules is not a cycle of theirs
    for mod, deps in graph.items():
        graph[mod] = {d for d in deps if not mod.startswith(d + ".")}
    cycles = [c for m in sorted(graph) if (c := _cycle_through(graph, m)) is not None]
    assert cycles == []


def test_the_graph_sees_deferred_imports() -> None:
    graph = _graph()
    assert "rfgraph.outputs.worker" in graph["rfgraph.outputs.report"]  # inside a function
    assert "rfgraph.outputs.report" not in graph["rfgraph.outputs.worker"]


@pytest.mark.parametrize(
    "module",
    ["rfgraph.outputs.files", "rfgraph.outputs.worker", "rfgraph.outputs.report", "rfgraph.cli"],
)
def test_a_module_imports_alone(module: str) -> None:
    code = f"import {module}"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
