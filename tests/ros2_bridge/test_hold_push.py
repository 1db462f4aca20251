"""Every hold holds its pose on the ROS 2 path: a 10 N push during each kind of hold, against a fake arm with physics.

The arm (:mod:`.fake_arm`, zenoh-ros-type CDR only) is a critically damped point mass under the
human_friendly controller's law; the bridge is a real process. Each hold kind -- ``not_resumed``, the
policy's own ``hold`` mode, ``command_timeout``, ``policy_lost``, ``hold_only`` -- gets a 10 N push
for 0.5 s of robot time. Oracle: the spring pulls back to the pose the hold began at, so 1.5 s of
robot time after the release the arm is within 10 mm of it, and the equilibrium it received never
moved during the push. (A hold that re-centres on the measured pose every tick fails both: the
equilibrium follows the arm, which never comes back.)
"""

from __future__ import annotations

import contextlib
import threading

import numpy as np

from services.session import Node, SessionOptions

from .conftest import POS, Q, QUAT_WXYZ, Proc, endpoint, wait_for
from .fake_arm import FakeArm

PUSH_N = np.array([10.0, 0.0, 0.0])
PUSH_S, AFTER_S, TOL_M = 0.5, 1.5, 0.010


class Client:
    """A node named ``name`` (``policy``: its liveliness token is the policy's) that records plant_status."""

    def __init__(self, name: str, opts: SessionOptions) -> None:
        self.node = Node(name, opts)
        self.keys = self.node.keys
        self.status: list[dict] = []
        self.make = None
        self._lock = threading.Lock()
        self.cmd = self.node.sender(self.keys.cmd_impedance, "impedance")
        self.node.subscribe(self.keys.plant_status, "plant_status", self._on_status)
        self.node.subscribe(self.keys.state, "state", self._on_state)

    def _on_status(self, _key, msg) -> None:
        with self._lock:
            self.status.append(msg)

    def _on_state(self, _key, msg) -> None:
        make = self.make
        if make is not None:
            self.cmd.send(make(msg))

    def reason(self) -> str | None:
        with self._lock:
            return self.status[-1]["hold_reason"] if self.status else None

    def resume(self) -> None:
        def resumed():
            try:
                return self.node.request(self.keys.plant_ctl("resume"), timeout=10.0).get("ok")
            except ConnectionError:
                return False
        wait_for(resumed, 60.0, "the bridge answering plant/ctl/resume", step=0.5)


def command(state: dict, mode: str = "impedance", k: float = 600.0) -> dict:
    return {"t": state["t"], "state_seq": state["seq"], "mode": mode, "attractor": np.asarray(state["tcp_pos"]),
            "attractor_quat": None, "stiffness": np.full(3, k), "nullspace_q": None, "nullspace_stiffness": 0.0}


@contextlib.contextmanager
def arm_rig(ports, *extra: str):
    arm = FakeArm(ports[0], POS, QUAT_WXYZ, Q)
    bridge = Proc(["-m", "services.ros2_bridge", "--insecure-loopback", "--profile", "human_friendly",
                   "--listen", endpoint(ports[1]),
                   "--connect", endpoint(ports[0]), "--max-state-age", "0.2", *extra])
    watcher = Client("watcher", SessionOptions(listen=(endpoint(ports[3]),), connect=(endpoint(ports[1]),)))
    try:
        yield arm, bridge, watcher
    finally:
        watcher.node.close()
        rc = bridge.stop()
        arm.close()
        assert rc in (0, -15), "\n".join(bridge.err[-20:])


def wait_reason(client: Client, code: str, timeout: float = 20.0) -> str:
    return wait_for(lambda: (lambda r: r if r is not None and r.split(":", 1)[0] == code else None)(client.reason()),
                    timeout, f"hold reason {code!r}")


def push_and_measure(arm: FakeArm) -> tuple[float, float, float]:
    """Push, wait 2 s of robot time; (peak deflection, distance 1.5 s after release, equilibrium motion) [m]."""
    n = arm.equilibria  # a command sent before the hold may still be on its way: take the hold's own pose
    wait_for(lambda: arm.equilibria >= n + 3, 10.0, "the hold's equilibrium at the controller")
    t0, _, p_hold, _ = arm.now()
    start = arm.push(PUSH_N, PUSH_S)
    wait_for(lambda: arm.now()[0] >= start + PUSH_S + AFTER_S + 0.01, 60.0, "2 s of robot time")
    log = arm.between(start, start + PUSH_S + AFTER_S)
    peak = max(float(np.linalg.norm(p - p_hold)) for _, p, _, _ in log)
    end = float(np.linalg.norm(log[-1][1] - p_hold))
    eq_moved = max(float(np.linalg.norm(e - p_hold)) for _, _, e, _ in log)
    return peak, end, eq_moved


