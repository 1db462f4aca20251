"""The motion envelope on the ROS 2 path: the bridge as a process, the zenoh-ros-type fake arm with physics.

- The walking attractor (always 7 cm ahead of the TCP, 2000 N/m, every command legal) for 4 s of the
  arm's time: the TCP never goes over ``max_tcp_speed`` without a ``speed_limit`` hold within 0.2 s, and
  stops at the workspace box (the Panda's: human_friendly is a Panda controller).
- Against an envelope narrowed in the profile (``envelope`` map): a kinesthetic push of 30 N →
  ``speed_limit``; 8 N out of the box → ``workspace``; the robot reporting joint 1 within a quarter of the
  margin of its limit, then a joint speed over 0.8 of its limit → ``joint_limit``; each clears when the arm is
  back. Each hold is looked for in every status since its provocation: a transient one may be over before the
  test reads the newest.
"""

from __future__ import annotations

import json
from importlib import resources

import numpy as np

from services.plant.envelope import ENVELOPES
from services.session import SessionOptions

from .conftest import POS, Q, QUAT_WXYZ, Proc, endpoint, wait_for
from .fake_arm import FakeArm
from .test_hold_push import Client, command, wait_reason

PANDA = ENVELOPES["panda"]


def speeds(log: list) -> tuple[np.ndarray, np.ndarray]:
    """(robot time [s], TCP speed [m/s]) from the arm's log, by finite differences."""
    t = np.array([e[0] for e in log])
    p = np.array([e[1] for e in log])
    return t[1:], np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)


def rig(ports, profile: str, d_min: float):
    arm = FakeArm(ports[0], POS, QUAT_WXYZ, Q, d_min=d_min)
    bridge = Proc(["-m", "services.ros2_bridge", "--insecure-loopback", "--profile", profile,
                   "--listen", endpoint(ports[1]),
                   "--connect", endpoint(ports[0]), "--max-state-age", "0.2"])
    watcher = Client("watcher", SessionOptions(listen=(endpoint(ports[3]),), connect=(endpoint(ports[1]),)))
    pol = Client("policy", SessionOptions(listen=(endpoint(ports[2]),),
                                          connect=(endpoint(ports[1]), endpoint(ports[0]))))
    return arm, bridge, watcher, pol


def close(arm, bridge, watcher, pol) -> None:
    pol.node.close()
    watcher.node.close()
    rc = bridge.stop()
    arm.close()
    assert rc in (0, -15), "\n".join(bridge.err[-20:])


def test_a_walking_attractor_never_drives_the_tcp_over_the_speed_limit(ports):
    arm, bridge, watcher, pol = rig(ports, "human_friendly", 1.0)
    try:
        wait_reason(watcher, "not_resumed", 60.0)
        pol.resume()
        pol.make = lambda st: {**command(st, k=2000.0), "attractor": np.asarray(st["tcp_pos"]) + [0.07, 0.0, 0.0]}
        wait_for(lambda: watcher.reason() == "", 30.0, "the walking attractor forwarded")
        t0 = arm.now()[0]
        n0 = len(arm.received_eq)
        wait_for(lambda: arm.now()[0] >= t0 + 4.0, 60.0, "4 s of the arm's time")
        pol.make = None
        log = arm.between(t0, t0 + 4.0)
        eq = np.array(arm.received_eq[n0:])
        reasons = {s["hold_reason"].split(":", 1)[0] for s in watcher.status}
    finally:
        close(arm, bridge, watcher, pol)
    t, v = speeds(log)
    x = np.array([e[1][0] for e in log])
    print(f"x {x[0]:.3f} -> {x[-1]:.3f} m, TCP speed max {v.max():.3f} m/s, reasons {sorted(reasons)}")
    assert v.max() <= PANDA.max_tcp_speed or "speed_limit" in reasons
    assert x.max() <= PANDA.workspace_upper[0] + 0.005, "the TCP left the workspace box"
    assert x[-1] - x[0] > 0.1, "the attractor did not walk"
    # the equilibrium ramp: each equilibrium the bridge sent is at most max_equilibrium_speed / rate from the one
    # before (its tick at the default --rate 100), although the attractor was always 7 cm ahead (a speed_limit
    # hold, which latches the last pose inside, would be a step back: none was measured)
    step = np.linalg.norm(np.diff(eq, axis=0), axis=1)
    print(f"equilibrium step max {1e3 * step.max():.3f} mm per command, {len(eq)} commands")
    assert len(eq) > 100
    if "speed_limit" not in reasons:
        assert step.max() <= PANDA.max_equilibrium_speed / 100.0 * (1 + 1e-6), step.max()


