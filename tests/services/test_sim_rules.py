"""The simulated arm runs the real arms' rules: holds keep their pose, the envelope bounds speed and joints.

A real plant process (``services.plant --envelope panda``, free scene, lockstep clock: robot time)
and this test as its policy and its teacher on 127.0.0.1. The teacher's hand is the person's push: a spring
stretched far and scaled back onto ``max_hand_force`` = 10 N (``--sim-config``), so a constant 10 N.

1. **Push during every hold** (``not_resumed`` at the start, the policy's own ``hold`` mode, ``policy_lost``
   when the policy's tokens go): 10 N for 0.5 s of robot time; 1.5 s after the release the TCP is within 10 mm
   of the pose the hold began at (a hold that followed the arm would leave it where the push took it).
2. **Walking attractor**: every command legal, the attractor 7 cm ahead of the TCP at 2000 N/m for 4 s of
   robot time (on a real FR3 without the envelope: 0.98 m/s, joint 6 over its limit). The TCP is never over
   ``max_tcp_speed`` unless a ``speed_limit`` hold comes within 0.2 s of robot time; no joint speed is ever
   over the Panda's limit (Franka's specification, :data:`services.plant.envelope.ENVELOPES`).
3. **Each envelope rule provoked, and a command timeout** (a second plant, realtime clock, an envelope narrowed
   by ``--envelope FILE`` as the FCI and ROS 2 tests narrow theirs): the hand pushes 10 N down at zero stiffness
   → ``speed_limit``; about 8 N along +x in kinesthetic mode out of a box 6 cm ahead → ``workspace``; the same
   along +y until joint 1 nears its limit, narrowed to 0.15 rad past its start → ``joint_limit``; each hold
   within 0.2 s of robot time of the first state over the limit; the speed hold goes on, once, until the first
   state at or under the release speed (0.8 of the limit). Then the policy stops commanding (alive):
   after the realtime clock's wait (:data:`services.plant.service.STALL_MAX_S`) the plant holds
   ``command_timeout``, and the 10 N push for 0.5 s of robot time leaves the arm within 10 mm of that hold's
   pose 1.5 s after. (The simulator's ``--hold-only`` is tested for its refused resume in test_plant_arm.py.)
"""

from __future__ import annotations

import json
import threading

import numpy as np

from services.plant.envelope import ENVELOPES
from services.plant.hold import reason_code
from services.session import Node
from tests.polling import wait_for

from .procs import Mesh, wait_alive

PANDA = ENVELOPES["panda"]
PUSH_N, PUSH_S, AFTER_S, TOL_M = 10.0, 0.5, 1.5, 0.010


class Driver:
    """Policy and teacher answering every state: ``plan(state) -> (command or None, push direction or None)``."""

    def __init__(self, mesh: Mesh, plan) -> None:
        self.policy = Node("policy", mesh.options(1))
        self.teacher = Node("teacher", mesh.options(2))
        keys = self.teacher.keys
        self.cmd = self.policy.sender(keys.cmd_impedance, "impedance")
        self.hand = self.teacher.sender(keys.sim_hand, "hand")
        self.lock = threading.Lock()
        self.states: list[dict] = []
        self.plan = plan
        self.pause_at = float("inf")  # robot time at which the driver stops answering (the test acts, then answers)
        self.pending: dict | None = None
        self.teacher.subscribe(keys.state, "state", self._on_state)
        self.policy.declare_token(keys.lockstep("policy"))
        self.teacher.declare_token(keys.lockstep("teacher"))

    def _on_state(self, _key, st) -> None:
        with self.lock:
            if not self.states or st["seq"] != self.states[-1]["seq"]:  # (the plant may publish one again)
                self.states.append(st)
            if st["t"] >= self.pause_at:
                self.pending = st
                return
        self.answer(st)

    def answer(self, st: dict) -> None:
        cmd, push = self.plan(st)
        if cmd is not None and self.policy is not None:
            self.cmd.send({"t": st["t"], "state_seq": st["seq"], "mode": cmd[0], "attractor": np.asarray(cmd[1], float),
                           "attractor_quat": None, "stiffness": np.full(3, cmd[2]), "nullspace_q": None,
                           "nullspace_stiffness": 0.0})
        far = np.zeros(3) if push is None else np.asarray(push, float)
        self.hand.send({"t": st["t"], "state_seq": st["seq"], "active": push is not None,
                        "target": np.asarray(st["tcp_pos"]) + far, "stiffness": 1000.0, "damping": 50.0,
                        "action": "none"})

    def run_to(self, t: float, timeout: float = 300.0) -> dict:
        """Answer until a state at robot time >= ``t`` arrives, then stop answering; that state."""
        with self.lock:
            self.pause_at = t
            pending, self.pending = self.pending, None
        if pending is not None:
            self.answer(pending)
        return wait_for(lambda: self.pending, timeout, f"robot time {t:.2f} s")

    def since(self, t: float) -> list[dict]:
        with self.lock:
            return [s for s in self.states if s["t"] >= t]

    def close(self) -> None:
        if self.policy is not None:
            self.policy.close()
        self.teacher.close()


