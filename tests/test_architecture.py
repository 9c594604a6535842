"""The package reads as the pipeline of DESIGN.md: layers import only downwards, no circles.

The import graph is read with the standard library's ``ast`` from the source files (every
``import`` and ``from ... import`` of a ``chs_ocp`` module, including those inside
functions), so a lazy import cannot hide a backward edge.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "chs_ocp"
LAYERS = {
    "config": 0,
    "physics": 1,
    "sim": 2,
    "mine": 3,
    "control": 4,
    "estimate": 4,
    "ocp": 5,
    "mpc": 5,
    "viz": 6,
    "runs": 7,
    "sweep": 8,
    "cli": 9,
    "__init__": 10,
}
"""Rank of each subpackage (and of ``cli.py`` and the package's ``__init__``): a module may
import from its own subpackage or from a lower rank only (``ocp`` and ``mpc`` are peers and
know nothing of each other)."""


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """Every ``chs_ocp`` module that ``path`` imports (``from chs_ocp.x import y`` counts as
    ``chs_ocp.x.y`` when that is a module, else ``chs_ocp.x``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("chs_ocp")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if not node.module.startswith("chs_ocp"):
                continue
            for alias in node.names:
                candidate = f"{node.module}.{alias.name}"
                found.add(candidate if candidate in MODULES else node.module)
    return found


def layer(module: str) -> tuple[str, int]:
    parts = module.split(".")
    key = "__init__" if len(parts) == 1 else parts[1]
    return key, LAYERS[key]


MODULES = {module_name(p): p for p in PACKAGE.rglob("*.py")}
GRAPH = {name: imports_of(path) for name, path in MODULES.items()}


def test_every_module_belongs_to_a_layer():
    for name in MODULES:
        layer(name)  # KeyError: a new top-level module or subpackage without a rank
    assert not [p for p in PACKAGE.glob("*.py") if p.stem not in ("__init__", "cli")], (
        "a flat module in chs_ocp/: put it in the subpackage of its concept")


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_point_downwards(name):
    own, rank = layer(name)
    for target in GRAPH[name]:
        if target == "chs_ocp" and name != "chs_ocp":
            raise AssertionError(f"{name} imports the package facade chs_ocp")
        other, other_rank = layer(target)
        assert other == own or other_rank < rank, (
            f"{name} ({own}, layer {rank}) imports {target} ({other}, layer {other_rank})")


def test_no_import_circles():
    """Depth-first search for a cycle in the module graph (edges inside one subpackage too)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for target in sorted(GRAPH.get(node, ())):
            if target not in MODULES:
                continue
            if state.get(target) == 1:
                cycle = [*stack[stack.index(target):], target]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if target not in state:
                visit(target)
        stack.pop()
        state[node] = 2

    for node in sorted(GRAPH):
        if node not in state:
            visit(node)


def test_physics_knows_no_solver_file_or_plot():
    """DESIGN.md: the physics builds expressions; it imports no plotting, no file format and
    no solver front-end (CasADi's symbolic core is its language)."""
    banned = ("matplotlib", "tomllib", "json", "control", "scipy")
    for name, path in MODULES.items():
        if layer(name)[0] != "physics":
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for mod in mods:
                assert mod.split(".")[0] not in banned, f"{name} imports {mod}"
