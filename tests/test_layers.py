"""Imports only go downward: ilosa ← sim_bridge, teleop ← services (design card, "Layers"), and inside
``services/`` between its wings (its sub-packages) as :data:`WINGS` allows: no process imports an experiment.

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


def imported_modules(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, dotted module) of every import in ``path``, a module of dotted package ``package``; a
    ``from M import n`` gives ``M`` and ``M.n`` (``n`` may be a module)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                parts = package.split(".")
                base = parts[:len(parts) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out += [(node.lineno, target)] + [(node.lineno, f"{target}.{a.name}") for a in node.names]
    return out


def imported_packages(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, top-level package) of every import in ``path``, a module of dotted package ``package``."""
    return sorted({(line, mod.split(".")[0]) for line, mod in imported_modules(path, package)})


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


#: wing of ``services/`` (its sub-package; "." the modules at its top: the wire, the template, the commands)
#: → the wings it may import. Nothing but ``experiments`` imports ``experiments``: a process never depends
#: on a task; nothing imports ``tools`` (programs that load or measure a running system). The message
#: contract (``schemas``, the wire's package at the top) imports no other part of ``services`` and every
#: wing may import it. A new wing needs its row here.
WINGS = {
    "schemas": set(),
    ".": {"schemas", "plant", "policy", "foxglove"},
    "plant": {"schemas", ".", "policy"},  # the viewer draws the demonstrations file (services.policy.demos)
    "franka": {"schemas", ".", "plant"},
    "ros2_bridge": {"schemas", ".", "plant"},
    "policy": {"schemas", "."},
    "foxglove": {"schemas", ".", "policy"},
    "experiments": {"schemas", ".", "plant", "policy", "foxglove"},
    "tools": {"schemas", ".", "policy"},
}

def wing_of(module: str, root: Path | None = None) -> str | None:
    """The wing of a dotted ``services`` module ("." for the top's files), None outside ``services``."""
    parts = module.split(".")
    if parts[0] != "services" or len(parts) < 2:
        return None
    root = ROOT if root is None else root
    if (root / "services" / parts[1]).is_dir():
        return parts[1]
    return "." if (root / "services" / f"{parts[1]}.py").is_file() else None


def wing_arrows(root: Path | None = None, wings: dict | None = None) -> list[str]:
    """Every import from one wing of ``services/`` into another that :data:`WINGS` does not allow."""
    root, wings = ROOT if root is None else root, WINGS if wings is None else wings
    bad = []
    for path in sorted((root / "services").rglob("*.py")):
        rel = path.relative_to(root)
        src = wing_of(".".join(rel.with_suffix("").parts), root)
        if src not in wings:
            bad.append(f"{rel}: wing {src!r} has no row in WINGS")
            continue
        for line, mod in imported_modules(path, ".".join(rel.parent.parts)):
            dst = wing_of(mod, root)
            if dst is not None and dst != src and dst not in wings[src]:
                bad.append(f"{rel}:{line} imports {mod} (wing {dst!r})")
    return sorted(set(bad))


def test_the_wings_import_only_downward_and_no_process_imports_an_experiment():
    assert wing_arrows() == []
    assert not [w for w, allowed in WINGS.items() if w != "experiments" and "experiments" in allowed]
    assert not [w for w, allowed in WINGS.items() if "tools" in allowed]
    assert WINGS["schemas"] == set() and all("schemas" in allowed for w, allowed in WINGS.items() if w != "schemas")


def test_the_wing_walker_catches_an_experiment_imported_by_a_process(tmp_path):
    """The oracle: planted modules of a process importing the experiments, absolutely and relatively."""
    (tmp_path / "services" / "experiments" / "unplug").mkdir(parents=True)
    for f in ("__init__.py", "keys.py", "experiments/__init__.py", "experiments/unplug/__init__.py"):
        (tmp_path / "services" / f).write_text("")
    (tmp_path / "services" / "logger.py").write_text("from . import keys\nfrom .experiments.unplug import x\n"
                                                     "def f():\n    import services.experiments\n")
    (tmp_path / "services" / "experiments" / "run.py").write_text("from .. import keys\n")
    assert wing_arrows(tmp_path, {".": set(), "experiments": {"."}}) == [
        "services/logger.py:2 imports services.experiments.unplug (wing 'experiments')",
        "services/logger.py:2 imports services.experiments.unplug.x (wing 'experiments')",
        "services/logger.py:4 imports services.experiments (wing 'experiments')"]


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
