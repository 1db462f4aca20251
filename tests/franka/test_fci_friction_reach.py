"""The goal against friction: a reach taught kinesthetically on franky-sim (friction on) and executed through FCI.

As a person teaches on a real arm, everything goes through ``python -m services.franka`` against franky-sim's
FR3 with its bundled joint friction (``frictionloss`` 1.137 N m on joints 1-4, 0.763, 0.44, 0.248 on 5-7,
``franky_sim/assets/fr3.xml``):

1. **teach**: the backend in ``kinesthetic`` mode (zero stiffness), the person's hand is the simulator's
   force (9 N for 0.8 s of robot time, then let go: the arm coasts and friction stops it); the TCP is
   recorded at 10 Hz of robot time, the policy server's recording rate, until it has stood still; the goal
   is marked where it stopped (``Policy.mark_goal``, what ``ilosa ctl goal`` does) and the policy fitted as
   the policy server fits it (:meth:`ilosa.Policy.from_demonstrations`);
2. **guide back**: a stiff attractor walked back to the demonstration's start (the person guiding the arm);
3. **execute**: ``ilosa policy --load model.npz --execute`` drives the arm through the backend.

Oracle: the taught goal (the demonstration's last point) and the task's tolerance. In the 2026-12-24
evaluation the arm stalled 28.3 mm short (the attractor 1 mm ahead at 1984 N/m: 2 N, under the joint friction);
the FCI law's friction compensation (:mod:`services.franka.law`, on by default with franky-sim's values) must bring it within the task's 3 cm, 3 s
of robot time after execution began, and keep it there 1 s later. Measured (load 30-60): 18.0 mm after 3 s,
17.2 mm after 4 s (without the compensation, ``--friction 0``: 27.7 and 26.2 mm, the evaluation's stall).
What is left is the policy's, not friction's: the attractor ends 0.1 mm ahead of the TCP (the goal mark's
Δx = 0 spreads over the GP's length scale), so no spring pulls; a narrower band (w 0.1, 0.2) gave 14.2 and
14.8 mm. 1 cm is not reached.
"""

from __future__ import annotations

import numpy as np
import pytest

from ilosa import Policy
from services.session import Node, session_argv

from .conftest import Mesh, Proc, Watcher, backend_proc, impedance, wait_for

pytestmark = pytest.mark.slow
PUSH = np.array([0.0, 9.0, 0.0])  # [N]
PUSH_S = 0.8  # [s] of robot time
TOLERANCE = 0.03  # [m]: the task's tolerance (measured 2026-12-24: 17-18 mm; 26-28 mm without the compensation)


def standing(states: list[dict], since: float, hold_s: float = 0.5, v: float = 1e-3) -> bool:
    """The TCP has moved slower than ``v`` [m/s] for the last ``hold_s`` [s] of robot time after ``since``."""
    recent = [s for s in states if s["t"] >= since]
    if not recent or recent[-1]["t"] - recent[0]["t"] < hold_s:
        return False
    tail = [s for s in recent if s["t"] >= recent[-1]["t"] - hold_s]
    return all(np.linalg.norm(np.asarray(s["twist"])[:3]) < v for s in tail)


