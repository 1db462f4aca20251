"""franka_ros2's ``franka_msgs/msg/FrankaRobotState`` as CDR, and what in it makes the bridge hold.

The franka_robot_state_broadcaster of franka_ros2 publishes the whole libfranka robot state on
``/franka_robot_state_broadcaster/robot_state`` (``"~/" + state_interface_name`` with
``state_interface_name{"robot_state"}``, ``franka_robot_state_broadcaster/src/
franka_robot_state_broadcaster.cpp`` and its header, franka_ros2 tag v0.1.13, commit 40cf08b). The
definitions below are those of ``franka_msgs/msg/{FrankaRobotState,Errors,Elbow,
CollisionIndicators}.msg`` at that tag, in field order (CDR is positional): ``robot_mode`` (uint8:
0 other, 1 idle, 2 move, 3 guiding, 4 reflex, 5 user stopped, 6 automatic error recovery) and
``current_errors`` (36 bools) are what :func:`robot_fault` reads.

The types are registered in a typestore of this module's own (rosbags' Humble store plus these),
so the bridge's other message types are untouched.

A full decode takes ~0.5 ms in Python, too slow for a 1 kHz topic, so :func:`peek` reads only the
fields the bridge needs from fixed places: the header stamp (int32 sec, uint32 nanosec) right after
the 4-byte encapsulation header, and the last 73 bytes of the body -- ``robot_mode`` (uint8) then
``current_errors`` and ``last_motion_errors`` (36 bools each, one byte apiece, so no alignment
padding between them) -- before the end padding that the encapsulation's options byte counts (its two
low bits, DDS-XTypes 1.3 §7.6.3.1.2). The bridge checks :func:`peek` against :func:`decode` on the
first sample and every ``FULL_CHECK_EVERY``-th after it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

from .cdr import CdrError

TYPENAME = "franka_msgs/msg/FrankaRobotState"

ROBOT_MODES = ("other", "idle", "move", "guiding", "reflex", "user_stopped", "automatic_error_recovery")
#: the one mode in which a controller's torques reach the arm
MODE_MOVE = 2

ERRORS = (
    "joint_position_limits_violation", "cartesian_position_limits_violation", "self_collision_avoidance_violation",
    "joint_velocity_violation", "cartesian_velocity_violation", "force_control_safety_violation", "joint_reflex",
    "cartesian_reflex", "max_goal_pose_deviation_violation", "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation", "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation", "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity", "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid", "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation", "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity", "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid", "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame", "force_controller_desired_force_tolerance_violation",
    "controller_torque_discontinuity", "start_elbow_sign_inconsistent", "communication_constraints_violation",
    "power_limit_violation", "joint_p2p_insufficient_torque_for_planning", "tau_j_range_violation",
    "instability_detected",
)

_DEFINITIONS = {
    "franka_msgs/msg/Errors": "\n".join(f"bool {name}" for name in ERRORS),
    "franka_msgs/msg/Elbow": "float64[2] position\nfloat64[2] desired_position\nfloat64[2] commanded_position\n"
                             "float64[2] commanded_velocity\nfloat64[2] commanded_acceleration",
    "franka_msgs/msg/CollisionIndicators": (
        "geometry_msgs/Vector3 is_cartesian_linear_collision\ngeometry_msgs/Vector3 is_cartesian_angular_collision\n"
        "geometry_msgs/Vector3 is_cartesian_linear_contact\ngeometry_msgs/Vector3 is_cartesian_angular_contact\n"
        "float64[7] is_joint_collision\nfloat64[7] is_joint_contact"),
    TYPENAME: """std_msgs/Header header
