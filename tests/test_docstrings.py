"""Every public function of the numerical core documents its parameters, with units.

The check reads the source with :mod:`ast` (no module is imported) over the packages
``hstid/physics``, ``hstid/conditioning``, ``hstid/complete`` (with ``complete/discovery``),
``hstid/estimators`` and ``hstid/validation``.

What is checked
    Every public module-level function and every public method of a public class (names not
    starting with ``_``; dunders, properties and nested functions are not checked), in every
    module of those packages. A method that only implements an interface documented on a base
    class of the same module is checked on the base class instead: it is skipped when its
    docstring is missing and a base class in the module defines the same name.

What a parameter needs
    Every parameter but ``self``/``cls`` is named in the docstring's numpydoc ``Parameters`` (or
    ``Other Parameters``) section, on a line ``name : type`` or ``name, other : type`` at the
    section's indentation (``*args``/``**kwargs`` may be written with or without the stars).

When a unit is required
    A parameter carries a physical quantity when the type part of its line starts with
    ``float``, ``ndarray``, ``array_like`` or ``array``, or is a mapping whose values are
    ``ndarray``/``float`` (``mapping of str -> ndarray``, ``dict[str, ndarray]``), unless the
    type says the values are not quantities (``of int``, ``of bool``, ``of str``, ``bool``) or
    it starts with ``callable``.
    Its entry (type and description) must then state a unit in square brackets: ``[Pa]``,
    ``[rad/s]``, ``[m³/rad]``, ``[N·m]``, ``[s]``, ``[1]`` for a dimensionless number, ``[SI]``
    for a bundle of SI signals or a vector of mixed SI quantities. ``str``, ``bool``, ``int``,
    callables, sequences of names and objects (``Run``, ``Config``, models, results) need none.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

# The package beside the nearest folder above this file that holds it (wherever tests/ nests it).
ROOT = next(p / "hstid" for p in Path(__file__).resolve().parents if (p / "hstid").is_dir())
PACKAGES = ("physics", "conditioning", "complete", "estimators", "validation")

_SECTION = re.compile(r"^\s*(Other Parameters|Parameters)\s*$")
_UNDERLINE = re.compile(r"^\s*-{3,}\s*$")
_ENTRY = re.compile(r"^(?P<names>[*\w][\w*, ]*?)\s+:\s*(?P<type>.*)$")
_QUANTITY = re.compile(r"^(float|ndarray|array_like|array)\b|(->|,)\s*(ndarray|float)\b", re.I)
_NOT_QUANTITY = re.compile(r"\bof (int|bool|str)|\bbool\b|^callable", re.I)
# A unit in square brackets, not an index or code: no word, ``)``, ``]`` or a backtick before it.
_UNIT = re.compile(r"(?<![\w)\]`])\[[^\[\]]+\]")


def _modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _is_property(fn: ast.FunctionDef) -> bool:
    for d in fn.decorator_list:
        name = d.attr if isinstance(d, ast.Attribute) else getattr(d, "id", "")
        if name in ("property", "cached_property", "setter", "getter", "deleter"):
            return True
    return False


def _parameters(fn: ast.FunctionDef) -> list[str]:
    a = fn.args
    names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
    names += [x.arg for x in (a.vararg, a.kwarg) if x is not None]
    return [n for n in names if n not in ("self", "cls")]


def _targets(tree: ast.Module):
    """(qualified name, function node, skip-if-undocumented) for each checked function."""
    defs = (ast.FunctionDef, ast.AsyncFunctionDef)
    classes = {c.name: c for c in tree.body if isinstance(c, ast.ClassDef)}
    for node in tree.body:
        if isinstance(node, defs) and not node.name.startswith("_"):
            yield node.name, node, False
        elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            inherited = set()
            for base in node.bases:
                if isinstance(base, ast.Name) and base.id in classes:
                    inherited |= {f.name for f in classes[base.id].body if isinstance(f, defs)}
            for fn in node.body:
                if isinstance(fn, defs) and not fn.name.startswith("_") and not _is_property(fn):
                    yield f"{node.name}.{fn.name}", fn, fn.name in inherited


def parse_parameters(doc: str) -> dict[str, tuple[str, str]]:
    """Each name in the Parameters sections of ``doc`` -> (its type, its type and text)."""
    lines = doc.expandtabs().splitlines()
    entries: dict[str, tuple[str, str]] = {}
    i = 0
    while i < len(lines) - 1:
        if not (_SECTION.match(lines[i]) and _UNDERLINE.match(lines[i + 1])):
            i += 1
            continue
        indent = len(lines[i]) - len(lines[i].lstrip())
        i += 2
        current: list[str] = []
        while i < len(lines):
            line = lines[i]
            if i + 1 < len(lines) and line.strip() and _UNDERLINE.match(lines[i + 1]):
                break  # the next section
            stripped = line.strip()
            depth = len(line) - len(line.lstrip())
            m = _ENTRY.match(stripped) if stripped and depth == indent else None
            if m:
                current = [n.strip().lstrip("*") for n in m.group("names").split(",")]
                for name in current:
                    entries[name] = (m.group("type"), m.group("type"))
            elif stripped and depth > indent:
                for name in current:
                    entries[name] = (entries[name][0], entries[name][1] + " " + stripped)
            i += 1
    return entries


def needs_unit(type_text: str) -> bool:
    """Whether a parameter of this numpydoc type carries a physical quantity."""
    t = type_text.strip()
    return bool(_QUANTITY.search(t)) and not _NOT_QUANTITY.search(t)


def problems(source: str, module: str) -> list[str]:
    """Each undocumented parameter or missing unit in ``source``, as ``module:func: what``."""
    out = []
    for qual, fn, skip_bare in _targets(ast.parse(source)):
        doc = ast.get_docstring(fn)
        if doc is None and skip_bare:
            continue
        params = _parameters(fn)
        if not params:
            continue
        entries = parse_parameters(doc or "")
        for p in params:
            if p not in entries:
                out.append(f"{module}:{qual}: parameter {p!r} not in Parameters")
            elif needs_unit(entries[p][0]) and not _UNIT.search(entries[p][1]):
                out.append(f"{module}:{qual}: parameter {p!r} has no unit in [brackets]")
    return out


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_parameters_documented_with_units(path):
    found = problems(path.read_text(encoding="utf-8"), str(path.relative_to(ROOT)))
    assert not found, "\n".join(found)


def test_check_catches_a_missing_parameter_and_unit():
    source = '''
def step(p, h, name):
    """One step.

    Parameters
    ----------
    p : float
        Pressure.
    name : str
    """
'''
    assert problems(source, "m") == [
        "m:step: parameter 'p' has no unit in [brackets]",
        "m:step: parameter 'h' not in Parameters",
    ]
