"""``ilosa viz`` with a real third-party client: ``@foxglove/ws-protocol`` in Node (tests/viz/node/client.js).

Real processes on 127.0.0.1 (multicast off): the simulated plant, the policy server, ``ilosa viz``, and the Node
client. Waits are bounded in count and time; the arm's motion is judged in robot time (the state's ``t``).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from services.launcher import free_ports

from .foxglove_client import FoxgloveClient, connect, require_node
from .procs import Inbox, Mesh, wait_alive


def _drag(node, start: np.ndarray, goal: np.ndarray, stop: threading.Event, n: int = 150) -> None:
    """The teacher's hand pulls the TCP from ``start`` to ``goal`` (smooth step), then holds there."""
    hand = node.sender(node.keys.sim_hand, "hand")
    for i in range(n + 50):
        if stop.is_set():
            break
        s = min(i / n, 1.0)
        target = start + (goal - start) * (3 * s * s - 2 * s ** 3)
        hand.send({"t": 0.0, "state_seq": -1, "active": True, "target": target.tolist(), "stiffness": 1000.0,
                   "damping": 60.0, "action": "none"})
        time.sleep(0.02)
    hand.send({"t": 0.0, "state_seq": -1, "active": False, "target": goal.tolist(), "stiffness": 0.0,
               "damping": 0.0, "action": "none"})


