"""Every hold holds its pose on FCI: a 10 N push during each kind of hold, against franky-sim through libfranka.

Hold kinds: ``not_resumed`` (the start), the policy's own ``hold`` mode, ``command_timeout`` (the policy
falls silent), ``policy_lost`` (its liveliness token goes), and ``hold_only`` (a backend started with
``--hold-only``). Each gets a 10 N push on the hand for 0.5 s of robot time (the simulator's clock, read
from the simulator itself). Oracle: the hold's spring pulls the arm back to the pose the hold began at, so
1.5 s of robot time after the release the TCP is within 10 mm of it (a hold that re-centres on the
measured pose every tick leaves the arm where the push took it: 71-246 mm in the 2026-12-24 evaluation).
"""

from __future__ import annotations

import numpy as np

from services.session import Node

from .conftest import Mesh, Watcher, backend_proc, impedance, wait_for

PUSH = np.array([10.0, 0.0, 0.0])
PUSH_S, AFTER_S, TOL_M = 0.5, 1.5, 0.010


def sim_wait(fr3, t: float, timeout: float = 120.0) -> tuple[np.ndarray, float]:
    return wait_for(lambda: (lambda p, ts: (p, ts) if ts >= t else None)(*fr3.tcp()), timeout,
                    f"simulator time {t:.3f} s", step=0.05)


def push_and_measure(fr3) -> tuple[float, float, float]:
    """Push 10 N for 0.5 s of robot time; (push length [s], peak [m], distance 1.5 s after the release [m])."""
    p_hold, _ = fr3.tcp()
    fr3.force(PUSH)
    _, t_on = fr3.tcp()
    peak = 0.0
    while True:  # bounded by the simulator's clock (sim_wait raises after its timeout)
        p, ts = sim_wait(fr3, t_on)
        peak = max(peak, float(np.linalg.norm(p - p_hold)))
        if ts >= t_on + PUSH_S:
            break
        t_on_next = min(ts + 0.05, t_on + PUSH_S)
        sim_wait(fr3, t_on_next)
    fr3.force((0.0, 0.0, 0.0))
    p_off, t_off = fr3.tcp()
    peak = max(peak, float(np.linalg.norm(p_off - p_hold)))
    p_end, _ = sim_wait(fr3, t_off + AFTER_S)
    return t_off - t_on, peak, float(np.linalg.norm(p_end - p_hold))


def check(fr3, kind: str, results: dict) -> None:
    length, peak, end = push_and_measure(fr3)
    results[kind] = (round(length, 3), round(1e3 * peak, 1), round(1e3 * end, 1))
    assert PUSH_S <= length <= PUSH_S + 0.05, f"{kind}: push of {length:.3f} s"
    assert peak > 0.003, f"{kind}: the push moved the arm {1e3 * peak:.1f} mm only (did it push?)"
    assert end < TOL_M, f"{kind}: {1e3 * end:.1f} mm from the hold pose 1.5 s after the push, results {results}"


def answer(port, mode: str):
    """Answer each state from the ``policy`` node: ``mode`` at the measured pose, 600 N/m."""
    def make(st: dict) -> None:
        port.send(impedance(st, st["tcp_pos"], (600.0,) * 3, mode=mode))
    return make


def reason_is(watch: Watcher, code: str):
    s = watch.latest()
    return s if s is not None and s["hold_reason"].split(":", 1)[0] == code else None


def test_a_push_during_every_hold_comes_back_to_the_hold_pose(fr3, tmp_path):
    results: dict = {}
    mesh = Mesh(3)
    backend = backend_proc(mesh, 0, fr3.host, tmp_path / "backend.log")
    watch = Watcher(mesh.options(1))
    policy = Node("policy", mesh.options(2))
    cmd = policy.sender(watch.keys.cmd_impedance, "impedance")
    try:
        wait_for(lambda: reason_is(watch, "not_resumed"), 240.0, "the backend's start hold")
        check(fr3, "not_resumed", results)

        watch.make = answer(cmd, "hold")
        watch.resume()
        wait_for(lambda: (lambda s: s if s and s["hold_reason"] == "" and s["mode"] == "hold" else None)(
            watch.latest()), 60.0, "the policy's hold forwarded")
        check(fr3, "policy hold", results)

        watch.make = answer(cmd, "impedance")
        wait_for(lambda: (lambda s: s if s and s["mode"] == "impedance" else None)(watch.latest()), 60.0,
                 "impedance forwarded")
        watch.make = None
        wait_for(lambda: watch.latest() if watch.latest()["safe_hold"] else None, 60.0, "the command timeout")
        check(fr3, "command_timeout", results)

        watch.make = answer(cmd, "impedance")
        wait_for(lambda: (lambda s: s if s and not s["safe_hold"] else None)(watch.latest()), 60.0, "forwarding")
        watch.make = None
        policy.close()
        policy = None
        wait_for(lambda: reason_is(watch, "policy_lost") or reason_is(watch, "command_timeout"), 60.0,
                 "the hold after the policy left")
        check(fr3, "policy_lost", results)
    finally:
        watch.make = None
        if policy is not None:
            policy.close()
        watch.close()
        rc = backend.stop()
    assert rc == 0, backend.text()[-3000:]

    only = backend_proc(mesh, 0, fr3.host, tmp_path / "hold_only.log", "--hold-only")
    watch = Watcher(mesh.options(1))
    try:
        wait_for(lambda: reason_is(watch, "hold_only"), 240.0, "the --hold-only hold")
        check(fr3, "hold_only", results)
    finally:
        watch.close()
        rc = only.stop()
    print("push length [s], peak [mm], 1.5 s after [mm]:", results)
    assert rc == 0, only.text()[-3000:]
