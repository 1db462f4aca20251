"""A scripted person teaching the peg into a socket tilted 15° (``insert`` scene with ``insert_tilt``), with the
SpaceNavigator's rotations as well as its translations.

What the person sees is what a person at the table sees: the peg (its tip ``peg_tip`` and which way it points,
the TCP's tool axis from ``tcp_quat``), the socket (its mouth ``socket_pos`` and its axis ``socket_axis`` from
the scene, which are visible), how deep the peg is (``insertion_depth``) and the time; they never read the
policy or the commands. Everything is seen ``reaction_s`` late.

Session: one kinesthetic demonstration. The simulated hand pulls the TCP only (a force, no torque), so the peg
keeps the start's upright orientation while the person carries it over the mouth and pushes it along the
socket's axis until it sticks (a 15°-tilted hole with 1 mm clearance takes an upright 20 mm peg a few mm at
most); then rounds of execution. Near the socket, a peg seen tilted by more than the person's tolerance from the
socket's axis is turned with the cap (bursts of rotation messages, the seen error times the person's gain, with
noise); a peg that is lined up in angle but stuck is moved across the axis onto it, or pressed along it; once it
is in and still, the goal is labelled (once in the session). A round ends inserted, or failed after
``round_timeout_s``. The session succeeds when a round inserts the peg without any input; the person gives up
after ``max_rounds``.

Fifteen people differ (:func:`persona`, from the seed): gain, direction noise, reaction delay, patience, how far
they turn the cap per message, angle tolerance, demonstration speed.
"""

from __future__ import annotations

import collections
import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from ilosa.errors import ConfigError
from ilosa.orientation import quat_to_mat

from ..contract import Note, RoundRecord
from ..metrics import push_time
from ..teacher import DelayedView, HandCommand, Teacher, TeacherAction, polyline_point

#: the persona traits drawn uniformly from the config's (low, high) ranges
TRAITS = ("gain", "direction_noise", "reaction_s", "patience_s", "rot_deflection", "angle_tol_deg", "demo_speed")


@dataclass(frozen=True)
class TiltTeacherConfig:
    """How the person behaves (SI units: m, s, rad); ranges are (low, high) for :func:`persona`.

    seed: which person; vary: False gives the middle of every range (a nominal person, for tests).
    feedback_hz, device_scale, rotation_scale, dead_band: the SpaceNavigator: message rate [Hz], increment at
      full deflection [m] (0.04) and rotation at full deflection [rad] (0.1, teleop.mapping's default),
      normalised deflection below which an axis reads zero.
    gain: share of the seen error a burst adds up to; direction_noise: std of the noise on a push's or a turn's
      unit direction; reaction_s; patience_s: how long a stuck peg is watched before a push, and between pushes;
      rot_deflection: how far the cap is twisted (0..1 of rotation_scale); angle_tol_deg: a peg within this of
      the socket's axis is seen as lined up [deg] (the 1 mm clearance admits about 2.9° in the hole); demo_speed: hand speed carrying the peg [m/s].
    near: the person lines the peg's angle up once its tip is within this of the mouth [m], and not once it is
      ``entered_depth`` into the hole [m] (the walls line it up there); approach: height of
      the tip over the mouth, along the axis, where the demonstrating hand stops before pushing [m];
      insert_speed: hand speed pushing in the demonstration [m/s]; lateral_tolerance: a tip within this of the
      socket's axis is lined up across it [m]; push_depth: a press adds this beyond the remaining depth [m], up
      to press_max in one press [m]; a peg stopped farther than ``near`` from the mouth is pushed toward the
      point ``approach`` out of it along the axis, at most guide_max a push [m]; at most max_presses presses a
      round, each only if the last one took the peg press_progress deeper [m] (a press that did not help is not
      repeated: repeated presses at one point stiffen it, and eq. 3's spread leaves a zero-stiffness lobe above);
      a peg whose angle to the axis fell by improving_deg over the last trend_s [s] is left to turn on its own;
      after futile_turns turns in a row that did not reduce the angle by futile_deg [deg] the person stops turning
      in this round and pushes instead (lines the peg up, presses it);
      nudge: the sideways part of a push is at most this [m]; burst_messages: at most this many messages a push.
    stuck_speed [m/s], settle_s, round_timeout_s, max_rounds, between_rounds_s: as the insert teacher's.
    mark_goal: label the goal once the peg is in (the insert teacher does); off by default: see the experiment's
      report (a label past the demonstrated depth spreads a stiffness residual over the approach, eq. 3).
    hand_stiffness, hand_damping: the virtual hand [N/m, N s/m].
    """

    seed: int = 0
    vary: bool = True
    feedback_hz: float = 20.0
    device_scale: float = 0.04
    rotation_scale: float = 0.1
    dead_band: float = 0.05
    gain: tuple = (0.6, 1.1)
    direction_noise: tuple = (0.05, 0.3)
    reaction_s: tuple = (0.2, 0.5)
    patience_s: tuple = (0.4, 1.2)
    rot_deflection: tuple = (0.2, 0.5)
    angle_tol_deg: tuple = (2.0, 3.0)
    demo_speed: tuple = (0.05, 0.12)
    near: float = 0.06
    entered_depth: float = 0.002
    approach: float = 0.02
    insert_speed: float = 0.02
    lateral_tolerance: float = 0.0015
    push_depth: float = 0.006
    press_max: float = 0.008
    guide_max: float = 0.02
    max_presses: int = 4
    trend_s: float = 0.3
    futile_turns: int = 3
    futile_deg: float = 0.5
    improving_deg: float = 0.2
    press_progress: float = 0.001
    nudge: float = 0.004
    burst_messages: int = 6
    stuck_speed: float = 0.004
    settle_s: float = 0.5
    round_timeout_s: float = 15.0
    max_rounds: int = 6
    between_rounds_s: float = 0.5
    mark_goal: bool = False
    hand_stiffness: float = 400.0
    hand_damping: float = 40.0

    def __post_init__(self) -> None:
        for name in TRAITS:
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
                raise ConfigError(f"TiltTeacherConfig.{name}={getattr(self, name)!r} must be a range 0 <= low <= high")
        for name in ("feedback_hz", "device_scale", "rotation_scale", "near", "round_timeout_s", "insert_speed"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"TiltTeacherConfig.{name}={v!r} must be a finite number > 0")
        if not isinstance(self.max_rounds, int) or self.max_rounds < 1:
            raise ConfigError(f"TiltTeacherConfig.max_rounds={self.max_rounds!r} must be an integer >= 1")


