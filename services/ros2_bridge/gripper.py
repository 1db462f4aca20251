"""The gripper over ROS 2: franka_ros2's ``franka_gripper`` actions, or ``control_msgs/action/GripperCommand``.

A profile names its gripper in an optional ``gripper`` section (:class:`GripperSpec`, none: no gripper). The
bridge then

- reads the hand's width [m] from the gripper's ``sensor_msgs/msg/JointState`` topic: the sum of the two finger
  joints' positions (franka_gripper publishes ``width / 2`` for each finger, ``publishGripperState``);
- sends a changed ``impedance.gripper_width`` target [m] as an action goal, when the arm's command is forwarded:
  ``interface: franka_gripper``: ``franka_msgs/action/Move`` (``width``, ``speed``) on ``<node>/move``, or with
  ``gripper_grasp`` true ``franka_msgs/action/Grasp`` (``width``, ``epsilon {inner, outer}``, ``speed``,
  ``force``) on ``<node>/grasp``; ``interface: gripper_command``: ``control_msgs/action/GripperCommand``
  (``command {position, max_effort}``) on ``action``, where franka_gripper reads ``position`` as one finger's
  travel, ``width = 2 position`` (``onExecuteGripperCommand``), so ``position = width / 2`` is sent.

A ROS 2 action is three services and two topics under ``<action>/_action/``; zenoh-bridge-ros2dds routes each
service as a queryable on its name mapped like a topic name (``route_action_srv.rs``: ``_action/send_goal``,
``_action/cancel_goal``, ``_action/get_result``; ``_action/feedback`` and ``_action/status`` as publications).
A goal is two calls, as rclcpp_action's client makes them: ``send_goal`` (request ``goal_id`` a 16-byte UUID, then
the goal; response ``accepted``, ``stamp``), then ``get_result`` (request ``goal_id``; response ``status`` of
action_msgs/msg/GoalStatus, then the result), whose answer comes when the goal has ended. The payloads are CDR
with the 4-byte encapsulation header, as for ``set_parameters`` (:mod:`.parameters`).

:class:`GripperLink` runs the goals on its own thread, never in the bridge's tick: :meth:`GripperLink.command` hands
it the newest target and returns at once; a target given while a goal runs replaces any not yet sent (latest
wins). Outcomes are counted (``gripper_goals``, ``gripper_ok``, ``gripper_failed``, ``gripper_rejected``,
``gripper_timeout``, ``gripper_no_answer``, ``gripper_error``, ``gripper_undecodable``, reported in
``plant/status``). A goal that ends ABORTED with an empty ``error`` (a grasp that found no object in its epsilon,
a GripperCommand whose ``reached_goal`` is false) is ``gripper_failed``, as pylibfranka's ``grasp`` returning
False is on the FCI path: counted, no fault. Anything else that is not SUCCEEDED -- rejected, an ``error`` text (a
``franka::Exception`` upstream), canceled, no service, no answer within ``timeout_s``, a reply that does not
decode -- is :attr:`GripperLink.fault`, one line; the link sends no more goals, and the bridge holds the arm as
``plant_fault`` with that detail while it lasts (restart the bridge once the hand is fixed), like the FCI path.

Only ``key_format: ros2dds`` is supported: rmw_zenoh keys each of the action's services with its own type hash,
which a profile does not carry yet.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import threading
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
import zenoh
from rosbags.typesys import get_types_from_msg

from ilosa.errors import ConfigError

from . import cdr, rosnames

log = logging.getLogger("ilosa.ros2_bridge.gripper")

INTERFACES = ("franka_gripper", "gripper_command")
#: action_msgs/msg/GoalStatus values (ros2/rcl_interfaces action_msgs/msg/GoalStatus.msg)
STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED = 4, 5, 6
#: the Franka Hand's stroke [m], finger speed limit [m/s] and continuous grasp force [N] (services/franka/gripper.py)
MAX_WIDTH, MAX_SPEED, MAX_FORCE = 0.08, 0.05, 70.0

# The upstream definitions, verbatim: franka_msgs/action/{Move,Grasp}.action and msg/GraspEpsilon.msg of
# frankaemika/franka_ros2 (Move bf42eeb6, Grasp and GraspEpsilon 452f473f), control_msgs/action/
# GripperCommand.action of ros-controls/control_msgs (a6981ee1) and its msg/GripperCommand.msg.
ACTIONS = {
    "franka_msgs/action/Move": "float64 width  # [m]\nfloat64 speed  # [m/s]\n---\nbool success\nstring error\n"
                               "---\nfloat64 current_width # [m]\n",
    "franka_msgs/action/Grasp": "float64 width # [m]\nGraspEpsilon epsilon\nfloat64 speed # [m/s]\n"
                                "float64 force # [N]\n---\nbool success\nstring error\n---",
    "control_msgs/action/GripperCommand": "GripperCommand command\n---\nfloat64 position\nfloat64 effort\n"
                                          "bool stalled\nbool reached_goal\n---\nfloat64 position\n"
                                          "float64 effort\nbool stalled\nbool reached_goal\n",
}
MESSAGES = {"franka_msgs/msg/GraspEpsilon": "float64 inner # [m]\nfloat64 outer # [m]",
            "control_msgs/msg/GripperCommand": "float64 position\nfloat64 max_effort"}


def _msg_name(action: str, part: str) -> str:
    """rosbags registers package/msg/Name only: ``franka_msgs/action/Move``, part ``Goal``:
    ``franka_msgs/msg/Move_Goal``."""
    pkg, _, name = action.split("/")
    return f"{pkg}/msg/{name}_{part}"


def register(store: Any) -> None:
    """Register the goal, result and the action's service halves of :data:`ACTIONS` in a rosbags typestore."""
    for name, text in MESSAGES.items():
        store.register(get_types_from_msg(text, name))
    for action, text in ACTIONS.items():
        goal, result, _feedback = text.split("---")
        store.register({**get_types_from_msg(goal, _msg_name(action, "Goal")),
                        **get_types_from_msg(result, _msg_name(action, "Result"))})
        short = action.rsplit("/", 1)[1]
        store.register({
            **get_types_from_msg(f"unique_identifier_msgs/msg/UUID goal_id\n{short}_Goal goal",
                                 _msg_name(action, "SendGoal_Request")),
            **get_types_from_msg("bool accepted\nbuiltin_interfaces/msg/Time stamp",
                                 _msg_name(action, "SendGoal_Response")),
            **get_types_from_msg("unique_identifier_msgs/msg/UUID goal_id", _msg_name(action, "GetResult_Request")),
            **get_types_from_msg(f"int8 status\n{short}_Result result", _msg_name(action, "GetResult_Response")),
        })


