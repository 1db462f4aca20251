"""A scripted stand-in for the person who teaches ILoSA to unplug (paper §IV-A).

The teacher sees only what a person could see: the robot's motion (TCP position
and velocity), the scene's visible task state (is the plug out, where is the
goal marker) and the time. It never reads the policy. It acts only as a person
would: it presses buttons (record, train, execute, stop, goal), pushes the
SpaceNavigator cap (an attractor increment in metres, at the device's rate), and
in simulation guides the arm by hand during the kinesthetic demonstration and
puts the scene back between rounds.

:class:`UnplugTeacher` runs the paper's unplugging session: one demonstration
(pull the plug out along the socket axis, carry it to the goal), then rounds of
execution with corrections until a round succeeds without any, which is the
clean execution the metrics are taken from. Every step is a pure function of
the observations and the teacher's own settings, so a lockstep run with a seed
is repeatable.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ilosa.errors import ConfigError

from ..contract import Note, RoundRecord
from ..teacher import DelayedView, HandCommand, Teacher, TeacherAction, polyline_point, require_positive


@dataclass(frozen=True)
class UnplugTeacherConfig:
    """How the scripted person behaves (SI units).

    feedback_hz: rate of the SpaceNavigator's messages; between them the teacher sends zero.
    device_scale: metres of attractor increment at full deflection (authors: 0.04 m).
    pull_deflection / push_deflection: how far the person pushes the cap (0..1).
    stuck_speed: below this TCP speed [m/s] the person thinks the robot is stuck.
    patience_s: how long the person waits before helping.
    goal_tolerance: the task's tolerance (paper: 3 cm); mark_radius: where the person marks the goal,
      if the arm passes there slower than mark_speed [m/s].
    reaction_s: the person acts on what they saw this long ago (perception and reaction delay).
    via_height, bulge: a hand never moves in a straight line: the carry from the pulled-out plug to the
      goal arcs this far [m] along the socket axis and sideways through its middle.
    nudge_gain, burst_messages: a robot stopped short of the goal gets a short burst of at most
      ``burst_messages`` device messages adding up to ``nudge_gain`` times the distance seen; then
      the person waits ``patience_s`` to see the effect before the next one.
    demo_heights: several demonstrations, one per height [m] of the carry's arc (paper: three at
      different heights); empty for one demonstration at ``via_height``.
    leave_distance: a person also steps in when the arm, having come closer, drifts away from the goal
      again by more than this [m] (it is moving, so waiting for it to stop would let it wander off).
    accept_radius: once the goal is labelled, an arm that stops (or creeps) closer to the goal than this [m]
      has done the task (the paper's people corrected until the goal was reached within 3 cm), so the
      person leaves it alone and waits for it to settle (the stopping rule of every teacher,
      :meth:`~services.experiments.teacher.Teacher.judge`, with this task's criterion). Correcting it there anyway is what made the earlier
      teacher need up to six rounds: a nudge at the labelled goal point falls on an axis the label made
      stiff, the force-preserving rule turns it into a stiffness change (softer, since the nudge shortens
      the attractor distance) and the next execution overshoots.
    variation, seed: a person never moves the same way twice: demonstration speeds, arc and dwell
      vary by up to ±``variation`` (relative), drawn from ``seed``.
    """

    feedback_hz: float = 20.0
    device_scale: float = 0.04
    pull_deflection: float = 0.25
    push_deflection: float = 0.2
    reaction_s: float = 0.25
    stuck_speed: float = 0.01
    patience_s: float = 0.6
    goal_tolerance: float = 0.03
    mark_radius: float = 0.008
    mark_speed: float = 0.05
    settle_s: float = 0.5
    round_timeout_s: float = 15.0
    max_rounds: int = 6
    hand_stiffness: float = 1000.0
    hand_damping: float = 60.0
    pull_speed: float = 0.06
    carry_speed: float = 0.15
    pull_distance: float = 0.08
    via_height: float = 0.06
    bulge: float = 0.01
    nudge_gain: float = 0.8
    burst_messages: int = 6
    demo_heights: tuple[float, ...] = ()
    variation: float = 0.0
    seed: int = 0
    dwell_s: float = 1.0
    leave_distance: float = 0.03
    accept_radius: float = 0.03

    def __post_init__(self) -> None:
        require_positive(self, ("feedback_hz", "device_scale", "stuck_speed", "patience_s", "goal_tolerance", "mark_radius",
                     "settle_s", "round_timeout_s", "hand_stiffness", "pull_speed", "carry_speed",
                     "pull_distance", "dwell_s", "leave_distance", "accept_radius"))
        for name in ("pull_deflection", "push_deflection"):
            if not 0 < getattr(self, name) <= 1:
                raise ConfigError(f"UnplugTeacherConfig.{name}={getattr(self, name)} must be in (0, 1]")
        if not 0 < self.nudge_gain <= 2 or self.burst_messages < 1:
            raise ConfigError("UnplugTeacherConfig.nudge_gain must be in (0, 2] and burst_messages >= 1")
        if not 0 <= self.variation < 1:
            raise ConfigError(f"UnplugTeacherConfig.variation={self.variation} must be in [0, 1)")
        if self.max_rounds < 1:
            raise ConfigError(f"UnplugTeacherConfig.max_rounds={self.max_rounds} must be >= 1")


@dataclass(frozen=True)
class UnplugRound(RoundRecord):
    """An unplug round as the person saw its end: is the plug out, how far the TCP was from the goal [m]."""

    plug_out: bool
    goal_error_seen: float


class UnplugTeacher(Teacher):
    """A person teaching the unplug task: demonstrate once, correct, mark the goal, repeat until clean.

    scene: what the person sees of the scene: ``goal`` (3,), ``socket_axis`` (3,) (the pulling direction).
    Call :meth:`step` with each observation (a dict with ``t``, ``tcp_pos``, ``twist``, ``task``).
    """

    Config = UnplugTeacherConfig
    task = "unplug"

    def __init__(self, scene: dict, config: UnplugTeacherConfig = UnplugTeacherConfig()) -> None:
        try:
            self.goal = np.asarray(scene["goal"], dtype=float).reshape(3)
            self.axis = np.asarray(scene.get("socket_axis", (0.0, 0.0, 1.0)), dtype=float).reshape(3)
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"the unplug teacher needs the scene's goal and socket_axis: {exc}") from None
        self.axis = self.axis / np.linalg.norm(self.axis)
        if config.variation > 0:
            rng = np.random.default_rng(config.seed)
            f = lambda: float(1.0 + config.variation * rng.uniform(-1.0, 1.0))  # noqa: E731
            config = dataclasses.replace(config, pull_speed=config.pull_speed * f(),
                                         carry_speed=config.carry_speed * f(), bulge=config.bulge * f(),
                                         via_height=config.via_height * f(), dwell_s=config.dwell_s * f())
        super().__init__(config)
        self.heights = list(config.demo_heights) or [config.via_height]
        self.demo_index = 0
        self.round_feedback = False
        self.goal_marked = False
        self.slow_since: float | None = None
        self.path: np.ndarray | None = None
        self.path_s = 0.0
        self.last_t: float | None = None
        self.view = DelayedView(config.reaction_s)
        self._burst_end = -np.inf
        self._pulling = False
        self._reset_sent = False
        self._closest, self._prev_dist = np.inf, np.inf  # this round's nearest approach to the goal

    def _device(self, direction: np.ndarray, deflection: float) -> tuple[float, float, float]:
        """A cap push: a unit direction scaled like the device (deflection × device_scale per message)."""
        n = np.linalg.norm(direction)
        if n == 0:
            return (0.0, 0.0, 0.0)
        v = direction / n * deflection * self.cfg.device_scale
        return tuple(float(a) for a in v)

    # -- one observation -----------------------------------------------------------------------------
    def step(self, obs: dict) -> TeacherAction:
        t = float(obs["t"])
        x = np.asarray(obs["tcp_pos"], dtype=float)
        speed = float(np.linalg.norm(np.asarray(obs["twist"], dtype=float)[:3]))
        seated = bool(obs.get("task", {}).get("plug_seated", False))
        dt = 0.0 if self.last_t is None else max(t - self.last_t, 0.0)
        self.last_t = t
        c = self.cfg
        if self.phase == "start":
            self._goto("demo_wait", t)
            return TeacherAction(event="record", note=Note.DEMONSTRATION_STARTED)
        if self.phase == "demo_wait":
            if t - self.phase_t >= 0.1:
                pull_end = x + self.axis * c.pull_distance
                side = np.cross(self.axis, self.goal - pull_end)
                side = side / np.linalg.norm(side) if np.linalg.norm(side) > 0 else side
                via = 0.5 * (pull_end + self.goal) + self.axis * self.heights[self.demo_index] + side * c.bulge
                self.path = np.array([x, pull_end, via, self.goal])
                self.path_s = 0.0
                self._goto("demo", t)
            return TeacherAction(hand=self.hand(x))
        if self.phase == "demo":
            pulled = np.dot(self.path[1] - self.path[0], self.path[1] - self.path[0]) ** 0.5
            speed_now = c.pull_speed if self.path_s < pulled else c.carry_speed
            self.path_s += speed_now * dt
            target, end = polyline_point(self.path, self.path_s)
            if end:
                self._goto("demo_dwell", t)
            return TeacherAction(hand=self.hand(target))
        if self.phase == "demo_dwell":
            if t - self.phase_t >= c.dwell_s:
                self.demo_index += 1
                detail = {"demo": self.demo_index}
                if self.demo_index < len(self.heights):  # end this one, put the plug back, record the next
                    self._goto("demo_next", t)
                    return TeacherAction(event="stop", note=Note.DEMONSTRATION_FINISHED, note_detail=detail)
                self._goto("demo_done", t)
                return TeacherAction(event="train", note=Note.DEMONSTRATION_FINISHED, note_detail=detail)
            return TeacherAction(hand=self.hand(self.goal))
        if self.phase == "demo_next":
            if t - self.phase_t < 0.1:
                return TeacherAction()
            if self.phase_t >= 0 and not self._reset_sent:
                self._reset_sent = True
                return TeacherAction(hand=HandCommand(action="reset"))
            if t - self.phase_t >= 0.4:
                self._reset_sent = False
                self._goto("demo_wait", t)
                return TeacherAction(event="record", note=Note.DEMONSTRATION_STARTED,
                                     note_detail={"demo": self.demo_index + 1})
            return TeacherAction()
        if self.phase == "demo_done":
            if t - self.phase_t >= 0.1:
                return self.next_round(t)
            return TeacherAction()
        if self.phase == "round_reset":
            if t - self.phase_t >= 0.3:
                self._goto("executing", t)
                self.slow_since = None
                self.view.clear()
                self.new_round()
                self._burst_end, self._pulling = -np.inf, False
                self._closest, self._prev_dist = np.inf, np.inf
                return TeacherAction(event="execute")
            return TeacherAction()
        if self.phase == "executing":  # the person acts on what they saw reaction_s ago
            _, x_seen, speed_seen, seated_seen = self.view.see(t, x, speed, seated)
            return self._watch(t, x_seen, speed_seen, seated_seen)
        if self.phase == "round_end":
            if t - self.phase_t >= 0.1:
                return self.next_round(t)
            return TeacherAction()
        return TeacherAction()

    def _watch(self, t: float, x: np.ndarray, speed: float, seated: bool) -> TeacherAction:
        c = self.cfg
        elapsed = t - self.phase_t
        slow = speed < c.stuck_speed
        self.slow_since = (self.slow_since if self.slow_since is not None else t) if slow else None
        slow_for = 0.0 if self.slow_since is None else t - self.slow_since
        to_goal = self.goal - x
        dist = float(np.linalg.norm(to_goal))
        device_tick = self.device_ready(t)
        # the stopping rule (Teacher.judge): the goal labelled and the plug out within accept_radius of it
        self.judge(self.goal_marked and not seated and dist < c.accept_radius)
        if elapsed > c.round_timeout_s:
            return self._end_round(t, seated, dist, "timeout")
        if not seated and dist < c.mark_radius and not self.goal_marked and speed < c.mark_speed:
            self.goal_marked = True  # the person presses the goal button as the arm reaches the goal
            return TeacherAction(event="goal")
        if not seated and dist < c.mark_radius and slow_for >= c.settle_s * 0.5:
            if slow_for >= c.settle_s:
                return self._end_round(t, seated, dist, "settled")
            return TeacherAction()
        if not seated and dist < c.goal_tolerance and self.goal_marked and slow_for >= c.settle_s * 2:
            return self._end_round(t, seated, dist, "settled")
        if self.burst:  # a nudge in progress: one device message per device period
            if device_tick:
                self._burst_end = t
                return self.send_queued(t)
            return TeacherAction()
        if seated and self._pulling and t - self.phase_t > c.patience_s:
            if device_tick:  # keep pulling until the plug is seen to come out
                return self.send(t, self._device(self.axis, c.pull_deflection))
            return TeacherAction()
        self._pulling = False
        waited = t - self._burst_end >= c.patience_s
        self._closest = min(self._closest, dist)
        # it got close and is now drifting off: a person steps in as they would for a stopped arm
        leaving = not seated and dist > self._closest + c.leave_distance and dist > self._prev_dist
        self._prev_dist = dist
        if (slow_for >= c.patience_s or leaving) and waited and device_tick and self.may_correct():
            self.round_feedback = True
            self._burst_end = t
            if seated:  # the plug does not come out: pull along the socket axis until it does
                self._pulling = True
                return self.send(t, self._device(self.axis, c.pull_deflection))
            # stopped short: nudge the attractor toward the goal by about the distance seen, in a short burst
            total = to_goal * c.nudge_gain
            n = max(1, int(np.ceil(np.linalg.norm(total) / (c.push_deflection * c.device_scale))))
            n = min(n, c.burst_messages)
            step = total / n
            self.queue_burst([step] * (n - 1))
            return self.send(t, step)
        return TeacherAction()

    def _end_round(self, t: float, seated: bool, dist: float, why: str) -> TeacherAction:
        success = (not seated) and dist <= self.cfg.goal_tolerance
        return self.finish_round(t, UnplugRound(round=self.round, feedback=self.round_feedback, success=success,
                                                ended=why, plug_out=not seated, goal_error_seen=dist))
