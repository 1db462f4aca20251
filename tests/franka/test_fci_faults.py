"""Faults, against franky-sim through libfranka: a killed policy, a stream of bad commands, a killed backend.

Robot time is the ``t`` of the backend's messages (libfranka's ``RobotState.time``); the status counters
``last_command_t`` (robot time at which the newest valid command arrived) and ``hold_entered_t`` (robot
time of the torque-loop cycle in which the hold began) time the reaction.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np

from tests.services.messages import HANDLER_RULES

from .conftest import ROOT, Mesh, Proc, Watcher, backend_proc, wait_for

STIFFNESS = 800.0


def held_displacement(watch: Watcher, t_from: float, span: float, timeout: float) -> tuple[float, list[dict]]:
    """Largest TCP distance [m] from its position at ``t_from`` over ``span`` s of robot time."""
    watch.wait_robot_time(t_from + span, timeout)
    states = [s for s in watch.since(t_from) if s["t"] <= t_from + span]
    pos = np.array([s["tcp_pos"] for s in states])
    return float(np.linalg.norm(pos - pos[0], axis=1).max()), states


def test_policy_killed_the_arm_holds_within_50_ms_of_robot_time_and_stays_put(fr3, tmp_path):
    mesh = Mesh(3)
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend.log")
    watch = Watcher(mesh.options(2))
    from services.session import session_argv

    policy = Proc([str(ROOT / "tests" / "franka" / "policy_stub.py"), "0.0", "0.0", "0.0", str(STIFFNESS),
                   *session_argv(mesh.options(1))], tmp_path / "policy.log")
    try:
        wait_for(watch.latest, 240.0, "a state from the franka backend")
        watch.resume()
        on = wait_for(lambda: next((s for s in watch.since(0.0) if not s["safe_hold"]), None), 90.0,
                      "the backend forwarding the policy's commands")
        assert on["mode"] == "impedance"
        watch.wait_robot_time(on["t"] + 0.3, 60.0)
        policy.kill()
        st = wait_for(lambda: next((s for s in watch.status if s["safe_hold"] and s["counters"]["hold_entered_t"] > on["t"]),
                                  None), 60.0,
                      "a safe hold after the policy was killed")
        c = st["counters"]
        assert c["last_command_t"] > on["t"] and c["hold_entered_t"] >= c["last_command_t"]
        reaction = c["hold_entered_t"] - c["last_command_t"]
        print(f"hold {1e3 * reaction:.1f} ms of robot time after the last command ({st['hold_reason']})")
        # the watchdog holds on the first torque-loop cycle whose robot time is more than 50 ms past the last
        # command, so up to one cycle later: 1 ms, or libfranka's longer period when franky-sim fell behind
        assert reaction <= 0.050 + 1e-3 * c["worst_period_ms"] + 1e-9, st
        assert st["hold_reason"].startswith(("policy_lost", "command_timeout")), st["hold_reason"]
        moved, states = held_displacement(watch, c["hold_entered_t"], 1.0, 90.0)
        assert all(s["safe_hold"] for s in states)
        assert moved < 1e-3, f"the held arm moved {1e3 * moved:.2f} mm"
        # its token gone: the same hold and counter as on the simulator and the ROS 2 bridge (one handler)
        code, counter = HANDLER_RULES["policy stopped"]
        lost = wait_for(lambda: next((s for s in reversed(watch.status) if s["hold_reason"].startswith(code)), None),
                        60.0, "a policy_lost status")
        assert lost["safe_hold"] and lost["counters"][counter] == 1
    finally:
        policy.stop()
        watch.close()
        rc = backend.stop()
    assert rc == 0, backend.text()[-3000:]


def bad_commands(n_each: int) -> list[bytes]:
    """Malformed ``impedance`` payloads: NaN, inf, wrong shapes, negative stiffness, unknown mode, garbage."""
    good = {"v": 1, "seq": 0, "t": 0.0, "state_seq": 0, "mode": "impedance", "attractor": [0.5, 0.0, 0.5],
            "attractor_quat": None, "stiffness": [500.0] * 3, "nullspace_q": None, "nullspace_stiffness": 0.0}
    nan, inf = float("nan"), float("inf")
    variants = [
        {**good, "attractor": [nan, 0.0, 0.5]},
        {**good, "stiffness": [500.0, nan, 500.0]},
        {**good, "attractor_quat": [1.0, nan, 0.0, 0.0]},
        {**good, "nullspace_q": [0.0] * 6 + [inf]},
        {**good, "nullspace_stiffness": nan},
        {**good, "attractor": [0.5, 0.0]},
        {**good, "stiffness": [-1.0, 0.0, 0.0]},
        {**good, "mode": "fly"},
    ]
    payloads = [msgpack.packb(v) for v in variants] + [b"\xc1\x00garbage", b""]
    return payloads * n_each


def test_malformed_and_nan_commands_never_reach_the_torque_loop(fr3, tmp_path):
    mesh = Mesh(2)
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend.log")
    watch = Watcher(mesh.options(1), name="policy")
    try:
        first = wait_for(watch.latest, 240.0, "a state from the franka backend")
        watch.resume()  # released, so that only the commands' own faults can hold the arm
        payloads = bad_commands(5)
        pub = watch.node.session.declare_publisher(watch.keys.cmd_impedance)
        for p in payloads:
            pub.put(p)
        st = wait_for(lambda: next((s for s in reversed(watch.status)
                                    if s["counters"]["commands_invalid"] >= len(payloads)), None), 60.0,
                      "every bad command counted")
        c = st["counters"]
        code, counter = HANDLER_RULES["NaN attractor"]  # as on the simulator and the ROS 2 bridge (one handler)
        assert c[counter] == len(payloads) and c["commands"] == 0
        assert c["commands_forwarded"] == 0 and c["nonfinite_torques"] == 0
        assert st["safe_hold"]
        assert any(s["hold_reason"].startswith(code) for s in watch.status)
        moved, states = held_displacement(watch, first["t"], 1.0, 90.0)
        assert all(s["safe_hold"] for s in states)
        assert moved < 1e-3, f"the held arm moved {1e3 * moved:.2f} mm"
        pub.undeclare()
    finally:
        watch.close()
        rc = backend.stop()
    assert rc == 0, backend.text()[-3000:]


def test_backend_killed_the_simulator_survives_and_a_new_backend_reconnects_in_hold(fr3, tmp_path):
    mesh = Mesh(2)
    watch = Watcher(mesh.options(1))
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend1.log")
    try:
        first = wait_for(watch.latest, 240.0, "a state from the first backend")
        watch.wait_robot_time(first["t"] + 0.2, 60.0)
        backend.kill()
        assert backend.proc.returncode == -9
        pos_killed = np.asarray(watch.latest()["tcp_pos"])
        assert fr3.alive()
        n = len(watch.states)
        backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend2.log")
        again = wait_for(lambda: watch.states[n:] and watch.states[-1], 240.0, "a state from the restarted backend")
        assert again["safe_hold"] and again["mode"] == "hold" and again["hold_reason"].startswith("not_resumed")
        # the arm is where the killed backend left it (franky-sim holds the joints while nobody is connected)
        assert np.linalg.norm(np.asarray(again["tcp_pos"]) - pos_killed) < 2e-3
        st = wait_for(lambda: next((s for s in watch.status[::-1] if s["counters"]["cycles"] > 50
                                    and s["t"] >= again["t"]), None), 60.0, "status of the new backend")
        assert st["counters"]["connected"] is True and math.isclose(st["counters"]["robot_errors"], 0)
    finally:
        watch.close()
        rc = backend.stop()
    assert rc == 0, backend.text()[-3000:]
    assert fr3.alive()


def test_a_killed_simulator_is_reported_as_the_cause_not_as_no_state_yet(tmp_path):
    """During an outage the status names the robot error (``plant_fault: robot_error: network: ...``), not
    ``no_state: no robot state received yet``; the backend stays up and keeps trying to reconnect."""
    from .conftest import Fr3Sim

    sim = Fr3Sim()
    mesh = Mesh(2)
    backend = backend_proc(mesh, 0, sim.host, tmp_path / "backend.log")
    watch = Watcher(mesh.options(1))
    try:
        wait_for(watch.latest, 240.0, "a state from the franka backend")
        n = len(watch.status)
        sim.proc.kill()  # the simulator's own handle
        sim.proc.wait(timeout=10)
        st = wait_for(lambda: next((s for s in watch.status[n:] if s["hold_reason"].startswith("plant_fault")), None),
                      60.0, "the outage in plant_status")
        assert "robot_error" in st["hold_reason"] and st["safe_hold"]
        wait_for(lambda: len(watch.status) >= n + 30, 60.0, "more statuses during the outage")
        later = watch.status[n:]
        first = later.index(st)
        assert not any(s["hold_reason"].startswith("no_state") for s in later[first:]), \
            [s["hold_reason"] for s in later[first:]][:5]
        assert backend.proc.poll() is None
    finally:
        watch.close()
        rc = backend.stop()
        sim.close()
    assert rc == 0, backend.text()[-3000:]
