"""The solver side's floors, read from the source (ast): solver_side imports nothing of robot_side or harness, no
solver module imports the NumPy twin the tests check the kernels against (solver_side/reference.py), and the
project's modules import each other without a cycle (counting imports inside functions and under TYPE_CHECKING).
Each scan is shown to find what it looks for in a small package written for it."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TWIN = "solver_side.reference"


def module_name(path: Path, root: Path) -> str:
    return ".".join(path.relative_to(root).with_suffix("").parts).removesuffix(".__init__")


def imports_of(path: Path, root: Path, known: set[str]) -> set[str]:
    """Every module ``path`` imports, anywhere in it, absolute and relative; ``from a import b`` counts as a.b
    where that is a module in ``known``, else as a."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.add(sub if sub in known else mod)
    return out


def import_graph(package: Path) -> dict[str, set[str]]:
    """Module -> the modules of the same package it imports."""
    root = package.parent
    files = sorted(package.rglob("*.py"))
    known = {module_name(f, root) for f in files}
    return {module_name(f, root): {m for m in imports_of(f, root, known) if m in known} for f in files}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module, and modules importing themselves (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_solver_side_has_no_import_cycle():
    """No two solver_side modules import each other, directly or around a circle."""
    graph = import_graph(ROOT / "solver_side")
    assert len(graph) > 20
    assert cycles(graph) == []


def test_no_import_cycle_anywhere():
    """No circle of imports among all the project's modules (shared, robot_side, solver_side, harness together),
    a package's __init__ and its submodules included."""
    files = [f for pkg in ("shared", "robot_side", "solver_side", "harness")
             for f in sorted((ROOT / pkg).rglob("*.py"))]
    known = {module_name(f, ROOT) for f in files}
    graph = {module_name(f, ROOT): {m for m in imports_of(f, ROOT, known) if m in known} for f in files}
    assert len(graph) > 100
    assert cycles(graph) == []


def test_solver_side_imports_neither_robot_side_nor_harness():
    """The solver floor: no solver_side source names robot_side or harness in an import."""
    root = ROOT
    for f in sorted((ROOT / "solver_side").rglob("*.py")):
        bad = {m for m in imports_of(f, root, set()) if m.split(".")[0] in ("robot_side", "harness")}
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"


def test_no_solver_module_imports_the_numpy_twin():
    """Only the tests (and scripts) import solver_side/reference.py: the solver's own modules do not."""
    graph = import_graph(ROOT / "solver_side")
    assert TWIN in graph
    assert [m for m, deps in graph.items() if TWIN in deps and m != TWIN] == []


def test_the_scans_find_a_cycle_a_twin_import_and_a_robot_import(tmp_path):
    """The scans above fail where they should: a relative import circle through a function-level import and a
    TYPE_CHECKING block, an import of the twin, an import of robot_side."""
    pkg = tmp_path / "solver_side"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "reference.py").write_text("")
    (pkg / "a.py").write_text("from .sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..c import X\n")
    (pkg / "c.py").write_text("def f():\n    import solver_side.a\n    from solver_side import reference\n"
                              "    from robot_side.loop import RobotLoop\n")
    graph = import_graph(pkg)
    assert cycles(graph) == [["solver_side.a", "solver_side.c", "solver_side.sub.b"]]
    assert [m for m, deps in graph.items() if TWIN in deps] == ["solver_side.c"]
    assert "robot_side.loop" in imports_of(pkg / "c.py", tmp_path, set())
