"""The viz scene agrees with the simulator, and its messages decode with a third-party decoder.

Oracles: MuJoCo's own body and site poses (``xpos``/``xmat``) of the compiled unplug scene for the transform
tree, and ``mcap_protobuf.decoder`` (mcap-protobuf-support, which rebuilds the message classes from the
FileDescriptorSet embedded in the file) for what the Foxglove channels carry.
"""

from __future__ import annotations

import json
import re

import mujoco
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from services.foxglove.scene import HAND_FRAME, LINK_FRAMES, TCP_FRAME, link_poses, relative_transforms, robot_primitives
from sim_bridge.config import SimConfig
from ilosa.orientation import quat_to_mat
from sim_bridge.kinematics import JOINT_LOWER, JOINT_UPPER
from sim_bridge.model import build_model
from sim_bridge.scenes import make_scene


@pytest.fixture(scope="module")
def sim():
    config = SimConfig()
    model, handles = build_model(make_scene("unplug", config), config)
    return model, mujoco.MjData(model), handles


def _configurations(n: int = 25) -> np.ndarray:
    rng = np.random.default_rng(7)
    return np.vstack([np.zeros(7).clip(JOINT_LOWER, JOINT_UPPER), JOINT_LOWER, JOINT_UPPER,
                      rng.uniform(JOINT_LOWER, JOINT_UPPER, size=(n, 7))])


