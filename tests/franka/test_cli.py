"""The franka backend's command line: registry entry, --print-config, bad input, --dry-run against franky-sim."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from services.plant import registry

from .conftest import ENV, ROOT


def plant(*argv: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", "plant", "--backend", "franka", *argv], cwd=ROOT,
                          env=ENV, capture_output=True, text=True, timeout=timeout)


def test_the_registry_knows_the_franka_backend_and_its_options():
    backend, args = registry.parse_args(["--backend", "franka", "--robot-ip", "10.0.0.2", "--no-realtime",
                                         "--cmd-timeout", "0.1", "--hold-only"])
    assert backend.name == "franka" and args.robot_ip == "10.0.0.2" and args.no_realtime and args.hold_only
    from services.franka.backend import config_from_args

    cfg = config_from_args(args)
    assert cfg.cmd_timeout_s == 0.1 and cfg.limits.command_timeout == 0.1 and not cfg.realtime and cfg.hold_only


def test_print_config_is_json_with_the_profile_limits():
    r = plant("--print-config", "--profile", "panda")
    assert r.returncode == 0, r.stderr
    cfg = json.loads(r.stdout)
    assert cfg["profile"] == "panda" and cfg["realtime"] is True and cfg["max_torque_rate"] <= 1000.0
    assert cfg["joint_limits"]["upper"][3] < 0 and len(cfg["collision_torque"]) == 7


def test_missing_robot_ip_and_bad_values_are_one_line_errors():
    r = plant()
    assert r.returncode == 2 and "--robot-ip is required" in r.stderr and "Traceback" not in r.stderr
    r = plant("--robot-ip", "127.0.0.1", "--cmd-timeout", "-1")
    assert r.returncode == 2 and "command_timeout=-1.0" in r.stderr and "Traceback" not in r.stderr


def test_dry_run_computes_torques_but_sends_zeros(fr3):
    before, _ = fr3.tcp()
    r = plant("--robot-ip", fr3.host, "--no-realtime", "--dry-run", "--dry-run-cycles", "300", timeout=300.0)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["ok"] and summary["cycles"] == 300 and summary["nonfinite_torques"] == 0
    np.testing.assert_allclose(summary["tcp_pos"], before, atol=2e-3)
    # zero torques on a gravity-compensated arm at rest: it stays where it was
    after, _ = fr3.tcp()
    assert np.linalg.norm(after - before) < 1e-3
    assert fr3.alive()
