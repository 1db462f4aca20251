"""A fake human_friendly arm with physics behind zenoh-bridge-ros2dds, written with third-party CDR code only.

The controller is franzesegiovanni/franka_human_friendly_controllers ``a41a164``
(``src/cartesian_variable_impedance_controller.cpp``): it subscribes ``/equilibrium_pose``
(PoseStamped) and ``/stiffness`` (Float32MultiArray ``[kx, ky, kz, krx, kry, krz, k_ns]``, assigned
each update, L280-282), and publishes ``/cartesian_pose`` (no header stamp) and ``/force_torque_ext``;
franka_ros publishes ``/joint_states``. Keys as zenoh-bridge-ros2dds maps them (the name without its
leading slash). Messages are built and decoded with ``zenoh-ros-type``'s classes only.

The arm is the closed-form model of a Cartesian impedance controller on a point mass m [kg] per axis:

    m p̈ = K (p_eq − p) − D ṗ + F_push,    D = 2 √(K m) + d_min

(critical damping, as the controller's ``2 √K`` on a unit-mass Λ), integrated semi-implicitly at 1 ms
of **robot time** (:attr:`FakeArm.t`, the arm's own clock); each loop iteration advances the robot time by
the wall time elapsed since the previous one (whole milliseconds, at most 20: a stalled machine slows the
arm's clock instead of making it jump), as a real arm's clock runs with the wall clock, and publishes once.
A push is a constant force on a window of robot time (:meth:`FakeArm.push`). Every step is logged (robot
time, position, equilibrium in force) for the tests to read.

``/joint_states`` goes out once an iteration by default; ``joint_rate_hz`` publishes it at that rate of robot
time instead (franka_ros's joint_state_publisher: 30 Hz; a ros2_control joint_state_broadcaster: 1 kHz, up to
:data:`MAX_STEPS` samples in one iteration's burst), each stamped with the wall clock.
"""

# no ``from __future__ import annotations``: pycdr2 reads the field annotations as types at class creation
import struct
import threading
import time

import numpy as np
from zenoh_ros_type import (Float32MultiArray, Header, JointState, MultiArrayLayout, Point, Pose, PoseStamped,
                            Quaternion, Time, Vector3, Wrench, WrenchStamped)

from services.session import SessionOptions, open_session

JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
STEP_S = 0.001
STEPS_PER_ITERATION = 5  # the loop's period [ms of wall time]
MAX_STEPS = 20
STALL_S = 0.03  # a loop iteration this long after the previous one is counted as the arm's own stall [s]


def restamp(payload: bytes, t_ns: int) -> bytes:
    """A stamped message's CDR as zenoh-ros-type serialises it (little-endian) with its header stamp set to ``t_ns``
    [ns since the epoch]: the header is the message's first field, its stamp first in it (``sec`` int32,
    ``nanosec`` uint32, right after the 4-byte encapsulation header). tests/ros2_bridge/test_state_topics.py checks
    it against zenoh-ros-type's own deserialisation."""
    if payload[:2] != b"\x00\x01":
        raise ValueError(f"not little-endian CDR: {payload[:4].hex()}")
    out = bytearray(payload)
    struct.pack_into("<iI", out, 4, *divmod(int(t_ns), 1_000_000_000))
    return bytes(out)


