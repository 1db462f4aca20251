"""The packages' public names load on first use: a light module does not import the heavy ones."""

import subprocess
import sys

import pytest

from ilosa.lazy import lazy_names

HEAVY = ("scipy", "mujoco", "numba")


def loaded_after(statement: str) -> list[str]:
    """The heavy packages in ``sys.modules`` of a fresh interpreter after ``statement``."""
    code = f"import sys\n{statement}\nprint(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return out.stdout.split()


def test_the_errors_and_the_kinematics_import_no_linear_algebra_and_no_simulator():
    assert loaded_after("import ilosa.errors, ilosa.config") == []
    assert loaded_after("import sim_bridge.kinematics, sim_bridge.panda_mjcf") == []


def test_a_public_name_imports_its_module_when_used():
    assert "scipy" in loaded_after("from ilosa import Policy")
    assert "mujoco" in loaded_after("from sim_bridge import PandaSim")


def test_an_unknown_name_is_an_attribute_error_and_dir_lists_the_public_names():
    import ilosa
    import sim_bridge

    with pytest.raises(AttributeError, match="no attribute 'Polcy'"):
        ilosa.Polcy  # noqa: B018
    with pytest.raises(ImportError):
        exec("from sim_bridge import PandaSimm", {})
    assert set(ilosa.__all__) <= set(dir(ilosa)) and set(sim_bridge.__all__) <= set(dir(sim_bridge))
    assert ilosa.Policy is __import__("ilosa.policy", fromlist=["Policy"]).Policy


def test_a_name_is_resolved_once_and_kept():
    space: dict = {}
    getattr_, dir_ = lazy_names("ilosa", {"PolicyConfig": ".config"}, space)
    first = getattr_("PolicyConfig")
    assert space["PolicyConfig"] is first and dir_() == ["PolicyConfig"]
