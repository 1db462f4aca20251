"""End to end: a policy taught in our simulator drives franky-sim's FR3 through the franka backend.

1. ``ilosa demo`` teaches the unplug task in our MuJoCo Panda (kinesthetic demonstration, corrections);
2. franky-sim's FR3 starts at the configuration our Panda started the demonstration from (the FR3 and the
   Panda share the kinematics: the FR3's TCP there is the demonstration's first point to 1e-9 m);
3. ``ilosa policy --load model.npz --execute`` drives it through ``ilosa plant --backend franka``, with the
   logger recording; the TCP must reach the taught goal within the unplug task's own success radius
   (``goal_tolerance`` 3 cm of the scene), and the MCAP recording must show the session.

The FR3 in free space has no plug to pull against, and its bundled joint friction makes the impedance
fall short of its attractor (about a quarter of the offset, see ``test_fci_impedance``), so the goal
error here is larger than the few millimetres of the simulated demonstration.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from services.experiments.recording import from_mcap
from services.session import session_argv
from sim_bridge import PandaSim

from .conftest import ENV, ROOT, Fr3Sim, Mesh, Proc, Watcher, backend_proc, wait_for

pytestmark = pytest.mark.slow


def test_a_taught_policy_drives_the_fr3_to_the_taught_goal(tmp_path):
    demo = tmp_path / "demo"
    run = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--out", str(demo)], cwd=ROOT, env=ENV,
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    scene = PandaSim("unplug", seed=0)
    info = scene.scene_info()
    goal, tolerance = np.asarray(info["goal"]), float(info["goal_tolerance"])
    start = scene.state().tcp_pos

    fr3 = Fr3Sim("--initial-q", *(repr(float(v)) for v in scene.start_q))
    mesh = Mesh(4)
    mcap = tmp_path / "session.mcap"
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend.log")
    logger = Proc(["-m", "services.logger", "--out", str(mcap), *session_argv(mesh.options(1))], tmp_path / "logger.log")
    watch = Watcher(mesh.options(3))
    policy = None
    try:
        first = wait_for(watch.latest, 90.0, "a state from the franka backend")
        assert np.linalg.norm(np.asarray(first["tcp_pos"]) - start) < 5e-3  # the FR3 starts where the demo did
        policy = Proc(["-m", "services.policy_server", "--clock", "realtime", "--rate", "100", "--load",
                       str(demo / "model.npz"), "--execute", "--model", str(tmp_path / "model-exec.npz"),
                       *session_argv(mesh.options(2))], tmp_path / "policy.log")
        on = wait_for(lambda: next((s for s in watch.since(first["t"]) if not s["safe_hold"]), None), 120.0,
                      "the backend forwarding the policy's commands")
        assert on["mode"] == "impedance"
        # 12 s of robot time: the simulated execution rounds took about 3.3 s
        near = wait_for(lambda: next((s for s in watch.since(on["t"])
                                      if np.linalg.norm(np.asarray(s["tcp_pos"]) - goal) < tolerance), None)
                        or (watch.latest()["t"] > on["t"] + 12.0 and "late"), 600.0, "the TCP reaching the goal")
        assert near != "late", f"not within {tolerance} m of {goal} after 12 s of robot time"
        settled = watch.wait_robot_time(near["t"] + 1.0, 120.0)
        err = float(np.linalg.norm(np.asarray(settled["tcp_pos"]) - goal))
        travelled = float(np.linalg.norm(np.asarray(settled["tcp_pos"]) - np.asarray(first["tcp_pos"])))
        print(f"goal reached after {near['t'] - on['t']:.2f} s of robot time; 1 s later {1e3 * err:.1f} mm from "
              f"the goal, {1e3 * travelled:.0f} mm from the start")
        assert err < tolerance and not settled["safe_hold"]
        assert travelled > 0.15  # the goal is 23 cm away: the arm went there, not only "near"
    finally:
        if policy is not None:
            policy.stop()
        watch.close()
        rc = backend.stop()
        logger.stop()
        fr3.close()
    assert rc == 0, backend.text()[-3000:]
    rec = from_mcap(mcap)
    assert len(rec.t) > 100
    modes = {n for (_t, src, n, _d) in rec.events if src == "plant"}
    assert "safe_hold_left" in modes
    executing = rec.t >= on["t"]
    assert np.linalg.norm(rec.tcp_pos[executing][-1] - goal) < tolerance
    assert np.linalg.norm(rec.tcp_pos[executing][0] - start) < 0.02
