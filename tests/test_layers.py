"""Imports run one way down the layers of docs/architecture.md: an AST scan of every module's imports."""

from __future__ import annotations

import ast
from pathlib import Path

import mapl

ROOT = Path(mapl.__file__).parent
LAYERS = ("base", "task", "preferences", "learning", "config", "running", "methods", "commands")
PREFERENCES = ("trajectories", "objectives", "teachers", "store", "prefs", "dev")
RUNNING = ("training", "eval", "report", "video", "export", "sweep")
LEARNING = ("rewards/learned.py", "rewards/wrapper.py", "rewards/value_baseline.py")
#: Imports that point up by design: the method registry is a leaf of names and lazily imported builders.
ALLOWED = {("sweep/grid.py", "methods/registry.py")}


def layer(rel: str, source: str) -> str:
    """The layer of module ``rel`` (path under ``mapl/``); a module that registers a subcommand is a command."""
    parts = rel.split("/")
    if parts[-1] == "cli.py" or rel == "demo.py" or parts[0] == "ui" or "\ndef register(subparsers" in source:
        return "commands"
    if parts[0] == "methods":
        return "methods"
    if parts[0] in RUNNING:
        return "running"
    if parts[0] == "config":
        return "config"
    if parts[0] == "scoring" or rel in LEARNING:
        return "learning"
    if parts[0] in PREFERENCES:
        return "preferences"
    if parts[0] in ("sim", "rewards") or rel == "__init__.py":  # the package root: its version and make_vec_env
        return "task"
    return "base"


def module_file(name: str) -> str | None:
    path = ROOT.joinpath(*name.split(".")[1:])
    for candidate in (path.with_suffix(".py"), path / "__init__.py"):
        if candidate.is_file():
            return candidate.relative_to(ROOT).as_posix()
    return None


def imports(tree: ast.AST) -> list[tuple[str, int]]:
    """Every ``mapl`` module an AST imports, at module level or inside functions (lazy imports count)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found += [(node.module, node.lineno)] + [(f"{node.module}.{a.name}", node.lineno) for a in node.names]
    return [(name, line) for name, line in found if name == "mapl" or name.startswith("mapl.")]


def upward_imports() -> list[str]:
    sources = {f.relative_to(ROOT).as_posix(): f.read_text() for f in ROOT.rglob("*.py")}
    found = []
    for rel, source in sorted(sources.items()):
        here = LAYERS.index(layer(rel, source))
        for name, line in imports(ast.parse(source)):
            target = module_file(name)
            if target is None or target == rel or (rel, target) in ALLOWED:
                continue
            there = layer(target, sources[target])
            if LAYERS.index(there) > here:
                found.append(f"{rel}:{line} ({layer(rel, source)}) imports {target} ({there})")
    return sorted(set(found))


def test_no_module_imports_from_a_layer_above_its_own():
    assert upward_imports() == []


def test_the_scan_sees_an_upward_import():
    tree = ast.parse("def f():\n    from mapl.methods.mapl import MaplLoop\n")
    (name, line), *_ = imports(tree)
    assert module_file(name) == "methods/mapl.py" and line == 2
    assert (
        layer("sim/locomotion.py", "") == "task"
        and layer("eval/accuracy.py", "\ndef register(subparsers):") == "commands"
    )
    assert LAYERS.index(layer("methods/mapl.py", "")) > LAYERS.index(layer("sim/locomotion.py", ""))
