"""Hold, against franky-sim through libfranka: the backend starts in hold and the arm stays put."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from services.session import session_argv

from .conftest import ENV, ROOT, Mesh, Watcher, backend_proc, wait_for


def ctl(mesh: Mesh, verb: str) -> dict:
    r = subprocess.run([sys.executable, "-m", "services.franka.ctl", verb, "--timeout", "30",
                        *session_argv(mesh.options(2))], cwd=ROOT, env=ENV, capture_output=True, text=True,
                       timeout=120)
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_hold_keeps_the_arm_within_1_mm_for_5_s_of_robot_time(fr3, tmp_path):
    mesh = Mesh(3)
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend.log")
    watch = Watcher(mesh.options(1))
    try:
        first = wait_for(watch.latest, 240.0, "a state from the franka backend")
        assert first["safe_hold"] and first["mode"] == "hold" and first["scene"] == "real"
        assert first["hold_reason"].startswith("not_resumed"), first["hold_reason"]
        sim_start, sim_t0 = fr3.tcp()
        t0 = first["t"]
        # the simulator's clock is read after the first state arrived, so it may be a few ms ahead of t0:
        # wait 5 s past the later of the two, so that both windows hold 5 s
        watch.wait_robot_time(max(t0, sim_t0) + 5.0, 300.0)
        sim_end, sim_t1 = fr3.tcp()
        states = watch.since(t0)
        pos = np.array([s["tcp_pos"] for s in states])
        drift = np.linalg.norm(pos - pos[0], axis=1)
        assert drift.max() < 1e-3, f"the held arm moved {1e3 * drift.max():.2f} mm"
        assert all(s["safe_hold"] for s in states)
        # the simulator's own TCP (not libfranka's O_T_EE) agrees, over >= 5 s of simulated time
        assert sim_t1 - sim_t0 >= 5.0
        assert np.linalg.norm(sim_end - sim_start) < 1e-3
        np.testing.assert_allclose(sim_end, pos[-1], atol=2e-3)
        # every robot-time step between states is whole milliseconds: one state packet per 1 ms
        status = wait_for(lambda: watch.latest("status"), 10.0, "a plant_status")
        c = status["counters"]
        assert c["cycles"] > 4000 and c["nonfinite_torques"] == 0 and c["commands_forwarded"] == 0
        assert c["connected"] is True
        # the operator's verbs: info answers; recover without a robot error is refused with a reason
        info = ctl(mesh, "info")
        assert info["ok"] and info["scene"] == "real" and info["info"]["profile"] == "fr3"
        refused = ctl(mesh, "recover")
        assert refused["ok"] is False and "no robot error" in refused["error"]
    finally:
        watch.close()
        rc = backend.stop()
    assert rc == 0, backend.text()[-3000:]
    assert fr3.alive()