def test_a_reach_taught_against_friction_ends_at_its_goal(fr3, tmp_path):
    mesh = Mesh(4)
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend.log")  # the compensation on: the default
    watch = Watcher(mesh.options(1))
    teacher = Node("policy", mesh.options(2))
    cmds_seen: list = []
    watch.node.subscribe(watch.keys.cmd_impedance, "impedance", lambda _k, m: cmds_seen.append(m))
    cmd = teacher.sender(watch.keys.cmd_impedance, "impedance")
    policy = None
    try:
        first = wait_for(watch.latest, 240.0, "a state from the franka backend")

        def guided(st: dict) -> None:  # the policy server's recording mode: kinesthetic, no stiffness
            cmd.send(impedance(st, st["tcp_pos"], (0.0,) * 3, mode="kinesthetic"))

        watch.make = guided
        watch.resume()
        on = wait_for(lambda: next((s for s in watch.since(first["t"]) if s["mode"] == "kinesthetic"
                                    and not s["safe_hold"]), None), 90.0, "kinesthetic mode")
        t0 = on["t"] + 0.2
        watch.wait_robot_time(t0, 120.0)
        fr3.force(PUSH)
        watch.wait_robot_time(t0 + PUSH_S, 120.0)
        fr3.force((0.0, 0.0, 0.0))
        wait_for(lambda: standing(watch.since(t0 + PUSH_S), t0 + PUSH_S) or
                 (watch.latest()["t"] > t0 + PUSH_S + 5.0 and "late"), 300.0, "the arm standing still")
        states = [s for s in watch.since(t0) if not s["safe_hold"]]
        taught, joints, t_next = [], [], t0
        for s in states:  # 10 Hz of robot time
            if s["t"] >= t_next:
                taught.append(s["tcp_pos"])
                joints.append(s["q"])
                t_next += 0.1
        demo, start, goal = np.array(taught), np.array(taught[0]), np.array(taught[-1])
        assert np.linalg.norm(goal - start) > 0.1, f"the push moved the arm {goal - start} m only"
        model = Policy.from_demonstrations([demo], [np.array(joints)], seed=0)
        model.mark_goal(goal)
        model.save(tmp_path / "reach.npz")

        def back(st: dict) -> None:  # guide the arm back to the start, 5 cm at a time
            d = start - np.asarray(st["tcp_pos"])
            n = float(np.linalg.norm(d))
            cmd.send(impedance(st, np.asarray(st["tcp_pos"]) + d * min(1.0, 0.05 / max(n, 1e-9)), (1500.0,) * 3))

        watch.make = back
        t_back = watch.latest()["t"]
        wait_for(lambda: (lambda s: s if s["t"] > t_back + 1.0 and np.linalg.norm(np.asarray(s["tcp_pos"]) - start)
                          < 0.005 else None)(watch.latest()), 300.0, "the arm guided back to the start")
        watch.make = None
        teacher.close()
        teacher = None

        policy = Proc(["-m", "services.policy.server", "--clock", "realtime", "--rate", "100", "--load",
                       str(tmp_path / "reach.npz"), "--execute", "--model", str(tmp_path / "model-exec.npz"),
                       *session_argv(mesh.options(3))], tmp_path / "policy.log")
        t_wait = watch.latest()["t"]
        ex = wait_for(lambda: next((s for s in watch.since(t_wait) if s["mode"] == "impedance" and
                                    not s["safe_hold"]), None), 240.0, "the backend forwarding the policy")
        at = watch.wait_robot_time(ex["t"] + 3.0, 300.0)
        later = watch.wait_robot_time(ex["t"] + 4.0, 300.0)
        err = float(np.linalg.norm(np.asarray(at["tcp_pos"]) - goal))
        err_later = float(np.linalg.norm(np.asarray(later["tcp_pos"]) - goal))
        tail = [c for c in list(cmds_seen) if c["t"] >= ex["t"] + 3.0]
        if tail:
            print("attractor - TCP at the end [mm]:", 1e3 * (np.asarray(tail[-1]["attractor"]) -
                                                             np.asarray(later["tcp_pos"])))
        closest = min(float(np.linalg.norm(np.asarray(s["tcp_pos"]) - goal)) for s in watch.since(ex["t"]))
        print(f"taught {1e3 * np.linalg.norm(goal - start):.0f} mm in {len(demo)} points; 3 s after execution "
              f"began {1e3 * err:.1f} mm from the goal, 4 s {1e3 * err_later:.1f} mm, closest {1e3 * closest:.1f} mm")
        assert later["hold_reason"] == "", later["hold_reason"]
        assert err < TOLERANCE and err_later < TOLERANCE
    finally:
        watch.make = None
        if teacher is not None:
            teacher.close()
        if policy is not None:
            policy.stop()
        watch.close()
        rc = backend.stop()
    assert rc == 0, backend.text()[-3000:]

