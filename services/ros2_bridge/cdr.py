"""ROS 2 messages as CDR bytes, through ``rosbags`` (no ROS installation needed).

Only the message types a controller profile may name are supported; they are
listed in :data:`MESSAGE_TYPES`. Builders turn our quantities into message
objects, parsers turn received messages into arrays, and :func:`to_plain`
renders a message as a readable dict (the dry-run output).

Conventions: positions in metres, quaternions in our order (w, x, y, z) on the
Python side and ROS order (x, y, z, w) inside ``geometry_msgs/msg/Quaternion``,
stamps as ``builtin_interfaces/msg/Time`` (sec, nanosec) of the wall clock, given
as integer nanoseconds since the epoch (``time.time_ns()``).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from rosbags.typesys import Stores, get_typestore

from ilosa.errors import SchemaError

#: message types a profile may use, by role
POSE_TYPES = ("geometry_msgs/msg/PoseStamped",)
JOINT_TYPES = ("sensor_msgs/msg/JointState",)
WRENCH_TYPES = ("geometry_msgs/msg/WrenchStamped",)
ARRAY_TYPES = ("std_msgs/msg/Float32MultiArray", "std_msgs/msg/Float64MultiArray")
MESSAGE_TYPES = POSE_TYPES + JOINT_TYPES + WRENCH_TYPES + ARRAY_TYPES

#: rosbags' message store; Humble definitions of these types equal those of later distributions
TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types


class CdrError(SchemaError):
    """A CDR payload does not decode as the expected ROS 2 message, or a message cannot be built."""


def check_type(typename: str) -> str:
    """Return ``typename`` if it is a supported message type, else raise CdrError listing the valid ones."""
    if typename not in MESSAGE_TYPES:
        raise CdrError(f"message type {typename!r} is not supported; valid: {', '.join(MESSAGE_TYPES)}")
    return typename


def encode(message: Any, typename: str) -> bytes:
    """Serialise a rosbags message object to CDR (little-endian, with the 4-byte encapsulation header)."""
    check_type(typename)
    try:
        return bytes(TYPESTORE.serialize_cdr(message, typename))
    except Exception as exc:  # rosbags raises SerdeError, struct.error, AttributeError, ...
        raise CdrError(f"cannot serialise {typename}: {exc}") from None


def decode(payload: bytes, typename: str) -> Any:
    """Deserialise CDR bytes to a rosbags message object; CdrError on any malformed payload."""
    check_type(typename)
    if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1):
        raise CdrError(f"{typename} payload lacks a CDR encapsulation header (got {bytes(payload[:4]).hex()})")
    try:
        return TYPESTORE.deserialize_cdr(bytes(payload), typename)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, UnicodeDecodeError, ...
        raise CdrError(f"cannot deserialise {typename}: {exc}") from None


def to_plain(message: Any) -> Any:
    """A message as nested dicts, lists and numbers (readable, JSON-serialisable)."""
    if hasattr(message, "__dataclass_fields__"):
        return {name: to_plain(getattr(message, name))
                for name in message.__dataclass_fields__ if name != "__msgtype__"}
    if isinstance(message, np.ndarray):
        return message.tolist()
    if isinstance(message, (list, tuple)):
        return [to_plain(v) for v in message]
    if isinstance(message, np.generic):
        return message.item()
    return message


# -- builders -----------------------------------------------------------------------------------
def stamp(t_ns: int) -> Any:
    """``builtin_interfaces/msg/Time`` of a wall-clock time ``t_ns`` [ns since the epoch] (an int: a float
    in seconds cannot hold nanoseconds at today's epoch)."""
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return _T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nanosec))


def header(t_ns: int, frame_id: str) -> Any:
    return _T["std_msgs/msg/Header"](stamp=stamp(t_ns), frame_id=frame_id)


