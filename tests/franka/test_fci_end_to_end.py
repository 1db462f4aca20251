"""End to end: a policy taught in our simulator drives franky-sim's FR3 through the franka backend.

1. a free-space reach is taught kinesthetically in our MuJoCo Panda (``tests/franka/teach.py``: the virtual
   hand drags the arm in ``kinesthetic`` mode, 10 Hz recording, the policy fitted as the policy server does);
2. franky-sim's FR3 starts at the configuration our Panda started the demonstration from (the FR3 and the
   Panda share the kinematics: the FR3's TCP there is the demonstration's first point);
3. ``ilosa policy --load model.npz --execute`` drives it through ``ilosa plant --backend franka``, with the
   logger recording; the TCP must come within ``TOLERANCE`` of the taught goal (the demonstration's last
   point) within 10 s of robot time, and the MCAP recording must show the session.

Tolerance: on 2026-12-16 the FR3 was 12.8 mm from the goal 6 s after execution began and still closing in;
in another run it came within 2 cm after 3.9 s of robot time and was 15.3 mm away 1 s later.
The shortfall is the one ``test_fci_impedance`` measures: the bundled model's joint friction holds back
about 6 N against the spring, and near the goal the policy's attractor sits only a few centimetres ahead
of the TCP, so friction leaves the last centimetre or so to a slow creep. 2 cm leaves room for a loaded
machine's uneven command timing. (The unplug demonstration of ``ilosa demo`` does not transfer to free
space: its attractors were shaped to pull a plug out against 25 N, and the FR3, with nothing to pull,
overshoots upwards out of the demonstrated region, where the policy has no data.)
"""

from __future__ import annotations

import numpy as np
import pytest

from services.experiments.recording import from_mcap
from services.session import session_argv

from .conftest import Fr3Sim, Mesh, Proc, Watcher, backend_proc, wait_for
from .teach import teach_free_reach

pytestmark = pytest.mark.slow
TOLERANCE = 0.02  # [m]


def test_a_taught_policy_drives_the_fr3_to_the_taught_goal(tmp_path):
    model = tmp_path / "free_reach.npz"
    start_q, demo = teach_free_reach(model)
    start, goal = demo[0], demo[-1]

    fr3 = Fr3Sim("--initial-q", *(f"{float(v):.12f}" for v in start_q))
    mesh = Mesh(4)
    mcap = tmp_path / "session.mcap"
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend.log")
    logger = Proc(["-m", "services.foxglove.logger", "--out", str(mcap), *session_argv(mesh.options(1))], tmp_path / "logger.log")
    watch = Watcher(mesh.options(3))
    policy = None
    try:
        first = wait_for(watch.latest, 240.0, "a state from the franka backend")
        assert np.linalg.norm(np.asarray(first["tcp_pos"]) - start) < 1e-3  # the FR3 starts where the demo did
        watch.resume()
        policy = Proc(["-m", "services.policy.server", "--clock", "realtime", "--rate", "100", "--load",
                       str(model), "--execute", "--model", str(tmp_path / "model-exec.npz"),
                       *session_argv(mesh.options(2))], tmp_path / "policy.log")
        on = wait_for(lambda: next((s for s in watch.since(first["t"]) if not s["safe_hold"]), None), 120.0,
                      "the backend forwarding the policy's commands")
        assert on["mode"] == "impedance"
        # 10 s of robot time: the demonstration took 3 s
        near = wait_for(lambda: next((s for s in watch.since(on["t"])
                                      if np.linalg.norm(np.asarray(s["tcp_pos"]) - goal) < TOLERANCE), None)
                        or (watch.latest()["t"] > on["t"] + 10.0 and "late"), 900.0, "the TCP reaching the goal")
        closest = min(np.linalg.norm(np.asarray(s["tcp_pos"]) - goal) for s in watch.since(on["t"]))
        assert near != "late", f"not within {TOLERANCE} m of {goal} after 10 s of robot time (closest {closest} m)"
        settled = watch.wait_robot_time(near["t"] + 1.0, 120.0)
        err = float(np.linalg.norm(np.asarray(settled["tcp_pos"]) - goal))
        travelled = float(np.linalg.norm(np.asarray(settled["tcp_pos"]) - np.asarray(first["tcp_pos"])))
        print(f"goal reached after {near['t'] - on['t']:.2f} s of robot time; 1 s later {1e3 * err:.1f} mm from "
              f"the goal, {1e3 * travelled:.0f} mm from the start")
        assert err < TOLERANCE
        assert travelled > 0.13  # the goal is 16.6 cm away: the arm went there, not only "near"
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
    assert np.linalg.norm(rec.tcp_pos[executing][-1] - goal) < TOLERANCE
    assert np.linalg.norm(rec.tcp_pos[executing][0] - start) < 0.02