def test_speed_workspace_and_joint_holds(ports, tmp_path):
    text = resources.files("services.ros2_bridge").joinpath("profiles/human_friendly.json").read_text()
    profile = json.loads(text)
    profile["envelope"] = {"workspace_upper": [float(POS[0]) + 0.05, 0.855, 1.19]}
    path = tmp_path / "narrow.json"
    path.write_text(json.dumps(profile))
    arm, bridge, watcher, pol = rig(ports, str(path), 20.0)  # 20 N s/m: a person's arm damps the motion
    seen: dict = {}

    def mark() -> int:
        with watcher._lock:
            return len(watcher.status)

    def held(code: str, since: int) -> None:
        """Any plant_status from ``since`` on with reason ``code`` (a transient hold, such as a speed_limit that
        ends as the arm slows down, may be over before the test looks at the newest status)."""
        def found():
            with watcher._lock:
                return next((s["hold_reason"] for s in watcher.status[since:]
                             if s["hold_reason"].split(":", 1)[0] == code), None)
        seen[code] = wait_for(found, 30.0, f"hold reason {code!r}")

    def forwarding() -> None:
        wait_for(lambda: watcher.reason() == "", 30.0, "forwarding again")

    try:
        wait_reason(watcher, "not_resumed", 60.0)
        pol.resume()
        pol.make = lambda st: command(st, mode="kinesthetic", k=0.0)
        forwarding()
        t0 = arm.now()[0]
        since = mark()
        arm.push([0.0, 0.0, -30.0], 0.3)            # 30 N / 20 N s/m: 1.5 m/s without the hold
        held("speed_limit", since)
        t_sp = arm.between(t0, t0 + 1.0)
        forwarding()
        since = mark()
        arm.push([8.0, 0.0, 0.0], 1.0)              # 0.4 m/s out of the narrowed box
        held("workspace", since)
        forwarding()
        q = Q.copy()
        # a quarter of the margin from the limit: inside the band too (half the margin), so the hold stands until
        # the arm is back (at half the margin it would end on the next command, in the band: guard's hysteresis)
        q[0] = PANDA.joint_upper[0] - 0.25 * PANDA.joint_margin
        since = mark()
        arm.set_joints(q=q)
        held("joint_limit", since)
        arm.set_joints(q=Q)
        forwarding()
        dq = np.zeros(7)
        dq[5] = 0.81 * PANDA.joint_speed_limits[5]
        since = mark()
        arm.set_joints(dq=dq)
        held("joint_limit", since)
        arm.set_joints(dq=np.zeros(7))
        forwarding()
        box_log = arm.between(t0, arm.now()[0])
    finally:
        close(arm, bridge, watcher, pol)
    _, v = speeds(t_sp)
    x = max(e[1][0] for e in box_log)
    print(f"speed peak {v.max():.3f} m/s; x peak {x:.3f} m for a box edge at {POS[0] + 0.05:.3f} m; {seen}")
    assert v.max() < 1.0, "the speed hold came too late"
    assert x < POS[0] + 0.05 + 8.0 / 50.0, "the workspace hold did not hold"
    assert "joint 1" in seen["joint_limit"] or "joint 6" in seen["joint_limit"]