def test_services_drive_a_session_and_teleop_reaches_the_policy(tmp_path):
    require_node()
    port = free_ports(1)[0]
    mesh = Mesh(3)
    client = None
    try:
        mesh.start(0, "services.plant", "--scene", "free", "--clock", "realtime", log=tmp_path / "plant.log")
        mesh.start(1, "services.policy.server", "--clock", "realtime", "--model", str(tmp_path / "model.npz"),
                   log=tmp_path / "policy.log")
        mesh.start(2, "services.foxglove.live", "--port", str(port), log=tmp_path / "viz.log")
        with mesh.node() as node:
            states, feedback, status = Inbox(), Inbox(), Inbox()
            node.subscribe(node.keys.state, "state", states)
            node.subscribe(node.keys.teleop_feedback, "feedback", feedback)
            node.subscribe(node.keys.policy_status, "policy_status", status)
            wait_alive(node, ["plant", "policy", "viz"], timeout=120)
            client = FoxgloveClient(f"ws://127.0.0.1:{port}")
            services = client.wait(lambda e: e["ev"] == "services")["services"]
            assert {"record", "train", "execute", "stop", "goal", "save", "reset_scene"} <= set(services)

            _, s0 = states.wait_for(lambda k, m: True, timeout=30)
            start = np.asarray(s0["tcp_pos"])
            goal = start + np.array([0.0, 0.12, -0.08])
            assert client.call("record")["mode"] == "recording"
            _drag(node, start, goal, threading.Event())
            assert client.call("stop")["ok"]
            reply = client.call("train", timeout=120)
            if not reply["ok"]:  # on a loaded machine training can outlast the policy's 30 s reply window,
                # or the live server's 60 s query (Zenoh's "Timeout"): the training goes on, the status says so
                assert "not handled within" in reply["error"] or "Timeout" in reply["error"], reply
                status.wait_for(lambda k, m: m["mode"] == "trained", timeout=300, start=0)
            # a client that connects now (after the recording) gets the demonstration when it subscribes
            late = FoxgloveClient(f"ws://127.0.0.1:{port}")
            try:
                late.wait(lambda e: e["ev"] == "advertise", timeout=60)
                late.send(op="subscribe", topics=["/viz/demos"], max=1)
                demos = late.collect("/viz/demos", 1, timeout=60)[0]
            finally:
                late.close()
            points = demos["entities"][0]["lines"][0]["points"]
            assert len(points) > 5 and abs(points[0]["x"] - start[0]) < 0.01
            assert client.call("reset_scene")["ok"]  # the plant's sim/ctl/reset, from Foxglove
            n = len(states.snapshot())
            _, back = states.wait_for(lambda k, m: np.linalg.norm(np.asarray(m["tcp_pos"]) - start) < 0.01,
                                      timeout=30, start=n)
            assert client.call("execute")["mode"] == "executing"
            t_exec = float(back["t"])
            n = len(states.snapshot())
            # the arm moves along the demonstration, judged in robot time
            _, moved = states.wait_for(
                lambda k, m: np.linalg.norm(np.asarray(m["tcp_pos"]) - start) > 0.05 or m["t"] > t_exec + 20,
                timeout=90, start=n)
            assert np.linalg.norm(np.asarray(moved["tcp_pos"]) - start) > 0.05, "the arm did not move"
            assert moved["mode"] == "impedance"

            # Foxglove's Teleop panel: a geometry_msgs/Twist client channel becomes device feedback
            _, st = status.wait_for(lambda k, m: m["mode"] == "executing", timeout=30)
            before = st["n_corrections"]
            client.send(op="advertise", topic="/cmd_vel", schemaName="geometry_msgs/Twist")
            client.wait(lambda e: e["ev"] == "advertised")
            nf = len(feedback.snapshot())
            client.send(op="publish", topic="/cmd_vel", json={"linear": {"x": 1.0, "y": 0.0, "z": 0.0},
                                                               "angular": {"x": 0.0, "y": 0.0, "z": 0.0}})
            _, fb = feedback.wait_for(lambda k, m: m["source"] == "device", timeout=30, start=nf)
            np.testing.assert_allclose(fb["translation"], [0.04, 0.0, 0.0])  # MappingConfig.translation_scale
            from services.foxglove.layout import TELEOP_DEFLECTION  # what the shipped layout's buttons send
            time.sleep(0.2)  # past the 20 messages/s limit
            nf2 = len(feedback.snapshot())
            client.send(op="publish", topic="/cmd_vel", json={"linear": {"x": 0.0, "y": 0.0, "z": -TELEOP_DEFLECTION},
                                                               "angular": {"x": 0.0, "y": 0.0, "z": 0.0}})
            _, fb2 = feedback.wait_for(lambda k, m: m["source"] == "device" and m["translation"][2] != 0.0,
                                       timeout=30, start=nf2)
            np.testing.assert_allclose(fb2["translation"], [0.0, 0.0, -0.004])  # 4 mm a button message
            status.wait_for(lambda k, m: m["n_corrections"] > before, timeout=30, start=len(status.snapshot()))

            # malformed client messages are counted and dropped; a burst is rate-limited, never queued
            client.send(op="advertise", topic="/other", schemaName="std_msgs/String")
            client.wait(lambda e: e["ev"] == "advertised" and e["topic"] == "/other")
            bad = [("/cmd_vel", {"raw": "not json"}), ("/cmd_vel", {"json": {"linear": {"x": "fast"}}}),
                   ("/cmd_vel", {"json": {"linear": [1, 2, 3]}}), ("/cmd_vel", {"raw": '{"linear": {"x": NaN}}'}),
                   ("/other", {"json": {"data": "hi"}})]
            for topic, body in bad:
                client.send(op="publish", topic=topic, **body)
            burst = 30
            for _ in range(burst):
                client.send(op="publish", topic="/cmd_vel", json={"linear": {"x": 0.0, "y": 1.0, "z": 0.0}})
            params = {}
            for _ in range(100):  # until the server has seen all of them
                params = client.parameters()
                if params["viz.malformed_client"] + params["viz.rate_limited"] + params["viz.teleop_sent"] \
                        >= len(bad) + burst + 2:
                    break
                time.sleep(0.05)
            assert params["viz.malformed_client"] == len(bad)
            assert params["viz.teleop_sent"] + params["viz.rate_limited"] == burst + 2
            assert params["viz.rate_limited"] > 0
            assert params["policy.mode"] == "executing" and params["policy.n_points"] > 0
            assert "policy.config.k_max" in params
            # what would need retraining is read-only; an execution-only setting reaches the policy
            client.send(op="setParameters", parameters=[{"name": "policy.config.k_max", "value": 1.0}])
            assert client.parameters(["policy.config.k_max"])["policy.config.k_max"] == params["policy.config.k_max"]
            told = client.wait(lambda e: e["ev"] == "status", timeout=30)  # said to the client, not only logged
            assert "policy.config.k_max is read-only" in told["message"] and told["level"] == 1  # warning
            events = Inbox()
            node.subscribe(node.keys.events("policy"), "event", events)
            time.sleep(0.5)
            client.send(op="setParameters", parameters=[{"name": "policy.config.max_stabilising_force", "value": 4.5}])
            _, ev = events.wait_for(lambda k, m: m["name"] == "policy_configured", timeout=30)
            assert ev["detail"]["max_stabilising_force"] == 4.5
            assert client.parameters()["policy.config.max_stabilising_force"] == 4.5
            time.sleep(0.5)  # let the last accepted feedback reach the inbox
            device = [m for _k, m in feedback.snapshot()[nf:] if m["source"] == "device"]
            assert len(device) == params["viz.teleop_sent"]
    finally:
        if client is not None:
            client.close()
        mesh.stop()