def pose_stamped(position: Sequence[float], quat_wxyz: Sequence[float], frame_id: str, t_ns: int) -> Any:
    """``geometry_msgs/msg/PoseStamped``: position [m] and orientation (w, x, y, z) in ``frame_id``."""
    p = [float(v) for v in position]
    w, x, y, z = (float(v) for v in quat_wxyz)
    pose = _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
    )
    return _T["geometry_msgs/msg/PoseStamped"](header=header(t_ns, frame_id), pose=pose)


def multi_array(values: Sequence[float], typename: str) -> Any:
    """``std_msgs/msg/Float32MultiArray`` or ``Float64MultiArray`` holding ``values`` with an empty layout."""
    if typename not in ARRAY_TYPES:
        raise CdrError(f"{typename!r} is not an array type; valid: {', '.join(ARRAY_TYPES)}")
    dtype = np.float32 if "Float32" in typename else np.float64
    layout = _T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return _T[typename](layout=layout, data=np.asarray(values, dtype=dtype))


def joint_state(names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
                effort: Sequence[float], t_ns: int, frame_id: str = "") -> Any:
    """``sensor_msgs/msg/JointState`` (used by tests and fake robots)."""
    return _T["sensor_msgs/msg/JointState"](
        header=header(t_ns, frame_id), name=list(names),
        position=np.asarray(position, dtype=np.float64), velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64),
    )


def wrench_stamped(force: Sequence[float], torque: Sequence[float], frame_id: str, t_ns: int) -> Any:
    """``geometry_msgs/msg/WrenchStamped``: force [N] and torque [N m]."""
    v3 = _T["geometry_msgs/msg/Vector3"]
    f = [float(v) for v in force]
    tq = [float(v) for v in torque]
    wrench = _T["geometry_msgs/msg/Wrench"](force=v3(x=f[0], y=f[1], z=f[2]), torque=v3(x=tq[0], y=tq[1], z=tq[2]))
    return _T["geometry_msgs/msg/WrenchStamped"](header=header(t_ns, frame_id), wrench=wrench)


# -- parsers ------------------------------------------------------------------------------------
def parse_pose(message: Any) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) [m] and unit quaternion (4,) (w, x, y, z) of a PoseStamped; CdrError if not finite or degenerate."""
    p, o = message.pose.position, message.pose.orientation
    pos = np.array([p.x, p.y, p.z], dtype=np.float64)
    quat = np.array([o.w, o.x, o.y, o.z], dtype=np.float64)
    norm = float(np.linalg.norm(quat))
    if not (np.all(np.isfinite(pos)) and math.isfinite(norm)) or norm < 1e-6:
        raise CdrError(f"pose is not finite or its quaternion is degenerate: {pos}, {quat}")
    return pos, quat / norm


def parse_joint_state(message: Any, joint_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions q (7,) [rad] and velocities dq (7,) [rad/s] of the named joints, in profile order.

    Joints are matched by name (the message may carry others, e.g. gripper fingers).
    A missing velocity array gives dq = 0. CdrError if a joint is missing or a value is not finite.
    """
    names = list(message.name)
    position = np.asarray(message.position, dtype=np.float64)
    velocity = np.asarray(message.velocity, dtype=np.float64)
    idx = []
    for jn in joint_names:
        if jn not in names:
            raise CdrError(f"joint {jn!r} missing from JointState; it names {names}")
        idx.append(names.index(jn))
    if max(idx) >= len(position):
        raise CdrError(f"JointState has {len(names)} names but {len(position)} positions")
    q = position[idx]
    dq = velocity[idx] if len(velocity) == len(position) else np.zeros(len(idx))
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
        raise CdrError("JointState holds non-finite values")
    return q, dq


def parse_wrench(message: Any) -> np.ndarray:
    """Force (3,) [N] of a WrenchStamped; CdrError if not finite."""
    f = message.wrench.force
    force = np.array([f.x, f.y, f.z], dtype=np.float64)
    if not np.all(np.isfinite(force)):
        raise CdrError("wrench holds non-finite values")
    return force