register(cdr.TYPESTORE)
_T = cdr.TYPESTORE.types


# -- the profile's section ------------------------------------------------------------------------
_FIELDS = {"interface", "node", "action", "joint_states", "joints", "speed", "force", "epsilon_inner",
           "epsilon_outer", "max_effort", "timeout_s"}


@dataclass(frozen=True)
class GripperSpec:
    """A profile's gripper.

    interface: ``franka_gripper`` (Move and Grasp goals on ``<node>/move``, ``<node>/grasp``) or
        ``gripper_command`` (GripperCommand goals on ``action``).
    node: franka_gripper's namespace of its actions, e.g. ``/fr3_gripper``; action: the GripperCommand action name.
    joint_states: the gripper's sensor_msgs/msg/JointState topic; joints: the two finger joints whose positions
        [m] sum to the width (empty: the first two positions of the message).
    speed [m/s] (<= 0.05), force [N] (<= 70) of a Grasp, epsilon_inner/outer [m] of a Grasp, max_effort [N] of a
    GripperCommand, timeout_s [s]: a goal not ended within it is a fault (0 < timeout_s <= 60).
    """

    interface: str
    joint_states: str
    node: str = ""
    action: str = ""
    joints: tuple[str, ...] = ()
    speed: float = MAX_SPEED
    force: float = 40.0
    epsilon_inner: float = 0.005
    epsilon_outer: float = MAX_WIDTH
    max_effort: float = 40.0
    timeout_s: float = 10.0

    def actions(self) -> dict[str, tuple[str, str]]:
        """Which goal goes where: ``move`` / ``grasp`` -> (ROS action name, action type)."""
        if self.interface == "franka_gripper":
            return {"move": (f"{self.node}/move", "franka_msgs/action/Move"),
                    "grasp": (f"{self.node}/grasp", "franka_msgs/action/Grasp")}
        pair = (self.action, "control_msgs/action/GripperCommand")
        return {"move": pair, "grasp": pair}


