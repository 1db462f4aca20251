"""The motion envelope on FCI, against franky-sim through libfranka: each rule provoked, measured in robot time.

- A walking attractor (always 7 cm ahead of the TCP, 2000 N/m: every command legal, under the 8 cm
  ``attractor_jump`` bound) for 4 s of robot time: in the 2026-12-24 evaluation it drove the FR3 526 mm,
  the TCP to 0.98 m/s and joint 6 to 4.35 rad/s (over its 4.18). Now the TCP is never over the speed limit
  (or in ``speed_limit`` within 0.2 s of first exceeding it), no joint speed exceeds its limit (the FR3's,
  franky-sim's ``fr3_clean.urdf``) and the TCP stops at the workspace box (the attractor is clipped into it).
- Kinesthetic pushes (zero stiffness, the person's hand is the simulator's force) against an envelope
  narrowed by ``--envelope``: 30 N down → ``speed_limit``; 8 N out of the box → ``workspace``; 8 N sideways
  until joint 1 nears its (narrowed) limit → ``joint_limit``. Each hold comes within 0.2 s of robot time of
  the violation, and the arm never passes the limit the hold guards.
"""

from __future__ import annotations

import json
import math

import numpy as np

from services.plant.envelope import ENVELOPES
from services.session import Node

from .conftest import Fr3Sim, Mesh, Watcher, backend_proc, impedance, wait_for

FR3 = ENVELOPES["fr3"]
#: the FR3 "ready" configuration [rad]
Q0 = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)


def speed(s: dict) -> float:
    return float(np.linalg.norm(np.asarray(s["tcp_twist"] if "tcp_twist" in s else s["twist"])[:3]))


def first_hold(states: list[dict], code: str, after: float) -> dict | None:
    return next((s for s in states if s["t"] >= after and s["hold_reason"].split(":", 1)[0] == code), None)


def test_a_walking_attractor_never_drives_the_tcp_or_a_joint_over_its_limit(fr3, tmp_path):
    mesh = Mesh(3)
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend.log")
    watch = Watcher(mesh.options(1))
    policy = Node("policy", mesh.options(2))
    cmd = policy.sender(watch.keys.cmd_impedance, "impedance")

    def walk(st: dict) -> None:
        cmd.send(impedance(st, np.asarray(st["tcp_pos"]) + [0.07, 0.0, 0.0], (2000.0,) * 3))

    try:
        first = wait_for(watch.latest, 240.0, "a state from the franka backend")
        watch.make = walk
        watch.resume()
        on = wait_for(lambda: next((s for s in watch.since(first["t"]) if not s["safe_hold"]), None), 90.0,
                      "the backend forwarding the walking attractor")
        watch.wait_robot_time(on["t"] + 4.0, 300.0)
        watch.make = None
        states = [s for s in watch.since(on["t"]) if s["t"] <= on["t"] + 4.0]
    finally:
        watch.make = None
        policy.close()
        watch.close()
        rc = backend.stop()
    assert rc == 0, backend.text()[-3000:]
    v = np.array([speed(s) for s in states])
    dq = np.abs(np.array([s["dq"] for s in states]))
    x = np.array([s["tcp_pos"][0] for s in states])
    ratio = (dq / np.array(FR3.joint_speed_limits)).max(axis=0)
    holds = sorted({s["hold_reason"].split(":", 1)[0] for s in states if s["safe_hold"]})
    print(f"{len(states)} states over 4 s: x {x[0]:.3f} -> {x[-1]:.3f} m, TCP speed max {v.max():.3f} m/s, "
          f"joint speed / limit max {np.round(ratio, 3).tolist()}, holds {holds}")
    over = next((s for s, vi in zip(states, v) if vi > FR3.max_tcp_speed), None)
    if over is not None:
        assert first_hold(states, "speed_limit", over["t"] - 1e-9) is not None
        assert first_hold(states, "speed_limit", over["t"] - 1e-9)["t"] <= over["t"] + 0.2
    assert np.all(ratio <= 1.0), f"a joint over its speed limit: {ratio}"
    assert x.max() <= FR3.workspace_upper[0] + 0.005, "the TCP left the workspace box"
    assert x[-1] - x[0] > 0.2, "the attractor did not walk (no motion to bound)"


def test_speed_workspace_and_joint_holds_when_a_person_pushes_the_arm(tmp_path):
    sim = Fr3Sim("--initial-q", *(repr(v) for v in Q0))
    p0, _ = sim.tcp()
    narrowed = {"workspace_upper": [float(p0[0]) + 0.06, 0.855, 1.19],
                "joint_upper": [0.15, *FR3.joint_upper[1:]]}
    path = tmp_path / "envelope.json"
    path.write_text(json.dumps(narrowed))
    mesh = Mesh(3)
    backend = backend_proc(mesh, 0, sim.host, tmp_path / "backend.log", "--envelope", str(path))
    watch = Watcher(mesh.options(1))
    policy = Node("policy", mesh.options(2))
    cmd = policy.sender(watch.keys.cmd_impedance, "impedance")
    seen: dict = {}

    def guide(st: dict) -> None:  # the person guides: kinesthetic, zero stiffness
        cmd.send(impedance(st, st["tcp_pos"], (0.0,) * 3, mode="kinesthetic"))

    def provoke(force, code: str, limit_of) -> None:
        t0 = watch.latest()["t"]
        sim.force(force)
        held = wait_for(lambda: first_hold(watch.since(t0), code, t0), 120.0, f"a {code} hold")
        watch.wait_robot_time(held["t"] + 0.5, 120.0)
        sim.force((0.0, 0.0, 0.0))
        back = wait_for(lambda: next((s for s in watch.since(held["t"] + 0.5) if not s["safe_hold"]), None), 120.0,
                        f"forwarding again after {code}")
        states = [s for s in watch.since(t0) if s["t"] <= back["t"]]
        violated = next(s for s in states if limit_of(s) > 0)  # the first state over the limit
        seen[code] = (round(held["t"] - violated["t"], 3), round(max(limit_of(s) for s in states), 4))
        assert held["t"] - violated["t"] <= 0.2 + 1e-9, seen

    try:
        wait_for(watch.latest, 240.0, "a state from the franka backend")
        watch.make = guide
        watch.resume()
        wait_for(lambda: (lambda s: s if s and s["mode"] == "kinesthetic" and not s["safe_hold"] else None)(
            watch.latest()), 90.0, "kinesthetic forwarded")
        provoke((0.0, 0.0, -30.0), "speed_limit", lambda s: speed(s) - FR3.max_tcp_speed)
        provoke((8.0, 0.0, 0.0), "workspace", lambda s: s["tcp_pos"][0] - narrowed["workspace_upper"][0])
        provoke((0.0, 8.0, 0.0), "joint_limit", lambda s: s["q"][0] - (0.15 - FR3.joint_margin))
    finally:
        watch.make = None
        policy.close()
        watch.close()
        rc = backend.stop()
        sim.close()
    print("hold delay after the violation [s], largest excess over the limit:", seen)
    assert rc == 0, backend.text()[-3000:]
    # the holds keep the arm near the guarded limit: 8 N against 600 N/m is 13 mm, and a joint stays under the
    # narrowed limit itself
    assert seen["workspace"][1] < 8.0 / 600.0 + 0.01
    assert seen["joint_limit"][1] < FR3.joint_margin
