"""The house: no module of flatctl imports one on a floor above its own, even inside a function.

Floors, bottom up: the ground (``flatctl/*.py``), ``model``, ``layers``, ``engine``, ``deploy``
and ``baselines``, ``scenario``, ``studies``, ``cli`` (docs/architecture.md). The package's
``__init__`` is the namespace and may import every floor.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "flatctl"
FLOORS = {
    "model": 1,
    "layers": 2,
    "engine": 3,
    "deploy": 4,
    "baselines": 4,
    "scenario": 5,
    "studies": 6,
    "cli": 7,
}


def _floor(module: str) -> int:
    parts = module.split(".")
    return FLOORS.get(parts[1], 0) if len(parts) > 1 else 0


def _module_name(path: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    package = parts[-1] == "__init__"
    return ".".join(parts[:-1] if package else parts), package


def _imports(path: Path) -> list[tuple[str, int]]:
    """Every flatctl module ``path`` imports (at any depth of the file), with its line."""
    name, package = _module_name(path)
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if package else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("flatctl"):
                found.append((target, node.lineno))
                found += [(f"{target}.{a.name}", node.lineno) for a in node.names]
        elif isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names if a.name.startswith("flatctl")]
    return found


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p != PACKAGE / "__init__.py")


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_imports_upward(path: Path) -> None:
    name, _ = _module_name(path)
    upward = [
        f"{name} imports {target} (line {line})"
        for target, line in _imports(path)
        if target.split(".")[1:2] and _floor(target) > _floor(name)
    ]
    assert not upward, upward


def test_the_floors_name_every_sub_package() -> None:
    packages = {p.parent.name for p in PACKAGE.glob("*/__init__.py")}
    assert packages == set(FLOORS), "a new sub-package needs its floor here and in the docs"