def parse_gripper(raw: Any, key_format: str, origin: str) -> GripperSpec:
    """Validate a profile's ``gripper`` section; ConfigError naming the bad field and the valid values."""
    where = f"profile {origin}: gripper"
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where} must be a map with 'interface' and 'joint_states', got {raw!r}")
    extra = set(raw) - _FIELDS
    if extra:
        raise ConfigError(f"{where} has unknown fields {sorted(extra)}; valid: {sorted(_FIELDS)}")
    if key_format != "ros2dds":
        raise ConfigError(f"{where}: only key_format 'ros2dds' is supported for the gripper, got {key_format!r}")
    interface = raw.get("interface")
    if interface not in INTERFACES:
        raise ConfigError(f"{where}.interface {interface!r} unknown; valid: {', '.join(INTERFACES)}")
    need = "node" if interface == "franka_gripper" else "action"
    other = "action" if need == "node" else "node"
    if other in raw:
        raise ConfigError(f"{where}: interface {interface} takes {need!r}, not {other!r}")
    try:
        name = rosnames.check_topic(raw.get(need))
        joint_states = rosnames.check_topic(raw.get("joint_states"))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    joints = raw.get("joints", [])
    if not isinstance(joints, list) or len(joints) not in (0, 2) or not all(isinstance(j, str) and j for j in joints):
        raise ConfigError(f"{where}.joints must be the two finger joint names (or absent), got {joints!r}")
    nums = {}
    for fname, hi in (("speed", MAX_SPEED), ("force", MAX_FORCE), ("epsilon_inner", MAX_WIDTH),
                      ("epsilon_outer", MAX_WIDTH), ("max_effort", MAX_FORCE), ("timeout_s", 60.0)):
        v = raw.get(fname, getattr(GripperSpec, fname))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 < v <= hi:
            raise ConfigError(f"{where}.{fname} {v!r} must be a number in (0, {hi:g}]")
        nums[fname] = float(v)
    return GripperSpec(interface=interface, joint_states=joint_states, joints=tuple(joints),
                       **{need: name}, **nums)


# -- CDR ------------------------------------------------------------------------------------------
def encode_goal(action: str, goal_id: bytes, width: float, spec: GripperSpec) -> bytes:
    """The ``send_goal`` request of ``action`` for a width [m] (clipped into the stroke), as CDR with its header."""
    w = min(max(float(width), 0.0), MAX_WIDTH)
    if action == "franka_msgs/action/Move":
        goal = _T["franka_msgs/msg/Move_Goal"](width=w, speed=spec.speed)
    elif action == "franka_msgs/action/Grasp":
        eps = _T["franka_msgs/msg/GraspEpsilon"](inner=spec.epsilon_inner, outer=spec.epsilon_outer)
        goal = _T["franka_msgs/msg/Grasp_Goal"](width=w, epsilon=eps, speed=spec.speed, force=spec.force)
    else:
        cmd = _T["control_msgs/msg/GripperCommand"](position=w / 2.0, max_effort=spec.max_effort)
        goal = _T["control_msgs/msg/GripperCommand_Goal"](command=cmd)
    uuid = _T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(goal_id, dtype=np.uint8).copy())
    name = _msg_name(action, "SendGoal_Request")
    return bytes(cdr.TYPESTORE.serialize_cdr(_T[name](goal_id=uuid, goal=goal), name))


def encode_result_request(action: str, goal_id: bytes) -> bytes:
    uuid = _T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(goal_id, dtype=np.uint8).copy())
    name = _msg_name(action, "GetResult_Request")
    return bytes(cdr.TYPESTORE.serialize_cdr(_T[name](goal_id=uuid), name))


def decode(payload: bytes, action: str, part: str) -> Any:
    """A ``SendGoal_Response`` or ``GetResult_Response`` of ``action``; CdrError if it does not decode."""
    name = _msg_name(action, part)
    if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1):
        raise cdr.CdrError(f"{name} payload lacks a CDR encapsulation header (got {bytes(payload[:4]).hex()})")
    try:
        return cdr.TYPESTORE.deserialize_cdr(bytes(payload), name)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, UnicodeDecodeError, ...
        raise cdr.CdrError(f"cannot deserialise {name}: {exc}") from None


def width_from_joint_state(msg: Any, joints: tuple[str, ...]) -> float | None:
    """The hand's width [m]: the two finger joints' positions summed (None if they are not in ``msg``)."""
    pos = np.asarray(msg.position, dtype=float)
    if joints:
        names = list(msg.name)
        if not all(j in names for j in joints) or len(pos) != len(names):
            return None
        value = float(sum(pos[names.index(j)] for j in joints))
    else:
        if len(pos) < 2:
            return None
        value = float(pos[0] + pos[1])
    return value if math.isfinite(value) else None


def gripper_keys(spec: GripperSpec, key: Callable[[str], str]) -> dict[str, tuple[str, str]]:
    """What the link uses (``--print-keys``): role -> (ROS name, Zenoh key)."""
    out = {"joint_states": (spec.joint_states, key(spec.joint_states))}
    for what, (name, _type) in spec.actions().items():
        for service in ("send_goal", "get_result"):
            ros = f"{name}/_action/{service}"
            out[f"{what} {service}"] = (ros, key(ros))
    return out


