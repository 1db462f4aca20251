"""Foxglove shows the hand: the pick scene's fingers at their measured width and the commanded one (issue #30).

A simulated pick scene (``SimPlant("pick")``) closes its hand under a real ``impedance`` command; its states and
commands go through the logger's recorder (``McapRecorder``) into an MCAP file. Oracles: MuJoCo's own world
positions of the two finger pads (``geom_xpos`` of the compiled model at the recorded joint positions) for where
the drawn boxes must be, and ``mcap_protobuf.decoder`` (mcap-protobuf-support, which rebuilds the message classes
from the descriptors embedded in the file) for what ``/viz/gripper`` carries. Live, ``ilosa viz`` serves the same entity to the
third-party client ``@foxglove/ws-protocol`` in Node (tests/viz/node/client.js).
"""

from __future__ import annotations

import json

import mujoco
import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from services.foxglove.logger import McapRecorder
from services.foxglove.scene import TCP_FRAME, link_poses
from services.keys import Keys
from sim_bridge import SimPlant
from sim_bridge.gripper import MAX_WIDTH, PAD_HALF


def _command(reading: dict, **gripper) -> dict:
    """An impedance command holding the TCP where it is, with the hand's fields ``gripper``."""
    return {"t": reading["t"], "state_seq": -1, "mode": "impedance", "attractor": list(map(float, reading["tcp_pos"])),
            "attractor_quat": None, "stiffness": [800.0, 800.0, 800.0], "nullspace_q": None,
            "nullspace_stiffness": 0.0, "if_quiet": None, **gripper}


def test_the_recorded_scene_draws_the_pick_scenes_fingers_where_mujoco_has_them(tmp_path):
    plant = SimPlant("pick")
    model = plant.sim.model
    pads = [model.geom(f"finger_{side}_pad").id for side in ("left", "right")]
    np.testing.assert_allclose(model.geom_size[pads[0]], PAD_HALF)  # the boxes drawn are the simulator's pads
    k = Keys("panda")
    out = tmp_path / "pick.mcap"
    rec = McapRecorder(out)
    mirror = mujoco.MjData(model)
    truth: dict[int, tuple[dict, np.ndarray]] = {}  # log time [ns] -> (state, the pads' world centres (2, 3))
    commands = [(0.0, {"gripper_width": 0.03, "gripper_grasp": False}), (1.2, {"gripper_width": 0.0,
                                                                               "gripper_grasp": True})]
    try:
        for i in range(160):  # 1.6 s of robot time in 10 ms periods: close to 3 cm, then grasp (nothing to hold)
            reading = plant.reading()
            if commands and reading["t"] >= commands[0][0] - 1e-9:
                cmd = _command(reading, **commands.pop(0)[1])
                assert plant.command(cmd)
                rec.write(k.cmd_impedance, "impedance", cmd, int(round(reading["t"] * 1e9)))
            ns = int(round(reading["t"] * 1e9)) + 1
            mirror.qpos[:], mirror.qvel[:] = plant.sim.data.qpos, plant.sim.data.qvel
            mujoco.mj_kinematics(model, mirror)
            state = {**reading, "v": 1, "seq": i}
            truth[ns] = (state, mirror.geom_xpos[pads].copy())
            rec.write(k.state, "state", state, ns)
            plant.advance(0.01)
    finally:
        rec.close()

    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        drawn = [(m.log_time, proto) for _s, _c, m, proto in reader.iter_decoded_messages(topics=["/viz/gripper"])]
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
        schemas = {c.topic: json.loads(summary.schemas[c.schema_id].data) for c in summary.channels.values()
                   if c.message_encoding == "json"}
    # the wire's channels declare the hand's fields, so Foxglove's panels offer them
    assert "gripper_width" in schemas[k.state]["properties"]
    assert {"gripper_width", "gripper_grasp"} <= set(schemas[k.cmd_impedance]["properties"])

    assert len(drawn) >= 12  # the scene's rate, 10 Hz of robot time
    widths, labels = [], []
    for log_time, proto in drawn:
        (e,) = proto.entities
        assert e.frame_id == TCP_FRAME and e.frame_locked
        state, pads_world = truth[log_time]
        w = state["gripper_width"]
        tcp = link_poses(np.asarray(state["q"]))[TCP_FRAME]
        measured = [c for c in e.cubes if c.color.a == 1.0]
        assert len(measured) == 2
        for cube, oracle in zip(measured, pads_world):
            local = np.array([cube.pose.position.x, cube.pose.position.y, cube.pose.position.z, 1.0])
            # a soft joint limit lets a finger pass the stroke by a few µm, which the state's width is clipped to
            np.testing.assert_allclose((tcp @ local)[:3], oracle, atol=2e-5)
            np.testing.assert_allclose([cube.size.x, cube.size.y, cube.size.z], 2 * np.asarray(PAD_HALF))
        target = [c for c in e.cubes if c.color.a < 1.0]
        grasping = state["t"] >= 1.2 - 1e-9
        if grasping:
            assert not target and e.texts[0].text == f"hand {1000 * w:.1f} mm → grasp"
        else:  # the commanded 3 cm as translucent pads
            assert sorted(c.pose.position.y for c in target) == [-(0.015 + PAD_HALF[1]), 0.015 + PAD_HALF[1]]
            assert e.texts[0].text == f"hand {1000 * w:.1f} mm → 30.0 mm"
        widths.append(w)
        labels.append(e.texts[0].text)
    # the hand was seen open, closing to 3 cm (0.1 m/s, 0.5 s) and then closing on nothing
    assert widths[0] == MAX_WIDTH and min(abs(w - 0.03) for w in widths) < 1e-3 and widths[-1] < 0.02
    assert len(set(labels)) >= 5


