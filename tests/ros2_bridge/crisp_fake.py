"""A fake CRISP robot behind zenoh-bridge-ros2dds, written with third-party CDR code only.

Its topic and service names are CRISP's own (utiasDSL/crisp_controllers 80935489:
``src/cartesian_controller.cpp`` subscribes ``target_pose`` (PoseStamped) and
``target_joint`` (JointState); ``src/pose_broadcaster.cpp`` publishes
``current_pose``; joint_state_broadcaster publishes ``joint_states``; the stiffness
parameters are those of ``src/cartesian_impedance_controller.yaml``), mapped to keys
as zenoh-bridge-ros2dds does (the name without its leading slash). Messages are
built and decoded with ``zenoh-ros-type``'s classes; ``rcl_interfaces/srv/SetParameters``
is not among them, so its request and response are declared here on the same base
(pycdr2's ``IdlStruct``, CycloneDDS's IDL layer), transcribed from ros2/rcl_interfaces
2.2.0 ``srv/SetParameters.srv``, ``msg/Parameter.msg``, ``msg/ParameterValue.msg`` and
``msg/SetParametersResult.msg``. Nothing here uses the bridge's own CDR code.
"""

# no ``from __future__ import annotations``: pycdr2 reads the field annotations as types at class creation
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh
from pycdr2 import IdlStruct
from pycdr2.types import float64, int64, sequence, uint8
from zenoh_ros_type import Header, JointState, Point, Pose, PoseStamped, Quaternion, Time

from services.session import SessionOptions, open_session

JOINTS = [f"fr3_joint{i}" for i in range(1, 8)]
SERVICE_KEY = "cartesian_impedance_controller/set_parameters"
STIFFNESS_PARAMETERS = ("task.k_pos_x", "task.k_pos_y", "task.k_pos_z", "task.k_rot_x", "task.k_rot_y",
                        "task.k_rot_z", "nullspace.stiffness")
PARAMETER_DOUBLE = 3


@dataclass
class ParameterValue(IdlStruct, typename="rcl_interfaces/msg/ParameterValue"):
    type: uint8
    bool_value: bool
    integer_value: int64
    double_value: float64
    string_value: str
    byte_array_value: sequence[uint8]
    bool_array_value: sequence[bool]
    integer_array_value: sequence[int64]
    double_array_value: sequence[float64]
    string_array_value: sequence[str]


@dataclass
class Parameter(IdlStruct, typename="rcl_interfaces/msg/Parameter"):
    name: str
    value: ParameterValue


@dataclass
class SetParametersRequest(IdlStruct, typename="rcl_interfaces/srv/SetParameters_Request"):
    parameters: sequence[Parameter]


@dataclass
class SetParametersResult(IdlStruct, typename="rcl_interfaces/msg/SetParametersResult"):
    successful: bool
    reason: str


@dataclass
class SetParametersResponse(IdlStruct, typename="rcl_interfaces/srv/SetParameters_Response"):
    results: sequence[SetParametersResult]


