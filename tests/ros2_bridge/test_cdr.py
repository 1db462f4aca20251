"""Golden bytes: CDR built by hand with ``struct`` (OMG CDR v1, little-endian) against rosbags, both ways."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from services.ros2_bridge import cdr


class HandCdr:
    """A minimal CDR writer: 4-byte encapsulation header 00 01 00 00 (CDR_LE), then primitives aligned to their
    size, measured from the first byte after the header."""

    def __init__(self) -> None:
        self.body = bytearray()

    def _align(self, n: int) -> None:
        self.body += b"\x00" * (-len(self.body) % n)

    def i32(self, v: int) -> "HandCdr":
        self._align(4)
        self.body += struct.pack("<i", v)
        return self

    def u32(self, v: int) -> "HandCdr":
        self._align(4)
        self.body += struct.pack("<I", v)
        return self

    def f64(self, v: float) -> "HandCdr":
        self._align(8)
        self.body += struct.pack("<d", v)
        return self

    def string(self, s: str) -> "HandCdr":
        data = s.encode() + b"\x00"
        self.u32(len(data))
        self.body += data
        return self

    def bytes(self) -> bytes:
        return b"\x00\x01\x00\x00" + bytes(self.body)


def hand_pose_stamped() -> bytes:
    w = HandCdr().i32(1_700_000_000).u32(500).string("base")
    for v in (0.3, -0.1, 0.5, 0.0, 1.0, 0.0, 0.0):  # position x y z, orientation x y z w
        w.f64(v)
    return w.bytes()


def hand_joint_state() -> bytes:
    w = HandCdr().i32(42).u32(7).string("").u32(2).string("j1").string("j2")
    w.u32(2).f64(0.25).f64(-1.5)   # position
    w.u32(2).f64(0.01).f64(0.02)   # velocity
    w.u32(0)                        # effort
    return w.bytes()


def test_hand_pose_stamped_layout_is_what_the_spec_says():
    raw = hand_pose_stamped()
    assert raw[:4] == b"\x00\x01\x00\x00"
    # stamp (8) + string length (4) + "base\0" (5) = 17, padded to 24 for the first float64; 7 doubles follow
    assert len(raw) == 4 + 24 + 7 * 8
    assert raw[4 + 17:4 + 24] == b"\x00" * 7


def test_known_pose_stamped_bytes_decode_to_the_expected_fields():
    msg = cdr.decode(hand_pose_stamped(), "geometry_msgs/msg/PoseStamped")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (1_700_000_000, 500, "base")
    pos, quat = cdr.parse_pose(msg)
    np.testing.assert_array_equal(pos, [0.3, -0.1, 0.5])
    np.testing.assert_array_equal(quat, [0.0, 0.0, 1.0, 0.0])  # (w, x, y, z) from ROS (x, y, z, w) = (0, 1, 0, 0)


def test_known_joint_state_bytes_decode_to_the_expected_fields():
    msg = cdr.decode(hand_joint_state(), "sensor_msgs/msg/JointState")
    assert msg.header.stamp.sec == 42 and msg.header.stamp.nanosec == 7 and msg.header.frame_id == ""
    assert list(msg.name) == ["j1", "j2"]
    np.testing.assert_array_equal(msg.position, [0.25, -1.5])
    np.testing.assert_array_equal(msg.velocity, [0.01, 0.02])
    assert len(msg.effort) == 0
    q, dq = cdr.parse_joint_state(msg, ["j2", "j1"])
    np.testing.assert_array_equal(q, [-1.5, 0.25])
    np.testing.assert_array_equal(dq, [0.02, 0.01])


def test_our_pose_stamped_encodes_to_the_hand_built_bytes():
    msg = cdr.pose_stamped([0.3, -0.1, 0.5], [0.0, 0.0, 1.0, 0.0], "base", 1_700_000_000 * 10**9 + 500)
    assert cdr.encode(msg, "geometry_msgs/msg/PoseStamped") == hand_pose_stamped()


def test_our_joint_state_encodes_to_the_hand_built_bytes():
    msg = cdr.joint_state(["j1", "j2"], [0.25, -1.5], [0.01, 0.02], [], 42 * 10**9 + 7)
    assert cdr.encode(msg, "sensor_msgs/msg/JointState") == hand_joint_state()


@pytest.mark.parametrize("typename", cdr.ARRAY_TYPES)
def test_multi_array_round_trips_through_rosbags(typename):
    values = [600.0, 550.5, 0.0, 30.0, 30.0, 30.0, 5.0]
    raw = cdr.encode(cdr.multi_array(values, typename), typename)
    back = cdr.TYPESTORE.deserialize_cdr(raw, typename)
    np.testing.assert_allclose(back.data, values, rtol=1e-7)
    assert back.layout.dim == [] and back.layout.data_offset == 0


def test_float32_multi_array_bytes_by_hand():
    # layout: dim sequence count 0, data_offset 0; data: count 2, two float32
    expected = b"\x00\x01\x00\x00" + struct.pack("<III", 0, 0, 2) + struct.pack("<ff", 1.5, -2.0)
    raw = cdr.encode(cdr.multi_array([1.5, -2.0], "std_msgs/msg/Float32MultiArray"),
                     "std_msgs/msg/Float32MultiArray")
    assert raw == expected


def test_wrench_round_trip_and_plain_rendering():
    msg = cdr.wrench_stamped([1.0, -2.0, 3.0], [0.1, 0.2, 0.3], "base", 5_250_000_000)
    back = cdr.decode(cdr.encode(msg, "geometry_msgs/msg/WrenchStamped"), "geometry_msgs/msg/WrenchStamped")
    np.testing.assert_array_equal(cdr.parse_wrench(back), [1.0, -2.0, 3.0])
    plain = cdr.to_plain(back)
    assert plain["header"]["stamp"] == {"sec": 5, "nanosec": 250_000_000}
    assert plain["wrench"]["torque"] == {"x": 0.1, "y": 0.2, "z": 0.3}


@pytest.mark.parametrize("payload", [b"", b"\x00\x01", b"\x00\x01\x00\x00\x01", b"\x07\x07\x00\x00" + b"\x00" * 80,
                                     hand_pose_stamped()[:40]])
def test_malformed_payloads_raise_cdr_error(payload):
    with pytest.raises(cdr.CdrError):
        cdr.decode(payload, "geometry_msgs/msg/PoseStamped")


def test_unsupported_type_lists_the_valid_ones():
    with pytest.raises(cdr.CdrError, match="valid: geometry_msgs/msg/PoseStamped"):
        cdr.decode(hand_pose_stamped(), "geometry_msgs/msg/Twist")


def test_degenerate_or_non_finite_pose_is_refused():
    msg = cdr.pose_stamped([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], "base", 0)
    with pytest.raises(cdr.CdrError):
        cdr.parse_pose(msg)
    msg = cdr.pose_stamped([float("nan"), 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], "base", 0)
    with pytest.raises(cdr.CdrError):
        cdr.parse_pose(msg)


def test_joint_state_missing_joint_names_it():
    msg = cdr.joint_state(["a", "b"], [0.0, 1.0], [], [], 0)
    with pytest.raises(cdr.CdrError, match="'c'"):
        cdr.parse_joint_state(msg, ["a", "c"])
    q, dq = cdr.parse_joint_state(msg, ["b"])  # no velocities: dq = 0
    assert q.tolist() == [1.0] and dq.tolist() == [0.0]
