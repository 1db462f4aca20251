"""A fake franka_gripper behind zenoh-bridge-ros2dds, written with third-party CDR code only.

Its names are franka_gripper's (frankaemika/franka_ros2 17382961, ``src/gripper_action_server.cpp``): the actions
``move`` (franka_msgs/action/Move), ``grasp`` (franka_msgs/action/Grasp) and ``gripper_action``
(control_msgs/action/GripperCommand, width = 2 position) in the node's namespace, and ``joint_states`` with each
finger at ``width / 2``. Each action is served as zenoh-bridge-ros2dds routes it (``route_action_srv.rs``): the
queryables ``<action>/_action/send_goal`` and ``<action>/_action/get_result``.

The action plumbing is zenoh-ros-type 0.3.0's (``UUID``, ``ActionSendGoalResponse``, ``ActionResultRequest``);
zenoh-ros-type has neither franka_msgs nor control_msgs, so the goals and results are rosbags' CDR code fed the
upstream .action texts, copied below (a store of this module's own, not the bridge's).
"""

# no ``from __future__ import annotations``: pycdr2 reads the field annotations as types at class creation
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from zenoh_ros_type import Header, JointState, Time
from zenoh_ros_type.action import ActionResultRequest, ActionSendGoalResponse
from zenoh_ros_type.unique_identifier_msgs import UUID

# franka_ros2 franka_msgs/action/Move.action (bf42eeb6), Grasp.action and msg/GraspEpsilon.msg (452f473f);
# ros-controls/control_msgs action/GripperCommand.action (a6981ee1) and msg/GripperCommand.msg
UPSTREAM = {
    "franka_msgs/action/Move": "float64 width  # [m]\nfloat64 speed  # [m/s]\n---\nbool success\n"
                               "string error\n---\nfloat64 current_width # [m]\n",
    "franka_msgs/action/Grasp": "float64 width # [m]\nGraspEpsilon epsilon\nfloat64 speed # [m/s]\n"
                                "float64 force # [N]\n---\nbool success\nstring error\n---",
    "control_msgs/action/GripperCommand": "GripperCommand command\n---\nfloat64 position  # The current gripper "
                                          "gap size (in meters)\nfloat64 effort\nbool stalled\nbool reached_goal\n---\n"
                                          "float64 position\nfloat64 effort\nbool stalled\nbool reached_goal\n",
}
STORE = get_typestore(Stores.ROS2_HUMBLE)
STORE.register(get_types_from_msg("float64 inner # [m]\nfloat64 outer # [m]", "franka_msgs/msg/GraspEpsilon"))
STORE.register(get_types_from_msg("float64 position\nfloat64 max_effort", "control_msgs/msg/GripperCommand"))
for _action, _text in UPSTREAM.items():
    _pkg, _, _name = _action.split("/")
    _goal, _result, _ = _text.split("---")
    STORE.register({**get_types_from_msg(_goal, f"{_pkg}/msg/{_name}Goal"),
                    **get_types_from_msg(_result, f"{_pkg}/msg/{_name}Result")})
    # the get_result response, as rosidl builds it from an action: GoalStatus' int8 status, then the result
    STORE.register(get_types_from_msg(f"int8 status\n{_name}Result result", f"{_pkg}/msg/{_name}ResultResponse"))
STATUS_SUCCEEDED, STATUS_ABORTED = 4, 6


def _t(action: str, part: str) -> str:
    pkg, _, name = action.split("/")
    return f"{pkg}/msg/{name}{part}"


def _stamp() -> Time:
    sec, nsec = divmod(time.time_ns(), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


class FakeGripper:
    """Serves franka_gripper's actions on ``session`` and publishes its joint states at ``rate_hz``.

    answer: ``ok`` (accept, move the fingers, SUCCEEDED), ``reject`` (the goal not accepted) or ``error``
    (accepted, then ABORTED with a libfranka error text).
    """

    def __init__(self, session: zenoh.Session, ns: str = "fr3_gripper", answer: str = "ok", width: float = 0.06,
                 rate_hz: float = 50.0) -> None:
        self.session, self.answer, self.width, self.rate_hz = session, answer, width, rate_hz
        self.joints = ["fr3_finger_joint1", "fr3_finger_joint2"]
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.goals: list[tuple[str, object]] = []   # (action type, decoded goal)
        self.results: dict[bytes, tuple[str, int, object]] = {}
        self.result_requests = 0
        self.decode_errors = 0
        self.ents = []
        for name, action in (("move", "franka_msgs/action/Move"), ("grasp", "franka_msgs/action/Grasp"),
                             ("gripper_action", "control_msgs/action/GripperCommand")):
            self.ents.append(session.declare_queryable(f"{ns}/{name}/_action/send_goal",
                                                       lambda q, a=action: self._send_goal(q, a)))
            self.ents.append(session.declare_queryable(f"{ns}/{name}/_action/get_result", self._get_result))
        self.pub = session.declare_publisher(f"{ns}/joint_states")
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send_goal(self, query: zenoh.Query, action: str) -> None:
        payload = query.payload.to_bytes()
        try:
            goal_id = bytes(UUID.deserialize(payload[:20]).uuid)   # header + the 16-byte goal id
            goal = STORE.deserialize_cdr(payload[:4] + payload[20:], _t(action, "Goal"))  # 8-aligned: same layout
        except Exception:
            with self._lock:
                self.decode_errors += 1
            return
        with self._lock:
            self.goals.append((action, goal))
        accept = self.answer != "reject"
        if accept:
            width = 2.0 * goal.command.position if action.startswith("control_msgs") else goal.width
            if self.answer == "ok":
                with self._lock:
                    self.width = width
            with self._lock:
                self.results[goal_id] = (action, STATUS_SUCCEEDED if self.answer == "ok" else STATUS_ABORTED, width)
        query.reply(query.key_expr, ActionSendGoalResponse(accept=accept, timestamp=_stamp()).serialize())

    def _get_result(self, query: zenoh.Query) -> None:
        try:
            goal_id = bytes(ActionResultRequest.deserialize(query.payload.to_bytes()).goal_id.uuid)
            with self._lock:
                action, status, width = self.results[goal_id]
        except Exception:
            with self._lock:
                self.decode_errors += 1
            return
        with self._lock:
            self.result_requests += 1
        ok = status == STATUS_SUCCEEDED
        if action.startswith("control_msgs"):
            result = STORE.types[_t(action, "Result")](position=width / 2, effort=0.0, stalled=False, reached_goal=ok)
        else:
            result = STORE.types[_t(action, "Result")](success=ok, error="" if ok else "libfranka: command failed")
        name = _t(action, "ResultResponse")
        msg = STORE.types[name](status=status, result=result)
        query.reply(query.key_expr, bytes(STORE.serialize_cdr(msg, name)))

    def _run(self) -> None:
        deadline = time.monotonic() + 120.0  # bounded even if a test forgets to stop it
        while not self._stop.is_set() and time.monotonic() < deadline:
            with self._lock:
                half = self.width / 2
            # franka_gripper puts width / 2 on each finger; unequal halves here check that the two are summed
            js = JointState(header=Header(stamp=_stamp(), frame_id=""), name=self.joints,
                            position=[half + 0.001, half - 0.001], velocity=[0.0, 0.0], effort=[0.0, 0.0])
            self.pub.put(js.serialize())
            self._stop.wait(1.0 / self.rate_hz)

    def seen(self) -> list[tuple[str, object]]:
        with self._lock:
            return list(self.goals)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for ent in [*self.ents, self.pub]:
            ent.undeclare()