def _stamp() -> Time:
    sec, nsec = divmod(time.time_ns(), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


class FakeCrisp:
    """State out at ``rate_hz``; target_pose / target_joint decoded; set_parameters answered per ``answer``.

    answer: ``ok`` (every parameter accepted and applied), ``reject`` (``successful: false``),
    ``garbage`` (a reply that is not CDR), ``silent`` (a queryable that never replies) or ``absent``
    (no queryable at all).
    """

    def __init__(self, port: int, pos: np.ndarray, quat_wxyz: np.ndarray, q: np.ndarray, answer: str = "ok",
                 rate_hz: float = 200.0, publishing: bool = True) -> None:
        self.session = open_session(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)))
        self.pos, self.quat, self.q = pos.copy(), quat_wxyz.copy(), q.copy()
        self.answer = answer
        self.rate_hz = rate_hz
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.publishing = threading.Event()  # state goes out only while set
        if publishing:
            self.publishing.set()
        self.targets: list[tuple[float, PoseStamped]] = []
        self.joint_targets: list[JointState] = []
        self.requests: list[tuple[float, list[tuple[str, int, float]]]] = []
        self.parameters: dict[str, float] = {}   # what the controller holds after accepted calls
        self.decode_errors = 0
        self._open_queries: list[zenoh.Query] = []
        self.ents = [self.session.declare_subscriber("target_pose", self._on_target),
                     self.session.declare_subscriber("target_joint", self._on_joint_target)]
        if answer != "absent":
            self.ents.append(self.session.declare_queryable(SERVICE_KEY, self._on_query))
        self.pub_pose = self.session.declare_publisher("current_pose")
        self.pub_joints = self.session.declare_publisher("joint_states")
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # -- the controller's inputs -------------------------------------------------------------------
    def _on_target(self, sample: zenoh.Sample) -> None:
        try:
            msg = PoseStamped.deserialize(sample.payload.to_bytes())
        except Exception:
            with self._lock:
                self.decode_errors += 1
            return
        with self._lock:
            self.targets.append((time.monotonic(), msg))

    def _on_joint_target(self, sample: zenoh.Sample) -> None:
        try:
            msg = JointState.deserialize(sample.payload.to_bytes())
        except Exception:
            with self._lock:
                self.decode_errors += 1
            return
        with self._lock:
            self.joint_targets.append(msg)

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            req = SetParametersRequest.deserialize(query.payload.to_bytes())
        except Exception:
            with self._lock:
                self.decode_errors += 1
            return
        params = [(p.name, int(p.value.type), float(p.value.double_value)) for p in req.parameters]
        with self._lock:
            self.requests.append((time.monotonic(), params))
        if self.answer == "silent":  # keep the query open, as a bridge waiting on DDS does (a dropped one ends)
            with self._lock:
                self._open_queries.append(query)
            return
        if self.answer == "garbage":
            query.reply(query.key_expr, b"\x07not cdr")
            return
        ok = self.answer == "ok"
        results = [SetParametersResult(successful=ok, reason="" if ok else f"Parameter '{n}' rejected by the test")
                   for n, _, _ in params]
        if ok:
            with self._lock:
                self.parameters.update({n: v for n, _, v in params})
        query.reply(query.key_expr, SetParametersResponse(results=results).serialize())

    # -- the robot's state -------------------------------------------------------------------------
    def _run(self) -> None:
        deadline = time.monotonic() + 120.0  # bounded even if a test forgets to stop it
        while not self._stop.is_set() and time.monotonic() < deadline:
            if not self.publishing.is_set():
                self._stop.wait(1.0 / self.rate_hz)
                continue
            with self._lock:
                pos, quat, q = self.pos.copy(), self.quat.copy(), self.q.copy()
            st = _stamp()
            w, x, y, z = (float(v) for v in quat)
            pose = PoseStamped(header=Header(stamp=st, frame_id="base"),
                               pose=Pose(position=Point(x=float(pos[0]), y=float(pos[1]), z=float(pos[2])),
                                         orientation=Quaternion(x=x, y=y, z=z, w=w)))
            js = JointState(header=Header(stamp=st, frame_id=""), name=JOINTS + ["fr3_finger_joint1"],
                            position=[float(v) for v in q] + [0.04], velocity=[0.0] * 8, effort=[0.0] * 8)
            self.pub_pose.put(pose.serialize())
            self.pub_joints.put(js.serialize())
            self._stop.wait(1.0 / self.rate_hz)

    def move_to(self, pos: np.ndarray) -> None:
        with self._lock:
            self.pos = np.asarray(pos, dtype=float).copy()

    # -- what the tests read -----------------------------------------------------------------------
    def target_positions(self, since: float = -np.inf) -> list[np.ndarray]:
        with self._lock:
            return [np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])
                    for t, m in self.targets if t > since]

    def calls(self, since: float = -np.inf) -> list[dict[str, tuple[int, float]]]:
        with self._lock:
            return [{n: (ty, v) for n, ty, v in params} for t, params in self.requests if t > since]

    def held(self) -> dict[str, float]:
        with self._lock:
            return dict(self.parameters)

    def close(self) -> None:
        self._open_queries.clear()
        self._stop.set()
        self._thread.join(timeout=2.0)
        for ent in [*self.ents, self.pub_pose, self.pub_joints]:
            ent.undeclare()
        self.session.close()
