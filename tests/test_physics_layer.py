"""The physics package knows nothing above it: no module of hstid.physics imports the config,
the complete model, the stages or the command (parameter objects and arrays in, arrays out)."""

import ast
from pathlib import Path

import pytest

PHYSICS = Path(__file__).resolve().parents[1] / "hstid" / "physics"
ABOVE = ("config", "configure", "complete", "stages", "cli", "io")


def _imported(path: Path) -> set[str]:
    """The hstid modules a file imports (relative imports resolved from hstid.physics)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 2 and node.module:
            out.add(node.module.split(".")[0])
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.startswith("hstid."):
                out.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names if a.name.startswith("hstid."))
    return out


@pytest.mark.parametrize("path", sorted(PHYSICS.glob("*.py")), ids=lambda p: p.name)
def test_a_physics_module_imports_nothing_above_it(path):
    assert not (_imported(path) & set(ABOVE))
