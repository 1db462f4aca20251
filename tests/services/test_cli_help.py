"""The help a user reads: the command list, the version, and every option with a help text (issue 11, item 3);
and the argv rule of the service template: ``python -m`` reads the same words as ``ilosa`` (issue 12)."""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from services import cli
from services.runtime import add_log_argument, make_parser
from services.session import add_session_arguments

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def run(*argv: str, module: str = "services.cli") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *argv], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=60)


def test_help_is_a_plain_list_of_every_command():
    proc = run("--help")
    assert proc.returncode == 0 and proc.stderr == ""
    listed = [line.split()[0] for line in proc.stdout.splitlines() if line.startswith("  ")]
    assert listed == list(cli.COMMANDS)
    assert {"demo", "experiment", "up", "policy", "plant", "teleop", "logger", "router"} <= set(listed)
    assert "``" not in proc.stdout and "====" not in proc.stdout


def test_every_registered_command_loads_and_answers_help():
    for name, command in cli.COMMANDS.items():
        assert callable(command.load()), name
        proc = run(name, "--help")
        assert proc.returncode == 0, (name, proc.stderr)
        assert "usage:" in proc.stdout and "Traceback" not in proc.stderr, name


def test_version():
    from importlib.metadata import version

    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"ilosa {version('ilosa')}"


def test_unknown_command_is_one_line():
    proc = run("nosuch")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "demo" in proc.stderr


def test_teleop_help_shows_the_device_and_the_teacher_options():
    out = run("teleop", "--help").stdout
    for option in ("--device", "--echo", "--wait", "--axis-map", "--task", "--teacher-config", "--max-rounds",
                   "--connect", "--zenoh-config"):
        assert option in out, option


def test_plant_help_depends_on_the_backend():
    sim = run("plant", "--help").stdout
    ros2 = run("plant", "--backend", "ros2", "--help").stdout
    from sim_bridge.scenes import SCENES

    assert "--scene" in sim and all(s in sim for s in SCENES) and "--profile" not in sim
    assert "--profile" in ros2 and "--max-stiffness" in ros2 and "--scene" not in ros2
    assert "--zenoh-config" in ros2


def test_python_dash_m_reads_sys_argv_like_ilosa():
    """``python -m services.plant --backend ros2 --list-profiles`` once dropped every option."""
    from services.ros2_bridge.profiles import shipped_profiles

    for proc in (run("--backend", "ros2", "--list-profiles", module="services.plant"),
                 run("plant", "--backend", "ros2", "--list-profiles")):
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.split() == list(shipped_profiles())


def _parsers() -> dict[str, argparse.ArgumentParser]:
    out = {}
    for module in ("services.plant.sim", "services.policy.server", "services.foxglove.logger", "services.device_teleop",
                   "services.experiments.teacher_service", "services.ros2_bridge.bridge"):
        p = make_parser(module, None)
        importlib.import_module(module).add_arguments(p)
        add_session_arguments(p)
        add_log_argument(p)
        out[module] = p
    for module in ("services.up", "services.experiments.demo", "services.router"):
        p = make_parser(module, None)
        importlib.import_module(module).add_arguments(p)
        out[module] = p
    return out


@pytest.mark.parametrize("module", ["services.plant.sim", "services.policy.server", "services.foxglove.logger",
                                    "services.device_teleop", "services.experiments.teacher_service",
                                    "services.ros2_bridge.bridge", "services.up", "services.experiments.demo",
                                    "services.router"])
def test_every_option_has_help_with_its_default(module):
    parser = _parsers()[module]
    for action in parser._actions:
        if not action.option_strings or action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
            continue
        text = parser.formatter_class(parser.prog)._get_help_string(action) or ""
        assert text.strip(), (module, action.option_strings)
        flag = isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
        assert flag or "default" in text, (module, action.option_strings, text)


@pytest.mark.parametrize("command", [["up"], ["demo"]])
def test_up_and_demo_take_the_zenoh_options(command):
    out = run(*command, "--help").stdout
    assert "--robot" in out and "--zenoh-config" in out


def test_start_up_has_no_dependency_chatter():
    """A plant's start-up log is ILoSA's own: no "No OpenGL_accelerate module loaded" (PyOpenGL, via MuJoCo EGL)."""
    port, = __import__("services.launcher", fromlist=["free_ports"]).free_ports(1)
    proc = subprocess.run([sys.executable, "-m", "services.cli", "plant", "--clock", "lockstep", "--participants", "",
                           "--max-time", "0.05", "--listen", f"tcp/127.0.0.1:{port}"], cwd=ROOT,
                          env={**ENV, "MUJOCO_GL": "egl"}, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "plant up" in proc.stderr
    loggers = {line.split()[3].rstrip(":") for line in proc.stderr.splitlines() if len(line.split()) > 3}
    assert "OpenGL_accelerate" not in proc.stderr and loggers <= {"ilosa.plant", "ilosa"}, proc.stderr
