"""The package's layers: each package imports only packages below it, and no module imports
itself back through others at import time.

From the bottom: the leaves (units, errors, data, metrics and residual tests), the physics
and the signal conditioning, the config schema and the estimators, the config readers and
the files, the complete model and the virtual forwarder, the stages and plots, the command.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "hstid"

RANK = {
    "_version": 0,
    "_json": 0,
    "_numba_cache": 0,
    "units": 0,
    "errors": 0,
    "data": 0,
    "validation": 0,
    "physics": 1,
    "conditioning": 1,
    "config": 2,
    "estimators": 2,
    "fleet": 2,
    "configure": 3,
    "io": 3,
    "complete": 4,
    "virtual": 4,
    "stages": 5,
    "plots": 5,
    "cli": 6,
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, *, top_level_only: bool) -> set[str]:
    """The hstid modules a file imports (relative imports resolved), at import time only or
    anywhere in the file."""
    name = _module_name(path)
    here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    out = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom):
            base = here[: len(here) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else []))
            if target.startswith("hstid"):
                out.add(target)
                out.update(f"{target}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("hstid"))
    return out


FILES = sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)
MODULES = {_module_name(p): p for p in FILES}


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "hstid"


def test_every_package_has_a_layer():
    assert {_package(m) for m in MODULES} - {"hstid"} <= set(RANK)


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_a_module_imports_only_packages_below_its_own(path):
    own = _package(_module_name(path))
    if own == "hstid":
        return
    upward = sorted(
        t
        for t in _imports(path, top_level_only=False)
        if _package(t) in RANK and RANK[_package(t)] > RANK[own]
    )
    assert not upward, upward


def test_no_import_cycle_at_import_time():
    graph = {
        m: {t for t in _imports(p, top_level_only=True) if t in MODULES and t != m}
        for m, p in MODULES.items()
    }
    state: dict[str, int] = {}

    def visit(m: str, trail: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                raise AssertionError(" -> ".join(trail[trail.index(t) :] + [t]))
            if t not in state:
                visit(t, trail + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