def push_and_return(d: Driver, hold_pos: np.ndarray, command, what: str, results: dict) -> None:
    """From the pending state: 10 N along +y for 0.5 s, then 1.5 s without; the TCP must be back near hold_pos."""
    t0 = d.pending["t"]
    d.plan = lambda st: (command(st), (0.0, 0.3, 0.0) if st["t"] < t0 + PUSH_S - 1e-9 else None)
    end = d.run_to(t0 + PUSH_S + AFTER_S)
    moved = max(float(np.linalg.norm(np.asarray(s["tcp_pos"]) - hold_pos)) for s in d.since(t0))
    err = float(np.linalg.norm(np.asarray(end["tcp_pos"]) - hold_pos))
    results[what] = (round(1e3 * moved, 1), round(1e3 * err, 2))
    held = [s for s in d.since(t0) if s["t"] <= end["t"]]
    assert all(s["mode"] == "hold" for s in held), (what, {s["mode"] for s in held})
    assert moved > 0.02, f"{what}: the 10 N push moved the arm {1e3 * moved:.1f} mm only (did it push?)"
    assert err < TOL_M, f"{what}: {1e3 * err:.1f} mm from the hold pose {AFTER_S} s after the push; {results}"


def test_the_simulated_arm_holds_its_pose_and_keeps_in_its_envelope(tmp_path):
    (tmp_path / "sim.json").write_text(json.dumps({"max_hand_force": PUSH_N}))
    mesh = Mesh(3)
    results: dict = {}
    d = None
    try:
        mesh.start(0, "services.plant", "--scene", "free", "--clock", "lockstep",
                   "--participants", "policy,teacher", "--sim-config", str(tmp_path / "sim.json"), "--envelope", "panda",
                   log=tmp_path / "plant.log")
        ahead = lambda st: ("impedance", np.asarray(st["tcp_pos"]) + [0.05, 0, 0], 2000.0)  # noqa: E731
        d = Driver(mesh, lambda st: (ahead(st), None))  # the policy commands all along: not resumed, never followed
        wait_alive(d.teacher, ["plant"], timeout=180)
        first = d.run_to(0.3)
        assert reason_code(first["hold_reason"]) == "not_resumed"
        start = np.asarray(d.states[0]["tcp_pos"])
        push_and_return(d, start, ahead, "not_resumed", results)

        reply = d.policy.request(f"{d.policy.keys.base}/plant/ctl/resume", timeout=30.0)
        assert reply["ok"], reply
        aim = start + [0.0, 0.05, 0.0]
        d.plan = lambda st: (("impedance", aim, 600.0), None)
        moved = d.run_to(d.pending["t"] + 1.0)
        assert not moved["safe_hold"] and np.linalg.norm(np.asarray(moved["tcp_pos"]) - aim) < 0.01
        d.plan = lambda st: (("hold", st["tcp_pos"], 600.0), None)
        d.run_to(moved["t"] + 0.3)
        hold_pos = np.asarray(moved["tcp_pos"])  # the state the first hold command answered
        push_and_return(d, hold_pos, lambda st: ("hold", st["tcp_pos"], 600.0), "policy hold", results)

        t_walk = d.pending["t"]
        d.plan = lambda st: (("impedance", np.asarray(st["tcp_pos"]) + [0.07, 0.0, 0.0], 2000.0), None)
        d.run_to(t_walk + 4.0)
        walk = d.since(t_walk)
        speeds = [float(np.linalg.norm(np.asarray(s["twist"])[:3])) for s in walk]
        for s, v in zip(walk, speeds):
            if v > PANDA.max_tcp_speed:
                assert any(reason_code(h["hold_reason"]) == "speed_limit" for h in walk
                           if s["t"] <= h["t"] <= s["t"] + 0.2 + 1e-9), f"{v:.3f} m/s at {s['t']:.2f} s, no hold"
        dq = np.array([np.abs(np.asarray(s["dq"])) for s in walk])
        assert np.all(dq <= np.array(PANDA.joint_speed_limits)), dq.max(axis=0)
        travelled = float(np.linalg.norm(np.asarray(walk[-1]["tcp_pos"]) - np.asarray(walk[0]["tcp_pos"])))
        results["walk"] = {"max_tcp_speed": round(max(speeds), 3), "travelled_m": round(travelled, 3),
                           "max_dq_fraction": round(float((dq / np.array(PANDA.joint_speed_limits)).max()), 3),
                           "holds": sorted({reason_code(s["hold_reason"]) for s in walk} - {""})}
        assert travelled > 0.3  # it walked (4 s at 0.25 m/s would be 1 m; the arm's reach ends it first)

        here = np.asarray(d.pending["tcp_pos"])
        d.plan = lambda st: (("impedance", here, 600.0), None)
        settled = d.run_to(d.pending["t"] + 1.0)
        d.policy.close()
        d.policy = None  # its tokens go: the plant holds (policy_lost) and time goes on with the teacher
        d.run_to(settled["t"] + 0.3)
        lost = next(s for s in d.since(settled["t"]) if reason_code(s["hold_reason"]) == "policy_lost")
        push_and_return(d, np.asarray(lost["tcp_pos"]), lambda st: None, "policy_lost", results)
        print("push: peak [mm], 1.5 s after [mm]; walk:", results)
    finally:
        if d is not None:
            d.close()
        mesh.stop()