def test_a_scene_without_a_hand_draws_no_gripper():
    import foxglove

    from services.foxglove.scene import SceneBuilder

    plant = SimPlant("unplug")
    builder = SceneBuilder(foxglove.Context(), None)
    sent = []

    class Channel:  # stands in for /viz/gripper: what would be sent on it
        def log(self, message, log_time):  # noqa: ARG002
            sent.append(message)

    builder.gripper = Channel()
    for i in range(5):
        builder.feed("ilosa/panda/state", "state", {**plant.reading(), "seq": i}, i + 1)
        plant.advance(0.1)
    assert builder.published > 0 and not sent


def test_a_live_foxglove_client_sees_the_hand_at_the_width_on_the_wire(tmp_path):
    """``ilosa viz`` with the third-party client (``@foxglove/ws-protocol`` in Node): states carrying a width and a
    command carrying a target, fed on the wire, give ``/viz/gripper`` pads at that width and the target's."""
    import threading

    from services.launcher import free_ports

    from .foxglove_client import connect, require_node
    from .messages import VALID
    from .procs import Mesh, wait_alive

    require_node()
    port = free_ports(1)[0]
    mesh = Mesh(1)
    stop = threading.Event()
    client = None

    def feed(node):
        state = node.sender(node.keys.state, "state")
        command = node.sender(node.keys.cmd_impedance, "impedance")
        msg = {k: v for k, v in VALID["state"].items() if k != "seq"}
        imp = {k: v for k, v in VALID["impedance"].items() if k != "seq"}
        for i in range(3000):  # at most 60 s
            if stop.is_set():
                break
            if i % 10 == 0:
                command.send({**imp, "t": 0.05 * i, "gripper_width": 0.02, "gripper_grasp": False})
            state.send({**msg, "t": 0.05 * i, "clock": "realtime", "scene": "pick", "gripper_width": 0.05})
            stop.wait(0.02)

    try:
        mesh.start(0, "services.foxglove.live", "--port", str(port), log=tmp_path / "viz.log")
        with mesh.node() as node:
            wait_alive(node, ["viz"], timeout=120)
            client = connect(f"ws://127.0.0.1:{port}")
            feeder = threading.Thread(target=feed, args=(node,), daemon=True)
            feeder.start()
            try:
                client.send(op="subscribe", topics=["/viz/gripper"], max=40)
                drawn = client.collect("/viz/gripper", 40, timeout=120)
            finally:  # the node's publishers end with it: the feeder stops first
                stop.set()
                feeder.join(timeout=30)
    finally:
        stop.set()
        if client is not None:
            client.close()
        mesh.stop()
    y = 0.025 + PAD_HALF[1]
    for m in drawn:
        (e,) = m["entities"]
        assert e["frame_id"] == TCP_FRAME and e["frame_locked"]
        measured = [c for c in e["cubes"] if c["color"]["a"] == 1.0]
        assert sorted(c["pose"]["position"]["y"] for c in measured) == [-y, y]
    last = drawn[-1]["entities"][0]
    target = sorted(c["pose"]["position"]["y"] for c in last["cubes"] if c["color"]["a"] < 1.0)
    np.testing.assert_allclose(target, [-(0.01 + PAD_HALF[1]), 0.01 + PAD_HALF[1]], rtol=1e-12)
    assert last["texts"][0]["text"] == "hand 50.0 mm → 20.0 mm"
