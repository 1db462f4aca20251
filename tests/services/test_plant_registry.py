"""The backend registry: each backend parses its own options, and only its own."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ilosa.errors import ConfigError
from services.plant import registry


def help_of(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as exc:
        registry.parse_args([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def test_ros2_help_shows_the_bridge_options_not_the_simulators(capsys):
    out = help_of(capsys, "--backend", "ros2")
    assert "--profile" in out and "--list-profiles" in out
    assert "--scene" not in out and "--sim-config" not in out


def test_sim_help_is_the_default_and_shows_no_ros2_option(capsys):
    out = help_of(capsys)
    assert "--scene" in out and "--clock" in out
    assert "--profile" not in out


def test_backend_options_parse_with_their_values():
    backend, args = registry.parse_args(["--backend", "ros2", "--profile", "human_friendly", "--rate", "250",
                                         "--list-profiles"])
    assert backend.name == "ros2" and args.profile == "human_friendly" and args.rate == 250.0
    assert args.list_profiles
    backend, args = registry.parse_args(["--scene", "box", "--clock", "lockstep"])
    assert backend.name == "sim" and (args.scene, args.clock) == ("box", "lockstep")


def test_unknown_backends_are_refused_naming_the_valid_ones(capsys):
    with pytest.raises(SystemExit) as exc:
        registry.parse_args(["--backend", "kuka"])
    assert exc.value.code == 2
    assert "sim" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="valid: sim, ros2"):
        registry.backend("kuka")


def test_every_registered_backend_module_has_the_two_entry_points():
    for b in registry.BACKENDS.values():
        module = b.load()
        assert callable(module.add_arguments) and callable(module.run), b.name


def test_python_m_ros2_bridge_lists_the_profiles():
    r = subprocess.run([sys.executable, "-m", "services.ros2_bridge", "--list-profiles"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "human_friendly" in r.stdout.split()
