"""Corrections from a SpaceNavigator (either backend) change the policy exactly as a scripted teacher's do.

Real processes on 127.0.0.1: the policy server executing a saved model, and the device teleop service
reading a FIFO standing in for /dev/hidrawN or a fake spacenavd. The test publishes a fixed robot
state, records the feedback the device service puts on the wire, and compares the model the policy
saved at shutdown with (a) the same corrections applied to the model by the library and (b) what a
second policy server learns from the same increments sent with source "scripted".
"""

import signal
import threading
import time

import numpy as np
import pytest

from ilosa import Policy

from .messages import VALID
from .procs import Inbox, Mesh, wait_alive
from .test_device_teleop import FifoDevice, SpnavDevice

X0 = np.array([0.45, -0.1, 0.25])  # the first point of the conftest model's demonstration


def publish_states(node, stop, clock=None):
    """The robot state at X0 every 10 ms; ``clock[0]`` is the robot time [s] of the newest one sent."""
    port = node.sender(node.keys.state, "state")
    msg = {k: v for k, v in VALID["state"].items() if k != "seq"}
    msg.update(tcp_pos=X0.tolist(), clock="realtime", mode="impedance")
    t = 0.0
    while not stop.is_set():
        port.send({**msg, "t": t})
        if clock is not None:
            clock[0] = t
        t += 0.01
        stop.wait(0.01)


def run_policy_with(model_file, out, feed, tmp_path, name, processes=2):
    """Start a policy server on ``model_file``; ``feed(mesh, node)`` sends corrections; returns the saved model.

    ``processes``: how many service processes will join (no endpoint is left that nobody listens on).
    """
    mesh = Mesh(processes)
    stop = threading.Event()
    try:
        policy = mesh.start(0, "services.policy.server", "--clock", "realtime", "--load", str(model_file),
                            "--execute", "--model", str(out), log=tmp_path / f"policy_{name}.log")
        with mesh.node() as node:
            status = Inbox()
            node.subscribe(node.keys.policy_status, "policy_status", status)
            clock = [0.0]
            publisher = threading.Thread(target=publish_states, args=(node, stop, clock), daemon=True)
            publisher.start()
            wait_alive(node, ["policy"])
            status.wait_for(lambda k, m: m["mode"] == "executing", timeout=60)
            n = feed(mesh, node, clock)
            assert n > 0
            status.wait_for(lambda k, m: m["n_corrections"] >= n, timeout=60, start=len(status.snapshot()))
            _, last = status.snapshot()[-1]
            assert last["counters"]["feedback_dropped_stale"] == 0
            assert "feedback_ahead" not in last["counters"] and "feedback_replayed" not in last["counters"], last
            stop.set()
            publisher.join(timeout=10)
            policy.send_signal(signal.SIGINT)
            policy.wait(timeout=60)
        return Policy.load(out), n
    finally:
        stop.set()
        mesh.stop()


@pytest.mark.parametrize("device_cls", [FifoDevice, SpnavDevice], ids=["hidraw", "spacenavd"])
def test_device_and_scripted_corrections_teach_the_same_policy(device_cls, model_file, tmp_path):
    sent: list[np.ndarray] = []

    def from_device(mesh, node, clock):
        device = device_cls(tmp_path)
        device.create()
        fb = Inbox()
        node.subscribe(node.keys.teleop_feedback, "feedback", fb)
        mesh.start(1, "services.device_teleop", "--device", device.spec, "--retry", "0.02",
                   log=tmp_path / "teleop.log")
        wait_alive(node, ["teleop"])
        # a person pushes once the teleop stamps the robot's time: before its first state it stamps its own
        # monotonic clock, which the policy refuses (feedback_ahead), as it would on a real arm
        fb.wait_for(lambda k, m: m["t"] <= clock[0] + 0.5, timeout=60)
        device.attach()
        device.motion((0, -175, -100, 0, 0, 0))  # push away and lift, half deflection
        time.sleep(0.4)
        device.motion((0, 0, 0, 0, 0, 0))
        start = len(fb.snapshot())
        fb.wait_for(lambda k, m: not np.any(m["translation"]), timeout=5, start=start)
        time.sleep(0.2)
        device.unplug()
        for _, m in fb.snapshot():
            if np.any(m["translation"]):
                assert m["source"] == "device"
                sent.append(np.asarray(m["translation"]))
        return len(sent)

    dev_policy, n = run_policy_with(model_file, tmp_path / "device.npz", from_device, tmp_path, "device")

    def scripted(mesh, node, _clock):
        port = node.sender(node.keys.teleop_feedback, "feedback", block=True)
        for inc in sent:
            port.send({"t": 0.0, "state_seq": -1, "translation": inc.tolist(), "rotation": [0.0, 0.0, 0.0],
                       "source": "scripted", "buttons_seq": -1})
            time.sleep(0.05)
        return len(sent)

    scr_policy, _ = run_policy_with(model_file, tmp_path / "scripted.npz", scripted, tmp_path, "scripted",
                                    processes=1)

    oracle = Policy.load(model_file)
    for inc in sent:
        oracle.correct(X0, inc)
    grid = X0 + np.random.default_rng(0).uniform(-0.1, 0.1, size=(50, 3))
    for p in (dev_policy, scr_policy):
        assert p.n_corrections == oracle.n_corrections == n
        a, b = p.query_batch(grid), oracle.query_batch(grid)
        np.testing.assert_allclose(a.attractor, b.attractor, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.stiffness, b.stiffness, rtol=0, atol=1e-9)
    assert np.linalg.norm(dev_policy.query(X0).attractor - Policy.load(model_file).query(X0).attractor) > 1e-3
