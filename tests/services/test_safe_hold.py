"""Killing the policy puts the plant in safe hold within the timeout; a restarted policy resumes it.

Real processes on 127.0.0.1: the plant (realtime clock, free scene) and the policy server executing a saved
model. The test's own session watches the robot state.
"""

import signal
import time

import numpy as np

from .procs import Inbox, Mesh, wait_alive

TIMEOUT_S = 0.05


def test_policy_death_gives_safe_hold_and_restart_resumes(model_file, tmp_path):
    mesh = Mesh(2)
    try:
        mesh.start(0, "services.plant", "--scene", "free", "--clock", "realtime",
                   "--cmd-timeout", str(TIMEOUT_S), log=tmp_path / "plant.log")
        policy_args = ("services.policy.server", "--clock", "realtime", "--load", str(model_file), "--execute")
        policy = mesh.start(1, *policy_args, log=tmp_path / "policy.log")
        with mesh.node() as node:
            states = Inbox()
            node.subscribe(node.keys.state, "state", states)
            events = Inbox()
            node.subscribe(node.keys.events("plant"), "event", events)
            wait_alive(node, ["plant", "policy"])
            states.wait_for(lambda k, m: not m["safe_hold"], timeout=30)
            n_before = len(states.snapshot())
            policy.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            _, held = states.wait_for(lambda k, m: m["safe_hold"], timeout=5, start=n_before)
            latency = time.monotonic() - killed
            assert "policy" in held["hold_reason"] or "no command" in held["hold_reason"]
            assert held["mode"] == "hold"
            # robot time from the last commanded state to the first held one
            seq = [m for _, m in states.snapshot()]
            i = next(j for j, m in enumerate(seq) if j >= n_before and m["safe_hold"])
            last_ok = max(m["t"] for m in seq[:i] if not m["safe_hold"])
            assert held["t"] - last_ok <= TIMEOUT_S + 0.03, (held["t"] - last_ok, latency)
            events.wait_for(lambda k, m: m["name"] == "safe_hold_entered", timeout=5)
            # the arm stays put while held
            time.sleep(0.5)
            held_now = [m for _, m in states.snapshot()][-1]
            assert held_now["safe_hold"]
            assert np.linalg.norm(held_now["tcp_pos"] - held["tcp_pos"]) < 0.01
            # a restarted policy with the saved model takes over again
            n_before = len(states.snapshot())
            mesh.start(1, *policy_args, log=tmp_path / "policy2.log")
            states.wait_for(lambda k, m: not m["safe_hold"], timeout=30, start=n_before)
    finally:
        mesh.stop()