# -- the link -------------------------------------------------------------------------------------
class GripperLink:
    """The gripper of a profile on its own thread (see the module docstring).

    ``key(name)`` maps a ROS name to its Zenoh key (the profile's ``ros2dds`` mapping, prefix included).
    """

    def __init__(self, session: zenoh.Session, spec: GripperSpec, key: Callable[[str], str]) -> None:
        self.spec = spec
        self.session = session
        self._key = key
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._target: tuple[float, bool] | None = None
        self._closed = False
        self.width: float | None = None
        self.fault = ""
        self.counts: collections.Counter = collections.Counter()
        self._sub = session.declare_subscriber(key(spec.joint_states), self._on_joints)
        self._thread = threading.Thread(target=self._run, name="ros2-gripper", daemon=True)
        self._thread.start()

    def command(self, width: float, grasp: bool) -> bool:
        """Hand the newest target (``width`` [m], ``grasp``) to the thread; False (ignored) if not finite or after a
        fault."""
        if not math.isfinite(width):
            return False
        with self._lock:
            if self.fault or self._closed:
                return False
            self._target = (float(width), bool(grasp))
        self._wake.set()
        return True

    def counters(self) -> dict[str, int]:
        with self._lock:
            return {k: int(v) for k, v in self.counts.items()}

    def close(self) -> None:
        with self._lock:
            self._closed = True
        self._wake.set()
        try:
            self._sub.undeclare()
        except Exception as exc:  # the session may be closed already
            log.debug("gripper subscriber: %s", exc)
        # a goal in flight may wait up to timeout_s for its answer; the bridge's exit does not wait for it
        self._thread.join(timeout=1.0)

    # -- zenoh and the link's thread --------------------------------------------------------------
    def _on_joints(self, sample: zenoh.Sample) -> None:
        try:
            msg = cdr.decode(sample.payload.to_bytes(), "sensor_msgs/msg/JointState")
        except cdr.CdrError:
            with self._lock:
                self.counts["gripper_state_dropped"] += 1
            return
        width = width_from_joint_state(msg, self.spec.joints)
        with self._lock:
            if width is None:
                self.counts["gripper_state_dropped"] += 1
            else:
                self.width = min(max(width, 0.0), MAX_WIDTH)

    def _run(self) -> None:
        while True:
            self._wake.wait()
            with self._lock:
                self._wake.clear()
                if self._closed:
                    return
                target, self._target = self._target, None
            if target is None:
                continue
            outcome = self._goal(*target)
            with self._lock:
                self.counts[f"gripper_{outcome[0]}"] += 1
                if outcome[0] not in ("ok", "failed"):
                    self.fault = outcome[1][:200]
            if outcome[0] == "failed":
                log.warning("%s", outcome[1])
            elif outcome[0] != "ok":
                log.error("%s: the arm holds (plant_fault) until the bridge is restarted", outcome[1])

    def _call(self, key: str, payload: bytes) -> tuple[str, Any]:
        """One service call: ("ok", payload bytes) or (kind, text) with kind error / no_answer / timeout."""
        replies = []
        try:
            for reply in self.session.get(key, payload=payload, timeout=self.spec.timeout_s):
                replies.append(reply)
                break
        except Exception as exc:  # a closed session, a bad key
            return "error", f"query on {key} not sent: {exc}"
        if not replies:
            return "no_answer", f"no gripper service answered on {key} within {self.spec.timeout_s:g} s"
        reply = replies[0]
        if reply.ok is None:
            err = reply.err
            return "error", f"error reply on {key}: {(err.payload.to_string() if err is not None else '')[:120]}"
        return "ok", reply.ok.payload.to_bytes()

    def _goal(self, width: float, grasp: bool) -> tuple[str, str]:
        name, action = self.spec.actions()["grasp" if grasp else "move"]
        what = f"gripper {'grasp' if grasp else 'move'} to {width:.4f} m ({action} on {name})"
        with self._lock:
            self.counts["gripper_goals"] += 1
        goal_id = os.urandom(16)
        kind, got = self._call(self._key(f"{name}/_action/send_goal"), encode_goal(action, goal_id, width, self.spec))
        if kind != "ok":
            return kind, f"{what}: {got}"
        try:
            accepted = bool(decode(got, action, "SendGoal_Response").accepted)
        except cdr.CdrError as exc:
            return "undecodable", f"{what}: {exc}"
        if not accepted:
            return "rejected", f"{what}: goal rejected"
        kind, got = self._call(self._key(f"{name}/_action/get_result"), encode_result_request(action, goal_id))
        if kind != "ok":
            return kind, f"{what}: get_result: {got}"
        try:
            res = decode(got, action, "GetResult_Response")
        except cdr.CdrError as exc:
            return "undecodable", f"{what}: {exc}"
        error = str(getattr(res.result, "error", ""))
        if res.status == STATUS_SUCCEEDED:
            return "ok", what
        if res.status == STATUS_ABORTED and not error:
            return "failed", f"{what}: aborted (no object grasped, or the width not reached)"
        return "error", f"{what}: status {int(res.status)}{': ' + error[:120] if error else ''}"