def test_each_scene_declares_the_floor_where_its_tool_touches_its_table():
    """``Scene.tool_reach`` against the compiled model: the lowest point of the tool's colliding geoms at the
    start pose (MuJoCo's geom boxes, ``geom_aabb`` turned by ``geom_xmat``) lies ``tool_reach`` below the TCP,
    so the workspace floor (``table_height + tool_reach - CONTACT_ALLOWANCE``) is 1 cm under the TCP height at
    which the tool meets the table; a scene without a colliding tool keeps the robot's own 5 cm floor."""
    import mujoco

    from services.plant.simulated import scene_envelope
    from sim_bridge import PandaSim
    from sim_bridge.scenes import SCENES
    from sim_bridge.scenes.base import CONTACT_ALLOWANCE

    floors = {}
    for name in SCENES:
        sim = PandaSim(scene=name)
        m, d = sim.model, sim.data
        mujoco.mj_forward(m, d)
        tool = m.body("tool").id
        lows = []
        for g in range(m.ngeom):
            body = m.geom_bodyid[g]  # the tool's geoms and those of bodies on it (the pick scene's fingers)
            if tool not in (body, m.body_parentid[body]) or not (m.geom_contype[g] or m.geom_conaffinity[g]):
                continue
            rot = d.geom_xmat[g].reshape(3, 3)
            centre, half = m.geom_aabb[g][:3], m.geom_aabb[g][3:]
            lows.append(float((d.geom_xpos[g] + rot @ centre)[2] - np.abs(rot[2]) @ half))
        tcp_z = float(sim.state().tcp_pos[2])
        scene = sim._scene
        floor = sim.workspace_floor()
        env = scene_envelope(PANDA, floor)
        floors[name] = floor
        if scene.tool_reach is None:
            assert not lows and floor is None and env.workspace_lower == PANDA.workspace_lower, name
            continue
        assert abs((tcp_z - min(lows)) - scene.tool_reach) < 1e-6, (name, tcp_z - min(lows), scene.tool_reach)
        assert floor == scene.table_height + scene.tool_reach - CONTACT_ALLOWANCE
        assert env.workspace_lower[2] == floor and env.workspace_lower[:2] == PANDA.workspace_lower[:2]
        assert env.workspace_upper == PANDA.workspace_upper  # the reach stays the robot's
        start = np.asarray(scene.start_pose()[0])
        assert np.all(env.clip(start) == start), (name, start, env.workspace_lower)  # the task starts inside
    print("workspace floors [m]:", floors)


