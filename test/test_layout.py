"""The layout is a contract: a module's folder says what it may import (docs/architecture.md).

Every import in the package, at module level or inside a function, is read
with ``ast`` and resolved to a module of the package. Two rules:

* a folder imports only from the folders its row of ``MAY_IMPORT`` names
  (and from itself); rclpy is imported under ``nodes/`` only;
* there is no import cycle between the package's modules.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = "train_track_monitor"
ROOT = Path(__file__).resolve().parents[1] / PKG

CORE = {"io", "model", "rail", "sim", "detection", "estimation", "evaluation"}
MAY_IMPORT: dict[str, set[str]] = {
    "": set(),                                   # __init__.py: the version only
    "io": set(),
    "model": {"io"},
    "rail": {"io"},
    "sim": {"model", "rail", "io"},
    "detection": {"io"},
    "estimation": {"model", "detection", "io"},
    "evaluation": {"detection", "rail", "sim", "io"},
    "pipeline": CORE,
    "cli": CORE | {"pipeline", "fleet"},              # fleet: its sub-commands (fleet/commands.py)
    "nodes": CORE | {"pipeline"},
    "fleet": CORE | {"pipeline"},
}


def _modules() -> dict[str, Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        rel = f.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """Modules of the package that ``name`` imports, resolved to the longest existing module."""
    is_pkg = path.name == "__init__.py"
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        for t in targets:
            if t == PKG or t.startswith(PKG + "."):
                while t and t not in MODULES:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    found.add(t)
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _folder(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 and (ROOT / parts[1]).is_dir() else ""


def test_every_folder_has_a_rule():
    folders = {p.name for p in ROOT.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders <= set(MAY_IMPORT), f"folders without an import rule: {sorted(folders - set(MAY_IMPORT))}"
    top = sorted(p.name for p in ROOT.glob("*.py") if p.name != "__init__.py")
    assert not top, f"modules outside a folder: {top}"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_point_down_the_pipeline(name):
    own = _folder(name)
    bad = sorted(t for t in GRAPH[name] if _folder(t) not in MAY_IMPORT[own] | {own} and t != PKG)
    assert not bad, f"{name} ({own or 'top'}/) may import {sorted(MAY_IMPORT[own])}, but imports {bad}"


def test_rclpy_only_under_nodes():
    offenders = []
    for name, path in MODULES.items():
        if _folder(name) == "nodes":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            if any(m == "rclpy" or m.startswith("rclpy.") for m in mods):
                offenders.append(name)
    assert not offenders, f"rclpy imported outside nodes/: {offenders}"


def test_no_import_cycles():
    """Tarjan's strongly connected components over the whole import graph."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in GRAPH.get(v, ()):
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
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_rules_catch_a_wrong_import(tmp_path):
    """The checker itself: a core module that imports the CLI is found."""
    bad = tmp_path / "bad.py"
    bad.write_text("from ..cli import main\n")
    MODULES[f"{PKG}.model.bad"] = bad
    try:
        found = _imports(f"{PKG}.model.bad", bad)
    finally:
        del MODULES[f"{PKG}.model.bad"]
    assert f"{PKG}.cli.main" in found
    assert "cli" not in MAY_IMPORT["model"]
