"""Shipped profiles load; a bad profile names the bad field and what would be valid."""

from __future__ import annotations

import copy
import json

import pytest

from services.ros2_bridge import profiles
from services.ros2_bridge.profiles import ProfileError, load_profile, parse_profile
from services.ros2_bridge.safety import SafetyLimits


def raw_human_friendly() -> dict:
    res = profiles.resources.files("services.ros2_bridge").joinpath("profiles", "human_friendly.json")
    return json.loads(res.read_text())


def test_shipped_profiles_load_with_their_documented_topics():
    assert {"human_friendly", "franka_ros2_cartesian_impedance"} <= set(profiles.shipped_profiles())
    hf = load_profile("human_friendly")
    assert hf.key("command.equilibrium_pose") == "equilibrium_pose"
    assert hf.spec("command.stiffness").type == "std_msgs/msg/Float32MultiArray"
    assert hf.spec("command.stiffness").layout == profiles.STIFFNESS_SLOTS
    assert hf.key("command.nullspace") == "equilibrium_configuration"
    fr = load_profile("franka_ros2_cartesian_impedance")
    assert fr.key("command.equilibrium_pose") == "cartesian_impedance_example_controller/equilibrium_pose"
    assert fr.spec("command.stiffness") is None
    for p in (hf, fr):
        SafetyLimits.from_mapping(p.safety)


def test_user_profile_from_a_path(tmp_path):
    raw = raw_human_friendly()
    raw.update(name="mine", key_prefix="lab/panda2")
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(raw))
    p = load_profile(str(path))
    assert p.name == "mine" and p.key("state.pose") == "lab/panda2/cartesian_pose"


def test_rmw_zenoh_profile_needs_a_type_hash_per_topic():
    raw = raw_human_friendly()
    raw["key_format"] = "rmw_zenoh"
    with pytest.raises(ProfileError, match=r"state\.joint_states.*type hash"):
        parse_profile(raw)
    for group in ("state", "command"):
        for spec in raw[group].values():
            spec["type_hash"] = "RIHS01_" + "ab" * 32
    raw["domain_id"] = 4
    p = parse_profile(raw)
    assert p.key("command.equilibrium_pose") == \
        "4/equilibrium_pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_" + "ab" * 32


@pytest.mark.parametrize("mutate, match", [
    (lambda r: r["command"]["equilibrium_pose"].update(type="geometry_msgs/msg/Pose"),
     r"command\.equilibrium_pose\.type .*valid: geometry_msgs/msg/PoseStamped"),
    (lambda r: r["command"]["stiffness"].update(type="std_msgs/msg/String"),
     r"valid: std_msgs/msg/Float32MultiArray, std_msgs/msg/Float64MultiArray"),
    (lambda r: r["command"]["stiffness"].update(layout=["kx", "kq"]), r"layout.*kx, ky, kz"),
    (lambda r: r.update(joint_names=["a"] * 6), r"joint_names must be 7"),
    (lambda r: r.update(key_format="dds"), r"key_format 'dds' unknown; valid: ros2dds, rmw_zenoh"),
    (lambda r: r.update(colour="red"), r"unknown fields \['colour'\]"),
    (lambda r: r["state"].update(twist={"topic": "/t", "type": "geometry_msgs/msg/PoseStamped"}),
     r"state has unknown roles \['twist'\]"),
    (lambda r: r["state"].pop("pose"), r"state\.pose is required"),
    (lambda r: r["state"]["pose"].update(topic="no spaces allowed"), r"state\.pose.*not a ROS 2 topic name"),
    (lambda r: r.pop("name"), r"field 'name' is missing"),
    (lambda r: r["command"]["nullspace"].update(topic="/joint_states"), r"two roles share one key"),
])
def test_bad_profiles_name_the_bad_field(mutate, match):
    raw = copy.deepcopy(raw_human_friendly())
    mutate(raw)
    with pytest.raises(ProfileError, match=match):
        parse_profile(raw, "test")


def test_unknown_profile_lists_the_shipped_ones(tmp_path):
    with pytest.raises(ProfileError, match="shipped: franka_ros2_cartesian_impedance, human_friendly"):
        load_profile("nope")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ProfileError, match="not valid JSON"):
        load_profile(str(bad))


def test_unknown_safety_limit_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid: max_state_age"):
        SafetyLimits.from_mapping({"max_speed": 1.0})