franka_msgs/CollisionIndicators collision_indicators
sensor_msgs/JointState measured_joint_state
sensor_msgs/JointState desired_joint_state
sensor_msgs/JointState measured_joint_motor_state
float64[7] ddq_d
float64[7] dtau_j
sensor_msgs/JointState tau_ext_hat_filtered
franka_msgs/Elbow elbow
geometry_msgs/WrenchStamped k_f_ext_hat_k
geometry_msgs/WrenchStamped o_f_ext_hat_k
geometry_msgs/InertiaStamped inertia_ee
geometry_msgs/InertiaStamped inertia_load
geometry_msgs/InertiaStamped inertia_total
geometry_msgs/PoseStamped o_t_ee
geometry_msgs/PoseStamped o_t_ee_d
geometry_msgs/PoseStamped o_t_ee_c
geometry_msgs/PoseStamped f_t_ee
geometry_msgs/PoseStamped ee_t_k
geometry_msgs/TwistStamped o_dp_ee_d
geometry_msgs/TwistStamped o_dp_ee_c
geometry_msgs/AccelStamped o_ddp_ee_c
float64 time
float64 control_command_success_rate
uint8 ROBOT_MODE_OTHER=0
uint8 ROBOT_MODE_IDLE=1
uint8 ROBOT_MODE_MOVE=2
uint8 ROBOT_MODE_GUIDING=3
uint8 ROBOT_MODE_REFLEX=4
uint8 ROBOT_MODE_USER_STOPPED=5
uint8 ROBOT_MODE_AUTOMATIC_ERROR_RECOVERY=6
uint8 robot_mode
franka_msgs/Errors current_errors
franka_msgs/Errors last_motion_errors""",
}


def _store() -> Any:
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in _DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


TYPESTORE = _store()


def decode(payload: bytes) -> Any:
    """A ``FrankaRobotState`` CDR payload (with its 4-byte header) as a message object; CdrError otherwise."""
    if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1):
        raise CdrError(f"{TYPENAME} payload lacks a CDR encapsulation header (got {bytes(payload[:4]).hex()})")
    try:
        return TYPESTORE.deserialize_cdr(bytes(payload), TYPENAME)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, IndexError, ...
        raise CdrError(f"cannot decode {TYPENAME}: {exc}") from None


#: bytes at the end of the body: robot_mode, current_errors, last_motion_errors
_TAIL = 1 + 2 * len(ERRORS)
#: the bridge decodes one sample in this many in full, to check :func:`peek`
FULL_CHECK_EVERY = 100


def peek(payload: bytes) -> tuple[float, int, tuple[str, ...]]:
    """(header stamp [s], robot_mode, names of the current errors) read from fixed places (see the module
    docstring); CdrError when the payload is too short or not little-endian CDR."""
    if len(payload) < 4 + 8 + _TAIL or payload[0] != 0 or payload[1] != 1:
        raise CdrError(f"{TYPENAME} payload too short or not little-endian CDR ({len(payload)} bytes)")
    end = len(payload) - (payload[3] & 0x3)
    tail = payload[end - _TAIL:end]
    sec = int.from_bytes(payload[4:8], "little", signed=True)
    nsec = int.from_bytes(payload[8:12], "little")
    errors = tuple(name for name, flag in zip(ERRORS, tail[1:1 + len(ERRORS)]) if flag)
    return sec + 1e-9 * nsec, tail[0], errors


def fault_text(mode: int, errors: tuple[str, ...]) -> str:
    """Why the robot cannot be commanded: "" in mode ``move`` without errors, else ``"robot_mode <mode>"``
    and/or ``"current_errors: <names>"``."""
    parts = []
    if mode != MODE_MOVE:
        parts.append(f"robot_mode {ROBOT_MODES[mode] if 0 <= mode < len(ROBOT_MODES) else mode}")
    if errors:
        parts.append("current_errors: " + ", ".join(errors))
    return "; ".join(parts)


def fields_of(message: Any) -> tuple[float, int, tuple[str, ...]]:
    """What :func:`peek` reads, from a decoded message."""
    st = message.header.stamp
    return (st.sec + 1e-9 * st.nanosec, int(message.robot_mode),
            tuple(name for name in ERRORS if bool(getattr(message.current_errors, name))))


def robot_fault(message: Any) -> str:
    """:func:`fault_text` of a decoded ``FrankaRobotState``."""
    _, mode, errors = fields_of(message)
    return fault_text(mode, errors)


def new_state(**fields: Any) -> Any:
    """A ``FrankaRobotState`` with every field zero or empty, then ``fields`` (``robot_mode``, ``current_errors``:
    a set of error names, ``stamp_ns``); for fake robots in tests and for the bridge's own checks."""
    cls = TYPESTORE.types
    errors = set(fields.pop("current_errors", ()))
    bad = errors - set(ERRORS)
    if bad:
        raise CdrError(f"unknown Franka errors {sorted(bad)}; valid: {', '.join(ERRORS)}")
    stamp_ns = int(fields.pop("stamp_ns", 0))
    return _zero(TYPENAME, cls, {"robot_mode": int(fields.pop("robot_mode", MODE_MOVE)),
                                 "current_errors": _zero("franka_msgs/msg/Errors", cls,
                                                         {n: n in errors for n in ERRORS}),
                                 "header": _zero("std_msgs/msg/Header", cls, {
                                     "stamp": cls["builtin_interfaces/msg/Time"](stamp_ns // 10**9,
                                                                                  stamp_ns % 10**9)})})


def _zero(typename: str, cls: dict, given: dict) -> Any:
    """A message of ``typename`` with ``given`` fields and every other field zero / empty (recursively)."""
    fields = TYPESTORE.fielddefs[typename][1]
    return cls[typename](**{name: given[name] if name in given else _default(desc, cls) for name, desc in fields})


def _default(desc: Any, cls: dict) -> Any:
    kind, detail = desc
    if kind == Nodetype.BASE:
        base = detail[0]
        return "" if base == "string" else (False if base == "bool" else 0)
    if kind == Nodetype.NAME:
        return _zero(detail, cls, {})
    if kind == Nodetype.ARRAY:
        (sub_kind, sub), length = detail
        return np.zeros(length, dtype=_dtype(sub[0] if sub_kind == Nodetype.BASE else "float64"))
    if kind == Nodetype.SEQUENCE:
        (sub_kind, sub), _ = detail
        if sub_kind == Nodetype.BASE and sub[0] != "string":
            return np.zeros(0, dtype=_dtype(sub[0]))
        return []
    raise CdrError(f"cannot make a default for field kind {kind}")


def _dtype(base: str) -> str:
    return {"float64": "float64", "float32": "float32", "uint8": "uint8", "int8": "int8", "bool": "bool",
            "uint16": "uint16", "int16": "int16", "uint32": "uint32", "int32": "int32", "uint64": "uint64",
            "int64": "int64", "byte": "uint8", "char": "uint8"}.get(base, "float64")