@dataclass(frozen=True)
class Persona:
    """One person: the traits of :data:`TRAITS`, drawn from the seed."""

    gain: float
    direction_noise: float
    reaction_s: float
    patience_s: float
    rot_deflection: float
    angle_tol_deg: float
    demo_speed: float

    def to_dict(self) -> dict:
        return asdict(self)


def persona(cfg: TiltTeacherConfig) -> Persona:
    """The person of ``cfg.seed`` (uniform draws from the ranges; the middles with ``vary`` False)."""
    rng = np.random.default_rng([cfg.seed, 0x7117])
    values = {}
    for f in fields(Persona):
        lo, hi = getattr(cfg, f.name)
        values[f.name] = float(rng.uniform(lo, hi)) if cfg.vary else 0.5 * (lo + hi)
    return Persona(**values)


@dataclass(frozen=True)
class TiltRound(RoundRecord):
    """A round as the person saw its end: inserted (also ``success``), depth_seen and max_depth [m], the angle
    between peg and socket axis at the end [deg], translation and rotation messages, feedback_time_s (time
    spent on the cap [s]), pushes by kind (turn, align, press), goal_marked."""

    inserted: bool
    depth_seen: float
    max_depth: float
    angle_deg: float
    feedback_messages: int
    rotation_messages: int
    feedback_time_s: float
    pushes: dict
    goal_marked: bool


