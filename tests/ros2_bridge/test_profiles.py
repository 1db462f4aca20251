"""Shipped profiles load; a bad profile names the bad field and what would be valid."""

from __future__ import annotations

import copy
import json

import pytest

from services.ros2_bridge import profiles
from services.ros2_bridge.profiles import ProfileError, load_profile, parse_profile
from services.ros2_bridge.safety import SafetyLimits


def raw_shipped(name: str) -> dict:
    res = profiles.resources.files("services.ros2_bridge").joinpath("profiles", f"{name}.json")
    return json.loads(res.read_text())


def raw_human_friendly() -> dict:
    return raw_shipped("human_friendly")


#: the stiffness parameters of CRISP's cartesian_impedance_controller, as its generate_parameter_library file
#: src/cartesian_impedance_controller.yaml (utiasDSL/crisp_controllers 80935489) declares them: task.k_pos_*,
#: task.k_rot_* and nullspace.stiffness, all of type double
CRISP_STIFFNESS_PARAMETERS = {"kx": "task.k_pos_x", "ky": "task.k_pos_y", "kz": "task.k_pos_z",
                              "krx": "task.k_rot_x", "kry": "task.k_rot_y", "krz": "task.k_rot_z",
                              "k_nullspace": "nullspace.stiffness"}


def test_crisp_profile_streams_the_pose_and_sets_stiffness_as_parameters():
    p = load_profile("crisp")
    assert p.key("command.equilibrium_pose") == "target_pose"
    assert p.spec("command.nullspace").type == "sensor_msgs/msg/JointState"
    assert p.key("command.nullspace") == "target_joint"
    assert (p.key("state.pose"), p.key("state.joint_states")) == ("current_pose", "joint_states")
    assert p.spec("command.stiffness") is None and p.spec("state.wrench") is None
    assert dict(p.parameters.names) == CRISP_STIFFNESS_PARAMETERS
    assert p.service_key() == "cartesian_impedance_controller/set_parameters"
    assert p.parameters.rate_hz <= 10.0 and p.parameters.timeout_s <= 1.0
    SafetyLimits.from_mapping(p.safety)


def test_wrench_sign_and_state_rates_per_profile():
    # ours is the environment's force on the robot: franka_ros2's external_wrench_in_base_frame is libfranka's
    # O_F_ext_hat_K (robot on environment), human_friendly's /force_torque_ext is its negation already
    assert load_profile("franka_ros2_cartesian_impedance").f_ext_sign == -1.0
    assert load_profile("human_friendly").f_ext_sign == 1.0
    # franka_ros's joint_state_publisher runs at 30 Hz: the profile says so, for the per-topic freshness
    assert load_profile("human_friendly").spec("state.joint_states").rate_hz == 30.0
    assert "a41a16407bbf5ee3063cffc9eaa5524a69f32033" in load_profile("human_friendly").description
    assert load_profile("franka_ros2_cartesian_impedance").description.startswith("POSITION-OVERWRITING")


#: every shipped profile's state topics at the rate upstream publishes them (sources: services/ros2_bridge/README.md,
#: "Every state topic's upstream rate")
UPSTREAM_HZ = {
    "crisp": {"state.joint_states": 1000.0, "state.pose": 1000.0},
    "human_friendly": {"state.joint_states": 30.0, "state.pose": 1000.0, "state.wrench": 1000.0},
    "franka_ros2_cartesian_impedance": {"state.joint_states": 1000.0, "state.pose": 1000.0, "state.wrench": 1000.0,
                                        "state.robot_state": 1000.0},
}


def test_every_shipped_profile_gives_every_state_topic_its_upstream_rate():
    assert sorted(profiles.shipped_profiles()) == sorted(UPSTREAM_HZ)
    for name, rates in UPSTREAM_HZ.items():
        p = load_profile(name)
        given = {role: spec.rate_hz for role, spec in p.topics.items() if role.startswith("state.")}
        assert given == rates, name


def test_parameter_service_keys_follow_the_key_format():
    raw = raw_shipped("crisp")
    raw["key_prefix"] = "lab/fr3"
    assert parse_profile(raw).service_key() == "lab/fr3/cartesian_impedance_controller/set_parameters"
    raw = raw_shipped("crisp")
    raw.update(key_format="rmw_zenoh", domain_id=7)
    for group in ("state", "command"):
        for spec in raw[group].values():
            if spec is not None:
                spec["type_hash"] = "RIHS01_" + "ab" * 32
    with pytest.raises(ProfileError, match=r"parameters: type hash"):
        parse_profile(raw)
    raw["parameters"]["type_hash"] = "RIHS01_" + "cd" * 32
    assert parse_profile(raw).service_key() == \
        "7/cartesian_impedance_controller/set_parameters/rcl_interfaces::srv::dds_::SetParameters_/RIHS01_" + "cd" * 32


@pytest.mark.parametrize("mutate, match", [
    (lambda r: r["parameters"]["names"].update(kq="task.k_q"), r"slot 'kq' unknown; valid: kx, ky"),
    (lambda r: r["parameters"]["names"].update(kx="task k"), r"names\.kx: 'task k' is not a parameter name"),
    (lambda r: r["parameters"]["names"].update(ky="task.k_pos_x"), r"two slots share one parameter"),
    (lambda r: r["parameters"].update(rate_hz=50), r"rate_hz=50.0 outside \(0, 10\] Hz"),
    (lambda r: r["parameters"].update(timeout_s=0), r"timeout_s=0.0 outside"),
    (lambda r: r["parameters"].update(deadband=-1), r"deadband=-1.0 outside"),
    (lambda r: r["parameters"].update(service="no spaces"), r"parameters: topic 'no spaces'"),
    (lambda r: r["parameters"].update(retries=3), r"unknown fields \['retries'\]"),
    (lambda r: r["parameters"].update(names={}), r"names must map stiffness slots"),
    (lambda r: r["command"].update(stiffness={"topic": "/s", "type": "std_msgs/msg/Float64MultiArray",
                                              "layout": ["kx"]}), r"topic or by parameters, not both"),
])
def test_bad_parameter_sections_name_the_bad_field(mutate, match):
    raw = raw_shipped("crisp")
    mutate(raw)
    with pytest.raises(ProfileError, match=match):
        parse_profile(raw, "test")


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
    with pytest.raises(ProfileError, match="shipped: crisp, franka_ros2_cartesian_impedance, human_friendly"):
        load_profile("nope")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ProfileError, match="not valid JSON"):
        load_profile(str(bad))


def test_unknown_safety_limit_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid: max_state_age"):
        SafetyLimits.from_mapping({"max_speed": 1.0})