def check(arm: FakeArm, kind: str, results: dict) -> None:
    peak, end, eq_moved = push_and_measure(arm)
    results[kind] = (peak, end, eq_moved)
    assert peak > 0.05, f"{kind}: the push moved the arm only {1e3 * peak:.1f} mm (no push?)"
    assert eq_moved < 1e-6, f"{kind}: the hold's equilibrium moved {1e3 * eq_moved:.1f} mm during the push"
    assert end < TOL_M, f"{kind}: {1e3 * end:.1f} mm from the hold pose 1.5 s after the push (peak {1e3 * peak:.0f} mm)"


def test_a_push_during_every_hold_comes_back_to_the_hold_pose(ports):
    results: dict = {}
    with arm_rig(ports) as (arm, bridge, watcher):
        wait_reason(watcher, "not_resumed", 60.0)
        wait_for(lambda: np.all(arm.now()[3] == 50.0), 20.0, "the hold stiffness at the controller")
        check(arm, "not_resumed", results)

        pol = Client("policy", SessionOptions(listen=(endpoint(ports[2]),),
                                              connect=(endpoint(ports[1]), endpoint(ports[0]))))
        pol.resume()
        pol.make = lambda st: command(st, mode="hold")   # the policy's own hold: forwarded, not a safe hold
        wait_for(lambda: watcher.reason() == "", 20.0, "the policy's hold forwarded")
        check(arm, "policy hold", results)

        pol.make = command                               # impedance at the measured pose, then silence
        wait_for(lambda: watcher.reason() == "" and arm.now()[3][0] > 100.0, 20.0, "impedance forwarded")
        pol.make = None
        wait_reason(watcher, "command_timeout")
        wait_for(lambda: np.all(arm.now()[3] == 50.0), 20.0, "the hold stiffness at the controller")
        check(arm, "command_timeout", results)

        pol.make = command
        wait_for(lambda: watcher.reason() == "", 20.0, "forwarding again")
        pol.node.close()                                 # the policy's liveliness token goes
        wait_reason(watcher, "policy_lost")
        wait_for(lambda: np.all(arm.now()[3] == 50.0), 20.0, "the hold stiffness at the controller")
        check(arm, "policy_lost", results)
        assert arm.decode_errors == 0
    print({k: tuple(round(1e3 * v, 2) for v in r) for k, r in results.items()})


def test_a_push_during_hold_only_comes_back(ports):
    results: dict = {}
    with arm_rig(ports, "--hold-only") as (arm, bridge, watcher):
        wait_reason(watcher, "hold_only", 60.0)
        wait_for(lambda: np.all(arm.now()[3] == 50.0), 20.0, "the hold stiffness at the controller")
        check(arm, "hold_only", results)


def test_sigterm_leaves_the_arm_in_a_latched_hold_at_the_measured_pose(ports):
    """The controllers keep the last command for good: on SIGTERM the bridge's last one is a hold, not the
    attractor 1 cm ahead at 600 N/m; after it exits the arm comes to rest at the hold (within 2 mm, 1.5-2 s of
    robot time later: it was moving, so the 50 N/m hold first takes up its momentum)."""
    with arm_rig(ports) as (arm, bridge, watcher):
        wait_reason(watcher, "not_resumed", 60.0)
        pol = Client("policy", SessionOptions(listen=(endpoint(ports[2]),),
                                              connect=(endpoint(ports[1]), endpoint(ports[0]))))
        pol.resume()
        pol.make = lambda st: {**command(st), "attractor": np.asarray(st["tcp_pos"]) + [0.01, 0.0, 0.0]}
        wait_for(lambda: watcher.reason() == "" and arm.now()[3][0] >= 600.0, 30.0, "600 N/m forwarded")
        t_on = arm.now()[0]
        wait_for(lambda: arm.now()[0] >= t_on + 0.3, 30.0, "0.3 s of robot time walking")
        ahead = max(e[2][0] - e[1][0] for e in arm.between(t_on, t_on + 0.3))
        assert ahead > 0.002, f"the attractor was never ahead of the arm (at most {1e3 * ahead:.1f} mm)"
        assert bridge.stop() == 0, "\n".join(bridge.err[-20:])
        t_stop, p_stop, eq_last, k_last = arm.now()
        pol.node.close()
        np.testing.assert_array_equal(k_last, [50.0, 50.0, 50.0])   # the hold's stiffness, the last one sent
        # at the measured pose, not 1 cm ahead:
        # exactly a pose the arm published (the bridge's measured pose, float64 over CDR), not one made up
        t_last = next(e[0] for e in arm.between(t_on, t_stop) if np.allclose(e[2], eq_last, atol=1e-9))
        gap = min(float(np.linalg.norm(e[1] - eq_last)) for e in arm.between(t_on, t_last))
        assert gap < 1e-9, f"the last hold is {1e3 * gap:.3f} mm from every pose the arm had"
        wait_for(lambda: arm.now()[0] >= t_stop + 2.0, 30.0, "2 s of robot time after the exit")
        moved = max(float(np.linalg.norm(p - eq_last)) for _, p, _, _ in arm.between(t_stop + 1.5, t_stop + 2.0))
        assert moved < 0.002, f"the arm sits {1e3 * moved:.1f} mm from the last hold"
        assert any("latched hold" in line for line in bridge.err), bridge.err[-5:]
