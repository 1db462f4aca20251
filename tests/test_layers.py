"""Imports only go downward: ilosa ← sim_bridge, teleop ← services (design card, "Layers").

Every ``import`` and ``from ... import`` in every source file of the four packages is read with ``ast``
(relative imports resolved against the file's package, imports inside functions and ``TYPE_CHECKING``
blocks included), and an arrow to a package the layer may not use fails with the file and line.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: layer → the project packages it must not import
FORBIDDEN = {
    "ilosa": {"sim_bridge", "teleop", "services"},
    "teleop": {"sim_bridge", "services"},
    "sim_bridge": {"teleop", "services"},
    "services": set(),
}


def imported_packages(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, top-level package) of every import in ``path``, a module of dotted package ``package``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                parts = package.split(".")
                base = parts[:len(parts) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((node.lineno, target.split(".")[0]))
    return out


def _package_of(path: Path) -> str:
    """The dotted package a file's relative imports start from (its folder, also for ``__init__.py``)."""
    return ".".join(path.relative_to(ROOT).parent.parts)


def arrows(layer: str) -> list[str]:
    bad = []
    for path in sorted((ROOT / layer).rglob("*.py")):
        for line, top in imported_packages(path, _package_of(path)):
            if top in FORBIDDEN[layer]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {top}")
    return bad


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_no_upward_or_sideways_import(layer):
    assert arrows(layer) == []


def test_the_walker_sees_relative_and_nested_imports(tmp_path, monkeypatch):
    """The oracle: a planted module with each kind of forbidden import is caught, line by line."""
    pkg = tmp_path / "teleop" / "sub"
    pkg.mkdir(parents=True)
    (tmp_path / "teleop" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "bad.py").write_text("import os\nfrom ...services import keys\n\n"
                                "def f():\n    import sim_bridge.sim\n    from services.keys import Keys\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert arrows("teleop") == ["teleop/sub/bad.py:2 imports services", "teleop/sub/bad.py:5 imports sim_bridge",
                                "teleop/sub/bad.py:6 imports services"]


def test_teleop_holds_input_devices_only():
    """No scripted teachers or test fakes left in teleop/ (they live in services/experiments/ and tests/)."""
    names = sorted(p.name for p in (ROOT / "teleop").glob("*.py"))
    assert not [n for n in names if n.startswith(("teacher", "fake"))], names