def first_state(d: Driver, pred, after: float, timeout: float, what: str) -> dict:
    """The first state at robot time >= ``after`` for which ``pred`` holds (realtime: the driver answers all)."""
    return wait_for(lambda: next((s for s in d.since(after) if pred(s)), None), timeout, what)


def test_each_envelope_rule_and_a_command_timeout_hold_a_pushed_simulated_arm(tmp_path):
    from sim_bridge import PandaSim

    start = PandaSim("free", seed=0).state()  # the plant's start (the same scene and seed)
    p0, q0 = np.asarray(start.tcp_pos), np.asarray(start.q)
    narrowed = {"workspace_upper": [float(p0[0]) + 0.06, 0.855, 1.19],
                "joint_upper": [float(q0[0]) + 0.15, *PANDA.joint_upper[1:]]}
    (tmp_path / "envelope.json").write_text(json.dumps(narrowed))
    (tmp_path / "sim.json").write_text(json.dumps({"max_hand_force": PUSH_N}))
    mesh = Mesh(3)
    seen: dict = {}
    d = None
    try:
        mesh.start(0, "services.plant", "--scene", "free", "--clock", "realtime", "--sim-config",
                   str(tmp_path / "sim.json"), "--envelope", str(tmp_path / "envelope.json"), log=tmp_path / "plant.log")
        guide = lambda st: ("kinesthetic", st["tcp_pos"], 0.0)  # noqa: E731  (the person guides)
        d = Driver(mesh, lambda st: (guide(st), None))
        d.pause_at = float("inf")  # realtime: answer every state
        wait_alive(d.teacher, ["plant"], timeout=180)
        first_state(d, lambda s: True, 0.0, 180.0, "a state")
        assert d.policy.request(f"{d.policy.keys.base}/plant/ctl/resume", timeout=30.0)["ok"]
        t = first_state(d, lambda s: s["mode"] == "kinesthetic" and not s["safe_hold"], 0.0, 120.0,
                        "kinesthetic forwarded")["t"]

        def provoke(command, push, code: str, over) -> None:
            """Push until a ``code`` hold, let go, and on once the hold has ended."""
            t0 = d.states[-1]["t"]
            d.plan = lambda st: (command(st), push)
            held = first_state(d, lambda s: reason_code(s["hold_reason"]) == code, t0, 120.0, f"a {code} hold")
            d.plan = lambda st: (guide(st), None)
            back = first_state(d, lambda s: not s["safe_hold"], held["t"] + 0.3, 120.0, f"forwarding after {code}")
            states = [s for s in d.since(t0) if s["t"] <= back["t"]]
            violated = next(s for s in states if over(s) > 0)  # the first state over the limit
            seen[code] = (round(held["t"] - violated["t"], 3), round(float(max(over(s) for s in states)), 4))
            assert held["t"] - violated["t"] <= 0.2 + 1e-9, seen

        zero = lambda st: ("impedance", st["tcp_pos"], 0.0)  # noqa: E731  (nothing of the arm resists)
        speed = lambda s: float(np.linalg.norm(np.asarray(s["twist"])[:3]))  # noqa: E731
        t_speed = d.states[-1]["t"]
        provoke(zero, (0.0, 0.0, -0.3), "speed_limit", lambda s: speed(s) - PANDA.max_tcp_speed)
        # the speed hold ends once, at the release speed, not on the first state under the limit (hysteresis)
        run = d.since(t_speed)
        begun = next(i for i, s in enumerate(run) if reason_code(s["hold_reason"]) == "speed_limit")
        ended = next(i for i in range(begun, len(run)) if not run[i]["safe_hold"])
        release = PANDA.speed_release_fraction * PANDA.max_tcp_speed
        seen["speed_release"] = (round(speed(run[ended]), 3), round(max(speed(s) for s in run[begun:ended]), 3))
        assert speed(run[ended]) <= release, seen
        assert all(reason_code(s["hold_reason"]) == "speed_limit" for s in run[begun:ended]), seen
        provoke(guide, (0.008, 0.0, 0.0), "workspace", lambda s: s["tcp_pos"][0] - narrowed["workspace_upper"][0])
        # let go, a kinesthetic arm (nothing pulls it further in) may stop in the joint-limit hold's release band
        # (half the margin): released once and judged by the band, not held and let go on alternate ticks (#25)
        provoke(guide, (0.0, 0.008, 0.0), "joint_limit",
                lambda s: s["q"][0] - (narrowed["joint_upper"][0] - PANDA.joint_margin))
        assert seen["joint_limit"][1] < PANDA.joint_margin  # the joint stays under the limit the hold guards
        t_free = d.states[-1]["t"]
        first_state(d, lambda s: s["t"] >= t_free + 1.0, t_free, 120.0, "1 s after the joint_limit hold ended")
        after = d.since(t_free)
        seen["band"] = (round(float(after[-1]["q"][0] - narrowed["joint_upper"][0]), 4),
                        sum(s["safe_hold"] for s in after))
        assert not any(s["safe_hold"] for s in after), seen  # 1 s of robot time let go: never held again

        t1 = d.states[-1]["t"]
        d.plan = lambda st: (None, None)  # the policy is alive and says nothing
        held = first_state(d, lambda s: reason_code(s["hold_reason"]) == "command_timeout", t1, 120.0,
                           "a command_timeout hold")
        t0, hold_pos = held["t"], np.asarray(held["tcp_pos"])
        d.plan = lambda st: (None, (0.0, 0.3, 0.0) if st["t"] < t0 + PUSH_S - 1e-9 else None)
        end = first_state(d, lambda s: s["t"] >= t0 + PUSH_S + AFTER_S, t0, 120.0, "1.5 s after the push")
        during = [s for s in d.since(t0) if s["t"] <= end["t"]]
        moved = max(float(np.linalg.norm(np.asarray(s["tcp_pos"]) - hold_pos)) for s in during)
        err = float(np.linalg.norm(np.asarray(end["tcp_pos"]) - hold_pos))
        seen["command_timeout"] = (round(1e3 * moved, 1), round(1e3 * err, 2))
        assert all(reason_code(s["hold_reason"]) == "command_timeout" for s in during), seen
        assert moved > 0.02, seen  # it pushed
        assert err < TOL_M, seen
        print("hold delay after the violation [s], largest excess; command_timeout push peak, after [mm]:", seen,
              "from robot time", round(t, 2))
    finally:
        if d is not None:
            d.close()
        mesh.stop()
