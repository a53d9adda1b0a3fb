"""The layers hold: the library imports nothing from the command line (`cli/`) or the benchmark suites
(`bench/`), `bench/` nothing from `cli/`, and no two packages of `marl_api` import each other, by
any path (a walk of every module's imports, `importlib.import_module` of a literal name included)."""

from __future__ import annotations

import ast
from pathlib import Path

import marl_api

ROOT = Path(marl_api.__file__).resolve().parent
TOP = ("cli", "bench")  # the layers above the library


def unit(module: str) -> str:
    """A module's package under `marl_api` (`training`, `cli`, ...), or the top-level module's name."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "marl_api"


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """The `marl_api` modules that the file imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            if node.module == "marl_api":  # `from marl_api import validation` names a module
                found.update(f"marl_api.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module":
            if node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                found.add(node.args[0].value)
    return {name for name in found if name.startswith("marl_api.")}


def graph() -> dict[str, set[str]]:
    """Package -> the packages its modules import (the root `marl_api/__init__.py`, which only
    gathers the public names, left out)."""
    edges: dict[str, set[str]] = {}
    for path in sorted(ROOT.rglob("*.py")):
        source = unit(module_name(path))
        if module_name(path) == "marl_api":
            continue
        for target in imports(path):
            if unit(target) not in (source, "marl_api"):
                edges.setdefault(source, set()).add(unit(target))
    return edges


def test_the_library_imports_nothing_from_the_command_line_or_the_benchmarks():
    up = [
        f"{source} imports {target}"
        for source, targets in graph().items()
        for target in targets
        if (source not in TOP and target in TOP) or (source == "bench" and target == "cli")
    ]
    assert up == []


def test_no_two_packages_import_each_other():
    edges = graph()

    def reaches(start: str, goal: str, seen: set[str]) -> bool:
        for nxt in edges.get(start, ()):
            if nxt == goal or (nxt not in seen and reaches(nxt, goal, seen | {nxt})):
                return True
        return False

    cycles = sorted({tuple(sorted((a, b))) for a in edges for b in edges[a] if reaches(b, a, {b})})
    assert cycles == []


def test_the_walk_sees_imports():
    edges = graph()
    assert "config" in edges["training"] and "validation" in edges["rollout"] and "training" in edges["cli"]