def _angle_error(peg: np.ndarray, into: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) [rad], base frame, turning the unit direction ``peg`` onto ``into``."""
    c = np.cross(peg, into)
    s = float(np.linalg.norm(c))
    ang = math.atan2(s, float(peg @ into))
    return np.zeros(3) if s < 1e-12 else c / s * ang


class TiltTeacher(Teacher):
    """The person of the module docstring. scene: ``goal``, ``socket_pos``, ``socket_axis``, ``success_depth``,
    ``hole_depth``, ``peg_reach`` of the ``insert`` scene's info."""

    Config = TiltTeacherConfig
    task = "insert_tilt"

    def __init__(self, scene: dict, config: TiltTeacherConfig = TiltTeacherConfig()) -> None:
        try:
            self.goal = np.asarray(scene["goal"], dtype=float).reshape(3)
            self.mouth = np.asarray(scene["socket_pos"], dtype=float).reshape(3)
            self.axis = np.asarray(scene["socket_axis"], dtype=float).reshape(3)
            self.reach = float(scene["peg_reach"])
            self.success_depth = float(scene.get("success_depth", 0.025))
            self.hole_depth = float(scene.get("hole_depth", 0.03))
        except (KeyError, ValueError, TypeError) as exc:
            raise ConfigError(f"the insert_tilt teacher needs the insert scene's goal, socket_pos, socket_axis and "
                              f"peg_reach: {exc}") from None
        self.axis = self.axis / np.linalg.norm(self.axis)
        super().__init__(config)
        self.person = persona(config)
        self._rng = np.random.default_rng([config.seed, 0x71])
        self.view = DelayedView(self.person.reaction_s)
        self.last_t: float | None = None
        self._path: np.ndarray | None = None
        self._path_s = 0.0
        self._hand_target = np.zeros(3)
        self._best, self._progress_t = 0.0, 0.0
        self.goal_marked = False
        self.round_input = False
        self.kinds: collections.Counter = collections.Counter()
        self.rot_queue: collections.deque = collections.deque()
        self.rotation_messages = 0
        self.max_depth = 0.0
        self._slow_since: float | None = None
        self._burst_end = -np.inf
        self._times: list[float] = []
        self._presses, self._press_depth = 0, -np.inf
        self._angles: collections.deque = collections.deque()  # (t, angle seen [deg])
        self._futile, self._turn_angle = 0, math.inf  # turns in a row that did not reduce the angle; the last one's

    # -- what is seen ---------------------------------------------------------------------------------
    def _seen(self, obs: dict):
        x = np.asarray(obs["tcp_pos"], dtype=float)
        peg = quat_to_mat(np.asarray(obs["tcp_quat"], dtype=float))[:, 2]  # the tool axis: TCP to tip
        task = obs.get("task", {})
        tip = np.asarray(task.get("peg_tip", x + peg * self.reach), dtype=float)
        depth = float(task.get("insertion_depth", 0.0))
        speed = float(np.linalg.norm(np.asarray(obs["twist"], dtype=float)[:3]))
        return x, peg, tip, depth, speed

    def _across(self, tip: np.ndarray) -> np.ndarray:
        """The tip's offset from the socket's axis line, across it (3,) [m]: what lining up removes."""
        d = tip - self.mouth
        return d - self.axis * float(d @ self.axis)

    def hand(self, target, action: str = "none") -> HandCommand:
        self._hand_target = np.asarray(target, dtype=float)
        return super().hand(target, action)

    def _noisy(self, v: np.ndarray) -> np.ndarray:
        n = float(np.linalg.norm(v))
        if n == 0:
            return v
        d = v / n + self._rng.normal(0.0, self.person.direction_noise, 3)
        return d / np.linalg.norm(d) * n

    def _messages(self, total: np.ndarray, per_message: float, scale: float) -> list[np.ndarray]:
        """Device messages adding up to ``total``: steps of ``per_message`` along it, each axis dead-banded."""
        norm = float(np.linalg.norm(total))
        n = int(min(self.cfg.burst_messages, max(1, round(norm / per_message))))
        step = total / max(norm, 1e-12) * min(per_message, norm / n if n else norm)
        u = np.clip(step / scale, -1.0, 1.0)
        u[np.abs(u) < self.cfg.dead_band] = 0.0
        if not np.any(u):
            return []
        return [u * scale for _ in range(n)]

    # -- one observation ------------------------------------------------------------------------------
    def step(self, obs: dict) -> TeacherAction:
        t = float(obs["t"])
        dt = 0.0 if self.last_t is None else max(t - self.last_t, 0.0)
        self.last_t = t
        handler = getattr(self, f"_phase_{self.phase}", None)
        return TeacherAction() if handler is None else handler(t, dt, obs)

    # -- the demonstration ------------------------------------------------------------------------------
    def _hover(self, height: float, peg: np.ndarray) -> np.ndarray:
        """The TCP with the peg tip ``height`` out of the mouth along the socket's axis, the peg as it is."""
        return self.mouth + self.axis * height - peg * self.reach

    def _phase_start(self, t, dt, obs) -> TeacherAction:
        self._goto("demo_grab", t)
        return TeacherAction(event="record", note=Note.DEMONSTRATION_STARTED,
                             note_detail={"persona": self.person.to_dict()})

    def _phase_demo_grab(self, t, dt, obs) -> TeacherAction:
        x, peg, *_ = self._seen(obs)
        if t - self.phase_t >= 0.1:
            above = self._hover(self.cfg.approach + 0.03, peg)
            lift = np.array([x[0], x[1], max(x[2], above[2])])
            self._path = np.array([x, lift, np.array([above[0], above[1], lift[2]]), above,
                                   self._hover(self.cfg.approach, peg)])
            self._path_s = 0.0
            self._goto("demo_carry", t)
        return TeacherAction(hand=self.hand(x))

    def _phase_demo_carry(self, t, dt, obs) -> TeacherAction:
        self._path_s += self.person.demo_speed * dt
        target, end = polyline_point(self._path, self._path_s)
        if end:
            self._best, self._progress_t = 0.0, t
            self._goto("demo_insert", t)
        return TeacherAction(hand=self.hand(target))

    def _phase_demo_insert(self, t, dt, obs) -> TeacherAction:
        """Push along the socket's axis toward the floor; no progress for a while: stop, and train."""
        x, peg, tip, depth, speed = self._seen(obs)
        target = self.goal - self.axis * 0.005
        step = target - self._hand_target
        n = float(np.linalg.norm(step))
        lim = self.cfg.insert_speed * dt
        hand = target if n <= lim else self._hand_target + step / n * lim
        if depth > self._best + 0.001:
            self._best, self._progress_t = depth, t
        if t - self._progress_t > self.person.patience_s + 1.5 or depth >= self.success_depth:
            self._goto("demo_done", t)
            return TeacherAction(event="train", note=Note.DEMONSTRATION_FINISHED, note_detail={"depth": depth},
                                 hand=self.hand(self._hand_target))
        return TeacherAction(hand=self.hand(hand))

    def _phase_demo_done(self, t, dt, obs) -> TeacherAction:
        return self._start_round(t) if t - self.phase_t >= 0.1 else TeacherAction()

    # -- rounds -----------------------------------------------------------------------------------------
    def _start_round(self, t: float) -> TeacherAction:
        last = self.rounds[-1] if self.rounds else None
        clean = last is not None and last.success and not last.feedback
        if clean or self.round >= self.cfg.max_rounds:
            return self.finish_session(t, clean, rounds_of_correction=sum(1 for r in self.rounds if r.feedback),
                                       persona=self.person.to_dict())
        self.round += 1
        self.new_round()
        self.round_input = False
        self.kinds = collections.Counter()
        self.rot_queue.clear()
        self.rotation_messages = 0
        self._times = []
        self.max_depth = 0.0
        self._presses, self._press_depth = 0, -np.inf
        self._angles.clear()
        self._futile, self._turn_angle = 0, math.inf
        self._goto("round_reset", t)
        return TeacherAction(hand=HandCommand(action="reset"), note=Note.ROUND_STARTED, note_detail={"round": self.round})

    def _phase_round_reset(self, t, dt, obs) -> TeacherAction:
        if t - self.phase_t >= self.cfg.between_rounds_s:
            self._goto("executing", t)
            self.view.clear()
            self._slow_since = None
            self._burst_end = -np.inf
            return TeacherAction(event="execute")
        return TeacherAction()

    def _phase_round_end(self, t, dt, obs) -> TeacherAction:
        return self._start_round(t) if t - self.phase_t >= 0.1 else TeacherAction()

    def _phase_executing(self, t, dt, obs) -> TeacherAction:
        p, c = self.person, self.cfg
        x, peg, tip, depth, speed = self._seen(obs)
        self.max_depth = max(self.max_depth, depth)
        _, peg_s, tip_s, depth_s, speed_s = self.view.see(t, peg, tip, depth, speed)
        inserted = depth_s >= self.success_depth
        slow = speed_s < c.stuck_speed
        self._slow_since = (self._slow_since if self._slow_since is not None else t) if slow else None
        slow_for = 0.0 if self._slow_since is None else t - self._slow_since
        self.judge(inserted)
        if self.task_done:
            self.rot_queue.clear()
        if t - self.phase_t > c.round_timeout_s:
            return self._end_round(t, depth, peg, "timeout")
        ready = self.device_ready(t)
        if self.burst or self.rot_queue:  # a push or a turn in progress: one message per device period
            if not ready:
                return TeacherAction()
            if self.rot_queue:
                return self._turn(t, self.rot_queue.popleft())
            return self._send(t, self.burst.popleft())
        if inserted and slow_for >= c.settle_s:
            if not self.goal_marked and self.cfg.mark_goal:
                self.goal_marked = self.round_input = True
                self._slow_since = t
                return TeacherAction(event="goal", note=Note.GOAL_PRESSED, note_detail={"depth": depth_s})
            return self._end_round(t, depth, peg, "inserted")
        if inserted or t - self._burst_end < p.patience_s or not ready:
            return TeacherAction()
        err = _angle_error(peg_s, -self.axis)
        angle = math.degrees(float(np.linalg.norm(err)))
        self._angles.append((t, angle))
        while len(self._angles) > 1 and self._angles[1][0] <= t - c.trend_s:
            self._angles.popleft()
        # a peg still turning toward the socket's angle is left to it: the person turns it when it is not improving
        improving = self._angles[0][0] <= t - 0.9 * c.trend_s and angle < self._angles[0][1] - c.improving_deg
        near = float(np.linalg.norm(tip_s - self.mouth)) < c.near
        # in the hole the walls line the peg up: no turning then, unless it is stuck there (jammed at an angle)
        entering = depth_s > c.entered_depth and slow_for < p.patience_s
        # turns that changed nothing (the robot does not take them) are given up for pushes after futile_turns
        turning = near and not entering and not improving and angle > p.angle_tol_deg and self._futile < c.futile_turns
        if turning:
            self._futile = self._futile + 1 if angle > self._turn_angle - c.futile_deg else 0
            self._turn_angle = angle
        if turning:
            msgs = self._messages(self._noisy(p.gain * err), p.rot_deflection * c.rotation_scale, c.rotation_scale)
            if msgs:
                self.kinds["turn"] += 1
                self.rot_queue.extend(msgs[1:])
                return self._turn(t, msgs[0], note={"kind": "turn", "messages": len(msgs), "angle_deg": angle})
        if slow_for >= p.patience_s and not near:  # the robot stopped short of the socket: bring it over the mouth
            total = self.mouth + self.axis * c.approach - tip_s
            n = float(np.linalg.norm(total))
            if n > c.guide_max:
                total = total * c.guide_max / n
            msgs = self._messages(self._noisy(p.gain * total), 0.1 * c.device_scale, c.device_scale)
            if msgs:
                self.kinds["guide"] += 1
                self.queue_burst(msgs[1:])
                act = self._send(t, msgs[0])
                return TeacherAction(feedback=act.feedback, note=Note.PUSH, note_detail={
                    "kind": "guide", "messages": len(msgs), "depth": depth_s})
        if slow_for >= p.patience_s and near:
            across = self._across(tip_s)
            if float(np.linalg.norm(across)) > c.lateral_tolerance:
                kind, total = "align", -across
                n = float(np.linalg.norm(total))
                if n > c.nudge:
                    total = total * c.nudge / n
            elif self._presses >= c.max_presses or depth_s < self._press_depth + c.press_progress:
                return TeacherAction()  # pressing did not help: the person waits (and turns, above, if tilted)
            else:
                self._presses += 1
                self._press_depth = depth_s
                # a gentle press: a few millimetres at a time (a hard one stiffens the axis, eq. 3 spreads that)
                kind, total = "press", -self.axis * min(max(self.hole_depth - depth_s, 0.0) + c.push_depth,
                                                        c.press_max)
            msgs = self._messages(self._noisy(p.gain * total), 0.1 * c.device_scale, c.device_scale)
            if msgs:
                self.kinds[kind] += 1
                self.queue_burst(msgs[1:])
                act = self._send(t, msgs[0])
                return TeacherAction(feedback=act.feedback, note=Note.PUSH, note_detail={
                    "kind": kind, "messages": len(msgs), "depth": depth_s})
        return TeacherAction()

    def _turn(self, t: float, msg: np.ndarray, note: dict | None = None) -> TeacherAction:
        if self.task_done:
            return TeacherAction()
        self._last_message_t = self._burst_end = t
        self.round_input = True
        self.rotation_messages += 1
        self._times.append(t)
        v = tuple(float(a) for a in msg)
        if note is None:
            return TeacherAction(rotation=v)
        return TeacherAction(rotation=v, note=Note.PUSH, note_detail=note)

    def _send(self, t: float, msg: np.ndarray) -> TeacherAction:
        self._burst_end = t
        self.round_input = True
        self._times.append(t)
        return self.send(t, msg)

    def _end_round(self, t: float, depth: float, peg: np.ndarray, why: str) -> TeacherAction:
        inserted = depth >= self.success_depth
        angle = math.degrees(float(np.linalg.norm(_angle_error(peg, -self.axis))))
        return self.finish_round(t, TiltRound(
            round=self.round, feedback=self.round_input, success=inserted, ended=why, inserted=inserted,
            depth_seen=depth, max_depth=self.max_depth, angle_deg=angle, feedback_messages=len(self.round_messages),
            rotation_messages=self.rotation_messages,
            feedback_time_s=push_time(sorted(self._times), period_s=1.0 / self.cfg.feedback_hz),
            pushes=dict(self.kinds), goal_marked=self.goal_marked))