def test_every_link_pose_equals_mujoco(sim):
    model, data, h = sim
    names = {**{f: f"link{i}" for i, f in enumerate(LINK_FRAMES)}, HAND_FRAME: "hand"}
    for q in _configurations():
        data.qpos[:] = 0.0
        data.qpos[h.qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        poses = link_poses(q)
        for frame, body in names.items():
            b = model.body(body).id
            np.testing.assert_allclose(poses[frame][:3, 3], data.xpos[b], atol=1e-9, err_msg=frame)
            np.testing.assert_allclose(poses[frame][:3, :3], data.xmat[b].reshape(3, 3), atol=1e-9, err_msg=frame)
        site = model.site("tcp").id
        np.testing.assert_allclose(poses[TCP_FRAME][:3, 3], data.site_xpos[site], atol=1e-9)
        np.testing.assert_allclose(poses[TCP_FRAME][:3, :3], data.site_xmat[site].reshape(3, 3), atol=1e-9)
        # the tree's edges compose back to the same world poses
        world = {"world": np.eye(4)}
        for parent, child, rel in relative_transforms(q):
            world[child] = world[parent] @ rel
            np.testing.assert_allclose(world[child], poses[child], atol=1e-12)


def test_capsules_are_the_simulators(sim):
    """Every arm capsule of the MJCF appears as a cylinder of the same radius and length in the same link."""
    model, _data, _h = sim
    cylinders = [(p.frame, round(p.size[0] / 2, 9), round(p.size[2], 9)) for p in robot_primitives()
                 if p.kind == "cylinder" and p.frame.startswith("panda_link") and p.frame != LINK_FRAMES[0]]
    capsules = []
    for g in range(model.ngeom):
        name = model.geom(g).name
        if name.startswith("link") and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            body = model.body(model.geom_bodyid[g]).name
            capsules.append((f"panda_{body}", round(float(model.geom_size[g, 0]), 9),
                             round(float(2 * model.geom_size[g, 1]), 9)))
    assert sorted(capsules) == sorted(cylinders)


def decoded(path):
    """{topic: [(schema name, decoded message), ...]} of the recording's protobuf (Foxglove) channels."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        topics = [c.topic for c in make_reader(f).get_summary().channels.values() if c.message_encoding == "protobuf"]
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, proto in reader.iter_decoded_messages(topics=topics, log_time_order=True):
            out.setdefault(channel.topic, []).append((schema.name, proto))
    return out


def json_messages(path, topic):
    with open(path, "rb") as f:
        return [json.loads(m.data) for _s, c, m in make_reader(f).iter_messages(topics=[topic])]


def test_recorded_scene_draws_the_recorded_commands(model_file, tmp_path):
    """A logger records a policy executing; the Foxglove channels decode, and the drawn attractor and stiffness
    are the impedance commands recorded beside them (the latest one before each scene message, in file order)."""
    import signal
    import threading

    from services.foxglove.scene import ATTRACTOR_FRAME, K_SCALE

    from .procs import Inbox, Mesh, wait_alive
    from .test_teleop_to_policy import publish_states

    out = tmp_path / "session.mcap"
    mesh = Mesh(2)
    stop = threading.Event()
    try:
        logger = mesh.start(0, "services.foxglove.logger", "--out", str(out), log=tmp_path / "logger.log")
        policy = mesh.start(1, "services.policy.server", "--clock", "realtime", "--load", str(model_file),
                            "--execute", "--model", str(tmp_path / "m.npz"), log=tmp_path / "policy.log")
        with mesh.node() as node:
            cmds = Inbox()
            node.subscribe(node.keys.cmd_impedance, "impedance", cmds)
            wait_alive(node, ["logger", "policy"], timeout=120)
            threading.Thread(target=publish_states, args=(node, stop), daemon=True).start()
            cmds.wait_for(lambda k, m: m["mode"] == "impedance", timeout=30)
            n = len(cmds.snapshot())
            cmds.wait_for(lambda k, m: True, timeout=60, start=n + 300)  # three seconds of commands
            stop.set()
            for p in (policy, logger):
                p.send_signal(signal.SIGINT)
                p.wait(timeout=60)
    finally:
        stop.set()
        mesh.stop()
    topics = decoded(out)
    assert {"/viz/tf", "/viz/robot", "/viz/command", "/viz/log"} <= set(topics)
    assert all(name == "foxglove.SceneUpdate" for name, _ in topics["/viz/command"])
    assert all(m.message for _n, m in topics["/viz/log"])
    # every drawn command is one the policy sent, drawn at a TCP the plant reported (exact doubles)
    commands = {tuple(c["attractor"]): np.asarray(c["stiffness"]) for c in json_messages(out, "ilosa/panda/cmd/impedance")
                if c["mode"] == "impedance"}
    tcps = {tuple(m["tcp_pos"]) for m in json_messages(out, "ilosa/panda/state")}
    checked = 0
    for _name, proto in topics["/viz/tf"]:
        frames = {x.child_frame_id: x for x in proto.transforms}
        if ATTRACTOR_FRAME in frames:
            t = frames[ATTRACTOR_FRAME].translation
            assert (t.x, t.y, t.z) in commands
    for _name, proto in topics["/viz/command"]:
        e = proto.entities[0]
        if len(e.spheres) < 2:
            continue  # a hold: nothing commanded to draw
        ellipsoid, marker = e.spheres[0], e.spheres[1]
        att = (marker.pose.position.x, marker.pose.position.y, marker.pose.position.z)
        tcp = (ellipsoid.pose.position.x, ellipsoid.pose.position.y, ellipsoid.pose.position.z)
        assert att in commands and tcp in tcps
        np.testing.assert_allclose([ellipsoid.size.x, ellipsoid.size.y, ellipsoid.size.z],
                                   2 * commands[att] / K_SCALE, rtol=1e-12)
        a = e.arrows[0]
        np.testing.assert_allclose(a.shaft_length + a.head_length, np.linalg.norm(np.subtract(att, tcp)), rtol=1e-9)
        checked += 1
    assert checked >= 10


def test_shipped_layout_is_the_generated_one():
    """deploy/foxglove-layout.json is what services.foxglove.layout writes, and names only channels that exist."""
    from pathlib import Path

    from services.foxglove.layout import layout_text

    shipped = (Path(__file__).resolve().parents[2] / "deploy" / "foxglove-layout.json").read_text()
    assert shipped == layout_text("panda")
    doc = json.loads(shipped)
    text = json.dumps(doc)
    for topic in ("/viz/robot", "/viz/command", "/viz/gripper", "/viz/demos", "/viz/field", "/viz/log"):
        assert topic in text
    fields = set(re.findall(r'"field": "(linear-[xyz])"', text))
    assert fields == {"linear-x", "linear-y", "linear-z"}  # z is the unplug task's axis
    values = {abs(float(v)) for v in re.findall(r'"field": "linear-[xyz]",\s*"value": (-?[0-9.]+)', text)}
    assert values == {0.1}  # a button is a small step (4 mm a message), not the SpaceNavigator's full 4 cm


def test_arrow_and_capsule_orientations_are_rotations_onto_the_vector():
    """The closed-form quaternions turn the primitive's axis onto the asked direction (oracle: the matrix)."""
    from ilosa.orientation import quat_from_to
    from services.foxglove.scene import edge_quaternions, relative_transforms

    rng = np.random.default_rng(3)
    for v in [*rng.normal(size=(50, 3)), np.array([-1.0, 0, 0]), np.array([0, 0, -2.0]), np.array([0, 1e-9, 1.0])]:
        u = v / np.linalg.norm(v)
        np.testing.assert_allclose(quat_to_mat(quat_from_to(np.eye(3)[0], v))[:, 0], u, atol=1e-12)
        np.testing.assert_allclose(quat_to_mat(quat_from_to(np.eye(3)[2], v))[:, 2], u, atol=1e-12)
    for q in _configurations(5):
        for (p1, c1, tr, quat), (p2, c2, pose) in zip(edge_quaternions(q), relative_transforms(q)):
            assert (p1, c1) == (p2, c2)
            np.testing.assert_allclose(tr, pose[:3, 3], atol=1e-12)
            np.testing.assert_allclose(quat_to_mat(quat), pose[:3, :3], atol=1e-12)


def test_a_loaded_model_shows_the_demonstrations_kept_beside_it(tmp_path):
    """``model_loaded``: the demonstrations come from ``<model>.demos.npz`` (a live client gets them on subscribe)."""
    import foxglove

    from ilosa import PolicyConfig
    from services.policy.demos import Demonstration, demos_path_for, save_demos
    from services.foxglove.scene import SceneBuilder

    x = np.linspace([0.4, 0.0, 0.3], [0.5, 0.1, 0.3], 12)
    save_demos(demos_path_for(tmp_path / "m.npz"), [Demonstration(t=np.arange(12) * 0.1, x=x, q=np.zeros((12, 7)))],
               PolicyConfig(), 0)
    builder = SceneBuilder(foxglove.Context(), None)
    published = builder.published
    builder.feed("ilosa/panda/events/policy", "event",
                 {"t": 0.0, "source": "policy", "name": "model_loaded", "detail": {"path": str(tmp_path / "m.npz")}},
                 1)
    assert len(builder.s.demos) == 1
    np.testing.assert_array_equal(np.asarray(builder.s.demos[0]), x)
    assert builder.published > published
    before = builder.published
    builder.republish_demos(2)
    assert builder.published == before + 1
