"""A fake ROS side on loopback and helpers to run the bridge as a real process.

:class:`FakeRos` is a Zenoh session that publishes JointState / PoseStamped /
WrenchStamped CDR on a profile's state keys (as zenoh-bridge-ros2dds would) and
records every sample that arrives on the profile's command keys. All traffic
stays on 127.0.0.1 with multicast scouting off; every wait is bounded.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.ros2_bridge import cdr, franka_msgs
from services.ros2_bridge.profiles import Profile
from services.session import SessionOptions, open_session
from tests.polling import wait_for  # noqa: F401  (the tests of this folder import it from here)

ROOT = Path(__file__).resolve().parents[2]
POS = np.array([0.4, 0.05, 0.45])
QUAT_WXYZ = np.array([0.0, 1.0, 0.0, 0.0])
Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"




class FakeRos:
    """The robot's side of zenoh-bridge-ros2dds: state out at ``rate_hz``, command samples recorded."""

    def __init__(self, profile: Profile, port: int, rate_hz: float = 200.0, publishing: bool = True) -> None:
        self.profile = profile
        self.session = open_session(SessionOptions(listen=(endpoint(port),)))
        self.rate_hz = rate_hz
        self.publishing = threading.Event()
        if publishing:
            self.publishing.set()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.received: list[tuple[str, float, bytes, bytes | None]] = []  # role, t, payload, attachment
        self.subs = []
        for role in ("command.equilibrium_pose", "command.stiffness", "command.nullspace"):
            key = profile.key(role)
            if key is not None:
                self.subs.append(self.session.declare_subscriber(key, self._recorder(role)))
        self.pubs = {r: self.session.declare_publisher(profile.key(r)) for r in profile.topics
                     if r.startswith("state.")}
        self.pos = POS.copy()
        self.robot_mode = franka_msgs.MODE_MOVE   # what a state.robot_state topic reports
        self.robot_errors: set[str] = set()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _recorder(self, role: str):
        def on_sample(sample) -> None:
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            with self._lock:
                self.received.append((role, time.monotonic(), sample.payload.to_bytes(), att))
        return on_sample

    def _run(self) -> None:
        names = list(self.profile.joint_names) + ["panda_finger_joint1"]
        deadline = time.monotonic() + 120.0  # bounded even if a test forgets to stop it
        while not self._stop.is_set() and time.monotonic() < deadline:
            if self.publishing.is_set():
                t_ns = time.time_ns()
                js = cdr.joint_state(names, [*Q, 0.04], [0.0] * 8, [0.0] * 8, t_ns)
                pose = cdr.pose_stamped(self.pos, QUAT_WXYZ, "panda_link0", t_ns)
                self.pubs["state.joint_states"].put(cdr.encode(js, "sensor_msgs/msg/JointState"))
                self.pubs["state.pose"].put(cdr.encode(pose, "geometry_msgs/msg/PoseStamped"))
                if "state.wrench" in self.pubs:
                    w = cdr.wrench_stamped([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], "panda_link0", t_ns)
                    self.pubs["state.wrench"].put(cdr.encode(w, "geometry_msgs/msg/WrenchStamped"))
                if "state.robot_state" in self.pubs:
                    rs = franka_msgs.new_state(robot_mode=self.robot_mode, current_errors=set(self.robot_errors),
                                               stamp_ns=t_ns)
                    self.pubs["state.robot_state"].put(bytes(franka_msgs.TYPESTORE.serialize_cdr(
                        rs, franka_msgs.TYPENAME)))
            self._stop.wait(1.0 / self.rate_hz)

    def messages(self, role: str, since: float = -np.inf) -> list[Any]:
        """Decoded command messages of ``role`` received after ``since`` (monotonic [s])."""
        typename = self.profile.topics[role].type
        with self._lock:
            raw = [p for r, t, p, _ in self.received if r == role and t > since]
        return [cdr.TYPESTORE.deserialize_cdr(p, typename) for p in raw]

    def count(self) -> int:
        with self._lock:
            return len(self.received)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for ent in [*self.subs, *self.pubs.values()]:
            ent.undeclare()
        self.session.close()


class Proc:
    """A service run as a real process; stdout lines are collected by a thread."""

    def __init__(self, args: list[str]) -> None:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.p = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.err: list[str] = []
        self._threads = [threading.Thread(target=self._pump, args=(self.p.stdout, self.lines), daemon=True),
                         threading.Thread(target=self._pump, args=(self.p.stderr, self.err), daemon=True)]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream, sink: list[str]) -> None:
        for line in stream:
            sink.append(line.rstrip("\n"))

    def stop(self, timeout: float = 20.0) -> int:
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(timeout=timeout)
        for t in self._threads:
            t.join(timeout=1.0)
        return self.p.returncode


@pytest.fixture
def ports():
    return [free_port() for _ in range(4)]