def _stamp() -> Time:
    sec, nsec = divmod(time.time_ns(), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


class FakeArm:
    """The arm (see the module docstring): starts at ``pos`` with no stiffness until the bridge sends one."""

    def __init__(self, port: int, pos: np.ndarray, quat_wxyz: np.ndarray, q: np.ndarray, mass: float = 2.0,
                 d_min: float = 1.0, joint_rate_hz: float = 0.0, run_s: float = 180.0) -> None:
        self.joint_period = 1.0 / joint_rate_hz if joint_rate_hz > 0 else 0.0
        self._next_joint = 0.0
        self.joint_samples = 0
        self.run_s = float(run_s)
        self.session = open_session(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)))
        self.mass, self.d_min = float(mass), float(d_min)
        self.p = np.array(pos, dtype=float)
        self.v = np.zeros(3)
        self.quat = np.array(quat_wxyz, dtype=float)
        self.q = np.array(q, dtype=float)
        self.dq = np.zeros(7)
        self.p_eq = self.p.copy()   # the controller starts at the measured pose
        self.k = np.zeros(3)
        self.t = 0.0
        self.decode_errors = 0
        self.received_eq: list[np.ndarray] = []  # every equilibrium position received, in order [m]
        self.stalls: list[tuple[float, float]] = []  # (wall clock [s], gap [s]) of loop iterations over STALL_S apart
        self.equilibria = 0
        self.log: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []  # (t, p, p_eq, k)
        self._push: tuple[np.ndarray, float, float] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.ents = [self.session.declare_subscriber("equilibrium_pose", self._on_pose),
                     self.session.declare_subscriber("stiffness", self._on_stiffness)]
        self.pub_pose = self.session.declare_publisher("cartesian_pose")
        self.pub_joints = self.session.declare_publisher("joint_states")
        self.pub_wrench = self.session.declare_publisher("force_torque_ext")
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # -- the controller's inputs -------------------------------------------------------------------
    def _on_pose(self, sample) -> None:
        try:
            msg = PoseStamped.deserialize(sample.payload.to_bytes())
        except Exception:
            with self._lock:
                self.decode_errors += 1
            return
        p = msg.pose.position
        with self._lock:
            self.p_eq = np.array([p.x, p.y, p.z])
            self.equilibria += 1
            if len(self.received_eq) < 100_000:
                self.received_eq.append(self.p_eq)

    def _on_stiffness(self, sample) -> None:
        try:
            msg = Float32MultiArray.deserialize(sample.payload.to_bytes())
        except Exception:
            with self._lock:
                self.decode_errors += 1
            return
        with self._lock:
            self.k = np.clip(np.array(msg.data[:3], dtype=float), 0.0, 4000.0)  # the controller's clamp

    # -- physics and state -------------------------------------------------------------------------
    def _run(self) -> None:
        deadline = time.monotonic() + self.run_s  # bounded even if a test forgets to stop it
        wall = time.monotonic()
        last = time.monotonic()
        while not self._stop.is_set() and time.monotonic() < deadline:
            now = time.monotonic()
            if now - last > STALL_S and len(self.stalls) < 10_000:
                self.stalls.append((time.time(), now - last))
            last = now
            steps = min(MAX_STEPS, max(1, round((now - wall) / STEP_S)))
            wall += steps * STEP_S if steps < MAX_STEPS else now - wall
            with self._lock:
                for _ in range(steps):
                    f = np.zeros(3)
                    if self._push is not None and self._push[1] <= self.t < self._push[2]:
                        f = self._push[0]
                    d = 2.0 * np.sqrt(self.k * self.mass) + self.d_min
                    a = (self.k * (self.p_eq - self.p) - d * self.v + f) / self.mass
                    self.v = self.v + a * STEP_S
                    self.p = self.p + self.v * STEP_S
                    self.t += STEP_S
                self.log.append((self.t, self.p.copy(), self.p_eq.copy(), self.k.copy()))
                p, quat, q, dq, force = self.p.copy(), self.quat.copy(), self.q.copy(), self.dq.copy(), f.copy()
            w, x, y, z = (float(c) for c in quat)
            pose = PoseStamped(header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),  # as the controller: no stamp
                               pose=Pose(position=Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                         orientation=Quaternion(x=x, y=y, z=z, w=w)))
            st = _stamp()
            js = JointState(header=Header(stamp=st, frame_id=""), name=JOINTS + ["panda_finger_joint1"],
                            position=[float(c) for c in q] + [0.04], velocity=[float(c) for c in dq] + [0.0],
                            effort=[0.0] * 8)
            n_joint = 1
            if self.joint_period:  # the joint topic's own rate, in robot time
                n_joint = 0
                with self._lock:
                    t_now = self.t
                while self._next_joint <= t_now + 1e-9 and n_joint < MAX_STEPS:
                    self._next_joint += self.joint_period
                    n_joint += 1
                if self._next_joint <= t_now:  # a stall longer than MAX_STEPS samples: no catch-up burst
                    self._next_joint = t_now + self.joint_period
            wr = WrenchStamped(header=Header(stamp=st, frame_id="panda_link0"),
                               wrench=Wrench(force=Vector3(x=float(force[0]), y=float(force[1]), z=float(force[2])),
                                             torque=Vector3(x=0.0, y=0.0, z=0.0)))
            self.pub_pose.put(pose.serialize())
            joints = js.serialize()  # once an iteration (38 us): 1000 a second starved this loop on a busy machine
            for k in range(n_joint):  # a burst: each sample stamped at its own millisecond, the last one now
                if k < n_joint - 1:
                    self.pub_joints.put(restamp(joints, time.time_ns() - (n_joint - 1 - k) * 1_000_000))
                else:
                    self.pub_joints.put(joints)
            self.joint_samples += n_joint
            self.pub_wrench.put(wr.serialize())
            self._stop.wait(STEP_S * STEPS_PER_ITERATION)

    def push(self, force, duration: float) -> float:
        """A constant ``force`` (3,) [N] from the next step on, for ``duration`` [s] of robot time; its start [s]."""
        with self._lock:
            t0 = self.t
            self._push = (np.asarray(force, dtype=float), t0, t0 + duration)
        return t0

    def set_joints(self, q=None, dq=None) -> None:
        with self._lock:
            if q is not None:
                self.q = np.asarray(q, dtype=float)
            if dq is not None:
                self.dq = np.asarray(dq, dtype=float)

    def now(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """(robot time [s], position, equilibrium, stiffness) now."""
        with self._lock:
            return self.t, self.p.copy(), self.p_eq.copy(), self.k.copy()

    def between(self, t0: float, t1: float) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
        with self._lock:
            return [e for e in self.log if t0 <= e[0] <= t1]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for ent in [*self.ents, self.pub_pose, self.pub_joints, self.pub_wrench]:
            ent.undeclare()
        self.session.close()


def main() -> int:
    """``python -m tests.ros2_bridge.fake_arm --port P [--joint-rate HZ] [--seconds S] [--realtime PRIO]``: the arm in a process of its
    own (for :mod:`tests.ros2_bridge.freshness_runs`); prints ``ready`` once it publishes and, when it ends
    (after ``--seconds`` or on a ``quit`` line on stdin), one JSON line with its joint sample count and robot time, and its own stalls (wall clock, gap [s]: loop
    iterations more than :data:`STALL_S` apart; SIGTERM ends it too)."""
    import argparse
    import json
    import signal
    import sys

    from .conftest import POS, Q, QUAT_WXYZ

    ap = argparse.ArgumentParser(prog="python -m tests.ros2_bridge.fake_arm")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--joint-rate", type=float, default=0.0)
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--realtime", type=int, default=0, metavar="PRIO",
                    help="run under SCHED_FIFO at this priority, as a robot's controller runs (0: the default "
                         "scheduler; refused without CAP_SYS_NICE, then reported and run without)")
    args = ap.parse_args()
    realtime = "off"
    if args.realtime > 0:  # before the session opens: its threads inherit the policy
        import os

        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.realtime))
            realtime = f"SCHED_FIFO {args.realtime}"
        except (OSError, AttributeError) as exc:
            realtime = f"refused: {exc}"
    arm = FakeArm(args.port, POS, QUAT_WXYZ, Q, joint_rate_hz=args.joint_rate, run_s=args.seconds)
    print("ready", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())  # a terminate still prints the summary
    threading.Thread(target=lambda: done.set() if sys.stdin.readline().strip() == "quit" else None,
                     daemon=True).start()  # EOF (no stdin): run the full --seconds
    done.wait(args.seconds)
    samples, t, stalls = arm.joint_samples, arm.t, list(arm.stalls)
    arm.close()
    print(json.dumps({"joint_samples": samples, "robot_time_s": round(t, 3), "realtime": realtime,
                      "stalls": [(round(w, 3), round(g, 4)) for w, g in stalls]}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
