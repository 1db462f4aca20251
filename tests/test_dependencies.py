"""Every module imported anywhere in the project is provided by a dependency that pyproject.toml declares.

A green run on a machine whose base Python happens to carry a package (PyYAML did) hid a missing install step
once. This test reads the imports of every source file (ast, so docstrings and comments do not count), drops the
standard library and the project's own packages, maps each remaining top-level module to the distribution that
provides it in this environment (``importlib.metadata.packages_distributions``), and requires that distribution
to be named in ``[project] dependencies`` or one of the ``[project.optional-dependencies]`` extras.
"""

from __future__ import annotations

import ast
import re
import sys
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ilosa", "sim_bridge", "teleop", "services", "tests")


def _norm(name: str) -> str:
    """PEP 503 normalised distribution name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def declared_distributions(pyproject: Path) -> set[str]:
    """Normalised names of every distribution in dependencies and every extra of ``pyproject``."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the installed metadata carries the same requirements
        reqs = metadata.requires("ilosa") or []
    else:
        project = tomllib.loads(pyproject.read_text())["project"]
        reqs = list(project.get("dependencies", []))
        for extra in project.get("optional-dependencies", {}).values():
            reqs.extend(extra)
    return {_norm(re.split(r"[\s<>=!~;\[(]", r.strip(), maxsplit=1)[0]) for r in reqs}


def imported_modules(roots: list[Path]) -> dict[str, list[str]]:
    """Top-level module → the files (relative to the project root) that import it, absolute imports only."""
    found: dict[str, list[str]] = {}
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    found.setdefault(name.split(".")[0], []).append(str(path.relative_to(ROOT)))
    return found


def undeclared(imports: dict[str, list[str]], declared: set[str]) -> list[str]:
    """One line per third-party module whose distribution is not declared (or not installed at all)."""
    providers = metadata.packages_distributions()
    problems = []
    for module, files in sorted(imports.items()):
        if module in sys.stdlib_module_names or module in PACKAGES or module == "__future__":
            continue
        dists = {_norm(d) for d in providers.get(module, [])}
        if not dists:
            problems.append(f"{module} (imported by {files[0]}) is provided by no installed distribution")
        elif not dists & declared:
            problems.append(f"{module} (imported by {files[0]}) comes from {sorted(dists)}, "
                            f"which pyproject.toml does not declare")
    return problems


def test_every_import_is_a_declared_dependency():
    declared = declared_distributions(ROOT / "pyproject.toml")
    problems = undeclared(imported_modules([ROOT / p for p in PACKAGES]), declared)
    assert not problems, "\n".join(problems)


def test_a_removed_dependency_is_caught(tmp_path):
    """The check is not vacuous: dropping PyYAML from a copy of pyproject.toml makes it fail on the yaml import."""
    text = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'"pyyaml[^"]*"', text, flags=re.I), "pyproject.toml no longer declares pyyaml"
    copy = tmp_path / "pyproject.toml"
    copy.write_text(re.sub(r'^\s*"pyyaml[^"]*",?\s*$', "", text, flags=re.I | re.M))
    if sys.version_info < (3, 11):
        pytest.skip("reading a modified pyproject.toml needs tomllib (Python 3.11)")
    declared = declared_distributions(copy)
    assert "pyyaml" not in declared
    problems = undeclared(imported_modules([ROOT / p for p in PACKAGES]), declared)
    assert any(p.startswith("yaml ") for p in problems), problems


def test_an_uninstalled_module_is_caught():
    problems = undeclared({"surely_no_such_module_xyz": ["x.py"]}, set())
    assert problems == ["surely_no_such_module_xyz (imported by x.py) is provided by no installed distribution"]
