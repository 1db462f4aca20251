"""Topic names to Zenoh keys for zenoh-bridge-ros2dds and rmw_zenoh, and the rmw_zenoh attachment layout."""

from __future__ import annotations

import struct

import pytest

from ilosa.errors import ConfigError
from services.ros2_bridge import cdr, rosnames

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"  # rmw_zenoh's design doc


def test_ros2dds_key_is_the_topic_without_its_leading_slash():
    assert rosnames.ros2dds_key("/equilibrium_pose") == "equilibrium_pose"
    assert rosnames.ros2dds_key("/franka_robot_state_broadcaster/current_pose") == \
        "franka_robot_state_broadcaster/current_pose"
    assert rosnames.ros2dds_key("/equilibrium_pose", "robot1") == "robot1/equilibrium_pose"


def test_rmw_zenoh_key_matches_the_documented_examples():
    assert rosnames.rmw_zenoh_key(0, "/chatter", "std_msgs/msg/String", STRING_HASH) == \
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rosnames.rmw_zenoh_key(0, "/robot1/chatter", "std_msgs/msg/String", STRING_HASH) == \
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rosnames.rmw_zenoh_key(3, "/x", "geometry_msgs/msg/PoseStamped", rosnames.HASH_NOT_SUPPORTED) == \
        "3/x/geometry_msgs::msg::dds_::PoseStamped_/TypeHashNotSupported"


def test_rosbags_computes_the_documented_string_hash():
    # rosbags' RIHS01 hash of std_msgs/msg/String equals the one in rmw_zenoh's design document; the bridge
    # still takes hashes from the profile, since the ROS side's definitions are what must match
    assert cdr.TYPESTORE.hash_rihs01("std_msgs/msg/String") == STRING_HASH


@pytest.mark.parametrize("bad", ["RIHS01_xyz", "RIHS01_" + "A" * 64, "", "rihs01_" + "0" * 64])
def test_bad_type_hash_is_refused(bad):
    with pytest.raises(ConfigError, match="ros2 topic info"):
        rosnames.rmw_zenoh_key(0, "/chatter", "std_msgs/msg/String", bad)


@pytest.mark.parametrize("bad", ["", "~/pose", "/a//b", "/a/*", "/1abc", "a b"])
def test_bad_topic_is_refused(bad):
    with pytest.raises(ConfigError):
        rosnames.ros2dds_key(bad)


def test_bad_prefix_and_domain_are_refused():
    with pytest.raises(ConfigError):
        rosnames.ros2dds_key("/a", "robot/**")
    with pytest.raises(ConfigError):
        rosnames.rmw_zenoh_key(233, "/a", "std_msgs/msg/String", STRING_HASH)


def test_attachment_layout():
    gid = bytes(range(16))
    att = rosnames.rmw_attachment(7, 1_700_000_000_123_456_789, gid)
    assert len(att) == 33
    seq, ts, n = struct.unpack_from("<qqB", att)
    assert (seq, ts, n) == (7, 1_700_000_000_123_456_789, 16) and att[17:] == gid
    with pytest.raises(ConfigError):
        rosnames.rmw_attachment(0, 0, b"short")
