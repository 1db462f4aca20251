"""Controller profiles: which ROS 2 topics and message types carry the robot state and the commands.

A profile is a JSON file (see ``profiles/*.json`` and the README for the
format), loaded once into a frozen :class:`Profile` and validated on load:
every error names the bad field and what would be valid. ``--profile NAME``
picks a shipped profile; ``--profile path/to/file.json`` a user's own.

Roles and the message types each accepts:

=============================  ==========================================  =========
role                           types                                       required
=============================  ==========================================  =========
``state.joint_states``         sensor_msgs/msg/JointState                  yes
``state.pose``                 geometry_msgs/msg/PoseStamped (TCP, base)   yes
``state.wrench``               geometry_msgs/msg/WrenchStamped             no
``state.robot_state``          franka_msgs/msg/FrankaRobotState            no
``command.equilibrium_pose``   geometry_msgs/msg/PoseStamped               yes
``command.stiffness``          std_msgs/msg/Float{32,64}MultiArray         no
``command.nullspace``          std_msgs/msg/Float{32,64}MultiArray, or     no
                               sensor_msgs/msg/JointState (7 positions)
=============================  ==========================================  =========

A controller whose stiffness is a ROS parameter rather than a topic (CRISP's
``cartesian_impedance_controller``) names it in an optional ``parameters``
section instead of ``command.stiffness``: the node's ``set_parameters`` service
and the parameter name of each stiffness slot (see :class:`ParameterSpec`).

An optional ``gripper`` section names the hand's ROS 2 interface (franka_gripper's actions or
control_msgs' GripperCommand, :mod:`.gripper`); without it the bridge has no gripper.

A state topic may give ``rate_hz``, the rate [Hz] it is published at: its freshness is then judged
against its own period as well as the bridge's ``max_state_age`` (see :mod:`services.plant.freshness`).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from ilosa.errors import ConfigError

from ..plant.envelope import Envelope, envelope_for
from . import cdr, rosnames
from .gripper import GripperSpec, parse_gripper

PROFILE_DIR = "profiles"

ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "state.joint_states": cdr.JOINT_TYPES,
    "state.pose": cdr.POSE_TYPES,
    "state.wrench": cdr.WRENCH_TYPES,
    "state.robot_state": ("franka_msgs/msg/FrankaRobotState",),
    "command.equilibrium_pose": cdr.POSE_TYPES,
    "command.stiffness": cdr.ARRAY_TYPES,
    "command.nullspace": cdr.ARRAY_TYPES + cdr.JOINT_TYPES,
}
REQUIRED_ROLES = ("state.joint_states", "state.pose", "command.equilibrium_pose")
#: slots a stiffness array may hold: translational [N/m], rotational [N m/rad], null-space [N m/rad]
STIFFNESS_SLOTS = ("kx", "ky", "kz", "krx", "kry", "krz", "k_nullspace")

_TOP_FIELDS = {"name", "description", "key_format", "key_prefix", "domain_id", "frame_id", "joint_names",
               "state", "command", "rotational_stiffness", "f_ext_sign", "safety", "parameters",
               "robot", "envelope", "gripper"}
_TOPIC_FIELDS = {"topic", "type", "type_hash", "layout", "rate_hz"}
_PARAM_FIELDS = {"service", "type_hash", "names", "rate_hz", "deadband", "timeout_s"}
#: a ROS 2 parameter name: tokens joined by dots (``task.k_pos_x``)
_PARAM_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
#: the parameter-setting service type every ROS 2 node serves as ``<node>/set_parameters``
SET_PARAMETERS_TYPE = "rcl_interfaces/srv/SetParameters"


class ProfileError(ConfigError):
    """A profile file is missing, unreadable or has a bad field."""


@dataclass(frozen=True)
class TopicSpec:
    """One ROS topic: name, message type, the rmw_zenoh type hash, for stiffness arrays the slot layout,
    and for a state topic the rate it is published at [Hz] (0: not given)."""

    role: str
    topic: str
    type: str
    type_hash: str = ""
    layout: tuple[str, ...] = ()
    rate_hz: float = 0.0


@dataclass(frozen=True)
class ParameterSpec:
    """Stiffness set as ROS 2 parameters of the controller's node through its ``set_parameters`` service.

    service: the service name, e.g. ``/cartesian_impedance_controller/set_parameters``.
    type_hash: rmw_zenoh only: the RIHS01 hash of ``rcl_interfaces/srv/SetParameters`` (from
        ``ros2 service info -v``, or ``TypeHashNotSupported`` on Humble).
    names: stiffness slot (:data:`STIFFNESS_SLOTS`) -> parameter name (``kx`` -> ``task.k_pos_x``).
    rate_hz: at most this many calls per second [Hz], one at a time (0 < rate_hz <= 10).
    deadband: a new call only when some value moved by more than ``deadband`` times its size
        (relative, in [0, 0.5]) or went to or from zero.
    timeout_s: a call without an answer after this long is a fault [s] (0 < timeout_s <= 5).
    """

    service: str
    names: tuple[tuple[str, str], ...]
    type_hash: str = ""
    rate_hz: float = 10.0
    deadband: float = 0.02
    timeout_s: float = 0.5


@dataclass(frozen=True)
class Profile:
    """A validated controller profile.

    rotational_stiffness: sent in the ``krx/kry/krz`` slots [N m/rad] when the command carries none (a policy with
      ``orientation="learned"`` sends its own, ``impedance.rotational_stiffness``, clipped by the shaping).
    f_ext_sign: multiplies the wrench topic's force to give our ``f_ext`` [N].
    safety: overrides for :class:`services.ros2_bridge.safety.SafetyLimits` fields.
    robot: ``panda`` or ``fr3``: the default motion envelope (:data:`services.plant.envelope.ENVELOPES`);
    envelope: overrides of its fields (:class:`services.plant.envelope.Envelope`).
    gripper: the hand's ROS 2 interface (:class:`.gripper.GripperSpec`), None: no gripper.
    """

    name: str
    description: str
    key_format: str
    key_prefix: str
    domain_id: int
    frame_id: str
    joint_names: tuple[str, ...]
    topics: Mapping[str, TopicSpec]
    rotational_stiffness: float = 30.0
    f_ext_sign: float = 1.0
    safety: Mapping[str, float] = field(default_factory=dict)
    parameters: ParameterSpec | None = None
    robot: str = "panda"
    envelope: Mapping[str, Any] = field(default_factory=dict)
    gripper: GripperSpec | None = None

    def motion_envelope(self) -> Envelope:
        """The robot's default envelope with this profile's overrides."""
        return envelope_for(self.robot).replace(self.envelope)

    def spec(self, role: str) -> TopicSpec | None:
        return self.topics.get(role)

    def key(self, role: str) -> str | None:
        """The Zenoh key of a role's topic under this profile's key format, or None if the role is unused."""
        spec = self.topics.get(role)
        if spec is None:
            return None
        if self.key_format == "ros2dds":
            return rosnames.ros2dds_key(spec.topic, self.key_prefix)
        return rosnames.rmw_zenoh_key(self.domain_id, spec.topic, spec.type, spec.type_hash)

    def service_key(self) -> str | None:
        """The Zenoh key of the ``set_parameters`` service (a queryable), or None without ``parameters``.

        zenoh-bridge-ros2dds maps a service name like a topic name (``ros2_name_to_key_expr``);
        rmw_zenoh keys a service ``<domain>/<name>/rcl_interfaces::srv::dds_::SetParameters_/<hash>``.
        """
        spec = self.parameters
        if spec is None:
            return None
        if self.key_format == "ros2dds":
            return rosnames.ros2dds_key(spec.service, self.key_prefix)
        return (f"{self.domain_id}/{rosnames.topic_chunks(spec.service)}/rcl_interfaces::srv::dds_::"
                f"SetParameters_/{rosnames.check_type_hash(spec.type_hash)}")


def stiffness_slots(output: Any) -> dict[str, float]:
    """The value of every stiffness slot for a :class:`services.plant.shaping.Output`: ``kx..kz`` its
    translational stiffness [N/m], ``krx..krz`` its rotational stiffness [N m/rad] (the command's learned one or
    else the profile's ``rotational_stiffness``, rate-limited by the shaping; 0 in kinesthetic), ``k_nullspace`` its
    null-space stiffness [N m/rad]."""
    return dict(zip(STIFFNESS_SLOTS, [*(float(k) for k in output.stiffness),
                                      *(float(k) for k in output.rotational_stiffness),
                                      float(output.nullspace_stiffness)]))


def shipped_profiles() -> list[str]:
    """Names of the profiles shipped with the package."""
    folder = resources.files(__package__).joinpath(PROFILE_DIR)
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".json"))


def load_profile(name_or_path: str) -> Profile:
    """Load a shipped profile by name, or a user's profile from a ``.json`` path."""
    if name_or_path.endswith(".json") or "/" in name_or_path:
        path = Path(name_or_path)
        if not path.is_file():
            raise ProfileError(f"profile file {str(path)!r} not found")
        text, origin = path.read_text(encoding="utf-8"), str(path)
    else:
        res = resources.files(__package__).joinpath(PROFILE_DIR, f"{name_or_path}.json")
        if not res.is_file():
            raise ProfileError(f"profile {name_or_path!r} unknown; shipped: {', '.join(shipped_profiles())} "
                               "(or give a path to your own .json)")
        text, origin = res.read_text(encoding="utf-8"), name_or_path
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ProfileError(f"profile {origin}: not valid JSON: {exc}") from None
    return parse_profile(raw, origin)


def _need(raw: Mapping[str, Any], name: str, kind: type, origin: str) -> Any:
    if name not in raw:
        raise ProfileError(f"profile {origin}: field {name!r} is missing")
    value = raw[name]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise ProfileError(f"profile {origin}: field {name!r} must be a {kind.__name__}, got {value!r}")
    return value


def _number(raw: Mapping[str, Any], name: str, default: float, origin: str) -> float:
    value = raw.get(name, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ProfileError(f"profile {origin}: field {name!r} must be a finite number, got {value!r}")
    return float(value)


def _check_map(raw: Any, valid: Any, where: str, needs: str) -> None:
    """A profile section must be a map whose keys are among ``valid``; ``needs`` names its required fields."""
    if not isinstance(raw, Mapping):
        raise ProfileError(f"{where} must be a map with {needs}, got {raw!r}")
    extra = set(raw) - valid
    if extra:
        raise ProfileError(f"{where} has unknown fields {sorted(extra)}; valid: {sorted(valid)}")


def _topic(role: str, raw: Any, key_format: str, origin: str) -> TopicSpec:
    where = f"profile {origin}: {role}"
    _check_map(raw, _TOPIC_FIELDS, where, "'topic' and 'type'")
    typename = raw.get("type")
    valid = ROLE_TYPES[role]
    if typename not in valid:
        raise ProfileError(f"{where}.type {typename!r} is not valid here; valid: {', '.join(valid)}")
    topic, type_hash = _name_and_hash(raw, "topic", key_format, where)
    layout: tuple[str, ...] = ()
    if role == "command.stiffness":
        layout = tuple(raw.get("layout", ()))
        bad = [s for s in layout if s not in STIFFNESS_SLOTS]
        if not layout or bad:
            raise ProfileError(f"{where}.layout {list(layout)!r} must list slots from {', '.join(STIFFNESS_SLOTS)}")
    elif "layout" in raw:
        raise ProfileError(f"{where}: 'layout' only applies to command.stiffness")
    rate_hz = raw.get("rate_hz", 0.0)
    if "rate_hz" in raw and (not role.startswith("state.") or isinstance(rate_hz, bool)
                             or not isinstance(rate_hz, (int, float)) or not 0.1 <= rate_hz <= 10000.0):
        raise ProfileError(f"{where}.rate_hz {rate_hz!r} must be a state topic's publishing rate in [0.1, 10000] Hz")
    return TopicSpec(role, topic, typename, type_hash, layout, float(rate_hz))


def _name_and_hash(raw: Mapping, field: str, key_format: str, where: str) -> tuple[str, str]:
    """A topic's or service's ROS name (``raw[field]``) and its ``type_hash``, which rmw_zenoh keys need."""
    try:
        name = rosnames.check_topic(raw.get(field))
        type_hash = raw.get("type_hash", "")
        if key_format == "rmw_zenoh":
            rosnames.check_type_hash(type_hash)
    except ConfigError as exc:
        raise ProfileError(f"{where}: {exc}") from None
    return name, type_hash


def _parameters(raw: Any, key_format: str, origin: str) -> ParameterSpec:
    where = f"profile {origin}: parameters"
    _check_map(raw, _PARAM_FIELDS, where, "'service' and 'names'")
    service, type_hash = _name_and_hash(raw, "service", key_format, where)
    names = raw.get("names")
    if not isinstance(names, Mapping) or not names:
        raise ProfileError(f"{where}.names must map stiffness slots ({', '.join(STIFFNESS_SLOTS)}) to "
                           f"parameter names, got {names!r}")
    for slot, pname in names.items():
        if slot not in STIFFNESS_SLOTS:
            raise ProfileError(f"{where}.names: slot {slot!r} unknown; valid: {', '.join(STIFFNESS_SLOTS)}")
        if not isinstance(pname, str) or not _PARAM_NAME.match(pname):
            raise ProfileError(f"{where}.names.{slot}: {pname!r} is not a parameter name like task.k_pos_x")
    if len(set(names.values())) != len(names):
        raise ProfileError(f"{where}.names: two slots share one parameter: {dict(names)}")
    rate = _number(raw, "rate_hz", 10.0, origin)
    deadband = _number(raw, "deadband", 0.02, origin)
    timeout = _number(raw, "timeout_s", 0.5, origin)
    if not 0.0 < rate <= 10.0:
        raise ProfileError(f"{where}.rate_hz={rate} outside (0, 10] Hz")
    if not 0.0 <= deadband <= 0.5:
        raise ProfileError(f"{where}.deadband={deadband} outside [0, 0.5]")
    if not 0.0 < timeout <= 5.0:
        raise ProfileError(f"{where}.timeout_s={timeout} outside (0, 5] s")
    ordered = tuple((s, names[s]) for s in STIFFNESS_SLOTS if s in names)
    return ParameterSpec(service, ordered, type_hash, rate, deadband, timeout)


def parse_profile(raw: Any, origin: str = "<dict>") -> Profile:
    """Validate a profile's JSON value and return the frozen :class:`Profile`."""
    if not isinstance(raw, Mapping):
        raise ProfileError(f"profile {origin}: must be a JSON object")
    extra = set(raw) - _TOP_FIELDS
    if extra:
        raise ProfileError(f"profile {origin}: unknown fields {sorted(extra)}; valid: {sorted(_TOP_FIELDS)}")
    name = _need(raw, "name", str, origin)
    key_format = raw.get("key_format", "ros2dds")
    if key_format not in rosnames.KEY_FORMATS:
        raise ProfileError(f"profile {origin}: key_format {key_format!r} unknown; "
                           f"valid: {', '.join(rosnames.KEY_FORMATS)}")
    try:
        key_prefix = rosnames.check_prefix(raw.get("key_prefix", ""))
    except ConfigError as exc:
        raise ProfileError(f"profile {origin}: {exc}") from None
    if key_prefix and key_format == "rmw_zenoh":
        raise ProfileError(f"profile {origin}: key_prefix applies to ros2dds only; rmw_zenoh keys start "
                           "with the domain id")
    domain_id = raw.get("domain_id", 0)
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise ProfileError(f"profile {origin}: domain_id {domain_id!r} must be an int in [0, 232]")
    joint_names = _need(raw, "joint_names", list, origin)
    if len(joint_names) != 7 or not all(isinstance(j, str) and j for j in joint_names):
        raise ProfileError(f"profile {origin}: joint_names must be 7 names in joint order, got {joint_names!r}")
    topics: dict[str, TopicSpec] = {}
    for group in ("state", "command"):
        section = _need(raw, group, dict, origin)
        roles = {r.split(".", 1)[1] for r in ROLE_TYPES if r.startswith(group + ".")}
        unknown = set(section) - roles
        if unknown:
            raise ProfileError(f"profile {origin}: {group} has unknown roles {sorted(unknown)}; "
                               f"valid: {sorted(roles)}")
        for sub, spec in section.items():
            if spec is not None:
                role = f"{group}.{sub}"
                topics[role] = _topic(role, spec, key_format, origin)
    for role in REQUIRED_ROLES:
        if role not in topics:
            raise ProfileError(f"profile {origin}: {role} is required")
    rot = _number(raw, "rotational_stiffness", 30.0, origin)
    sign = _number(raw, "f_ext_sign", 1.0, origin)
    if rot < 0 or sign not in (1.0, -1.0):
        raise ProfileError(f"profile {origin}: rotational_stiffness must be >= 0 and f_ext_sign +1 or -1")
    safety = raw.get("safety", {})
    if not isinstance(safety, Mapping):
        raise ProfileError(f"profile {origin}: safety must be a map of limit overrides")
    robot = raw.get("robot", "panda")
    overrides = raw.get("envelope", {})
    if not isinstance(overrides, Mapping):
        raise ProfileError(f"profile {origin}: envelope must be a map of envelope field overrides")
    try:
        envelope_for(robot).replace(overrides)
    except ConfigError as exc:
        raise ProfileError(f"profile {origin}: {exc}") from None
    params = None if raw.get("parameters") is None else _parameters(raw["parameters"], key_format, origin)
    if params is not None and "command.stiffness" in topics:
        raise ProfileError(f"profile {origin}: stiffness goes by the command.stiffness topic or by parameters, "
                           "not both")
    try:
        gripper = None if raw.get("gripper") is None else parse_gripper(raw["gripper"], key_format, origin)
    except ConfigError as exc:
        raise ProfileError(str(exc)) from None
    profile = Profile(
        name=name, description=str(raw.get("description", "")), key_format=key_format, key_prefix=key_prefix,
        domain_id=domain_id, frame_id=str(raw.get("frame_id", "base")), joint_names=tuple(joint_names),
        topics=topics, rotational_stiffness=rot, f_ext_sign=sign, safety=dict(safety), parameters=params,
        robot=robot, envelope=dict(overrides), gripper=gripper,
    )
    keys = [profile.key(r) for r in topics] + ([profile.service_key()] if params is not None else [])
    if len(set(keys)) != len(keys):
        raise ProfileError(f"profile {origin}: two roles share one key: {keys}")
    return profile