@pytest.mark.slow
def test_node_client_sees_the_3d_scene_of_a_lockstep_demo(tmp_path):
    """``ilosa demo --live``: the client subscribes to the 3D and log channels and decodes them (protobuf)."""
    require_node()
    port = free_ports(1)[0]
    demo = subprocess.Popen([sys.executable, "-m", "services.cli", "demo", "--out", str(tmp_path / "demo"),
                             "--live", str(port)], stdout=subprocess.DEVNULL,
                            stderr=open(tmp_path / "demo.log", "w"))
    client = None
    try:
        client = connect(f"ws://127.0.0.1:{port}")  # the server comes up with the session's other services
        client.send(op="subscribe", topics=["/viz/tf", "/viz/robot", "/viz/command", "/viz/log"], max=3)
        tf = client.collect("/viz/tf", 3, timeout=120)
        robot = client.collect("/viz/robot", 1, timeout=120)
        command = client.collect("/viz/command", 3, timeout=120)
        logs = client.collect("/viz/log", 3, timeout=300)
    finally:
        if client is not None:
            client.close()
        try:
            demo.wait(timeout=600)
        except subprocess.TimeoutExpired:
            demo.kill()
            demo.wait(timeout=10)
    children = {t["child_frame_id"]: t for t in tf[-1]["transforms"]}
    assert {f"panda_link{i}" for i in range(8)} | {"panda_hand", "panda_tcp"} <= set(children)
    assert children["panda_link1"]["parent_frame_id"] == "panda_link0"
    for t in tf[-1]["transforms"]:
        q = t["rotation"]
        assert abs(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 - 1.0) < 1e-9
    entities = robot[0]["entities"]
    assert sum(len(e["cylinders"]) for e in entities) >= 7 and all(e["frame_locked"] for e in entities)
    assert all(c["entities"][0]["id"] == "command" for c in command)
    assert all(m["message"] and m["level"] in ("INFO", "WARNING") for m in logs)
    assert demo.returncode == 0


def test_a_viz_started_after_the_policy_loaded_its_model_shows_its_demonstrations(model_file, tmp_path):
    """``ilosa up --load``: the policy loads before viz listens; viz asks it which file and shows the demonstrations
    kept beside it to a client that subscribes later."""
    import shutil

    from ilosa import PolicyConfig
    from services.policy.demos import Demonstration, demos_path_for, save_demos

    require_node()
    model = tmp_path / "m.npz"
    shutil.copyfile(model_file, model)
    x = np.linspace([0.45, -0.1, 0.25], [0.5, 0.1, 0.35], 20)
    save_demos(demos_path_for(model), [Demonstration(t=np.arange(20) * 0.1, x=x, q=np.zeros((20, 7)))],
               PolicyConfig(), 0)
    port = free_ports(1)[0]
    mesh = Mesh(2)
    client = None
    try:
        mesh.start(0, "services.policy.server", "--clock", "realtime", "--load", str(model), "--no-journal",
                   log=tmp_path / "policy.log")
        with mesh.node() as node:
            wait_alive(node, ["policy"], timeout=120)
            mesh.start(1, "services.foxglove.live", "--port", str(port), log=tmp_path / "viz.log")
            client = connect(f"ws://127.0.0.1:{port}")
            client.send(op="subscribe", topics=["/viz/demos"], max=1)
            demos = None
            for _ in range(20):  # until viz has heard from the policy (bounded)
                try:
                    demos = client.collect("/viz/demos", 1, timeout=5)[0]
                    break
                except AssertionError:
                    client.send(op="subscribe", topics=["/viz/demos"], max=1)
            assert demos is not None, (tmp_path / "viz.log").read_text()[-2000:]
            points = demos["entities"][0]["lines"][0]["points"]
            np.testing.assert_allclose([[p["x"], p["y"], p["z"]] for p in points], x)
    finally:
        if client is not None:
            client.close()
        mesh.stop()
