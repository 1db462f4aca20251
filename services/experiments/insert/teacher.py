"""A scripted non-expert teaching the plug insertion (paper §IV, "Evaluation with Non-Expert Users").

The person sees what a person at the table sees: the arm's motion, the peg and the hole
(``peg_tip``, the socket's mouth from the scene), how deep the peg is (``insertion_depth``,
``inserted``) and the time. They never read the policy.

Session: one kinesthetic demonstration (guide the peg by hand from the start pose to above the hole,
line it up, push it down into the hole; a peg caught on the edge is lifted a little, lined up again
and pushed again), then rounds of execution. While the robot runs, the person watches with a
reaction delay; when the peg hangs above the hole or sits on its edge they nudge the attractor with
the SpaceNavigator in short bursts (line it up over the hole, push it down), and once the peg is in
they press the goal button (once in the session). Between rounds the scene is put back. The session
succeeds when a round inserts the peg without any input (no correction, no goal label): that round
is the verification, and every earlier round with input is a round of correction.

Fifteen participants differ: :func:`persona` draws one person's gain, noise on the direction of
their pushes, reaction delay, patience, push habit, demonstration speed, hand wobble and lining-up
accuracy from ``InsertTeacherConfig.seed``. Everything else is a pure function of the observations,
so a lockstep run with a seed is repeatable.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from ilosa.errors import ConfigError

from ..contract import Note, RoundRecord
from ..metrics import push_time
from ..teacher import DelayedView, HandCommand, Teacher, TeacherAction, polyline_point
from .persona import InsertTeacherConfig, persona


@dataclass(frozen=True)
class InsertRound(RoundRecord):
    """An insertion round as the participant saw its end.

    inserted: the peg seen past the success depth (also ``success``); depth_seen, max_depth: its depth at
    the end and the deepest this round [m]; feedback_messages, feedback_time_s: the round's device messages
    and the time spent pushing [s]; pushes: how many pushes of each kind (down, align, mixed, press,
    counter, lift); goal_marked: the goal label was given (in this round or before).
    """

    inserted: bool
    depth_seen: float
    max_depth: float
    feedback_messages: int
    feedback_time_s: float
    pushes: dict
    goal_marked: bool


class InsertTeacher(Teacher):
    """A person teaching the insertion: demonstrate once, correct in rounds, mark the goal, repeat until clean.

    scene: what the person sees of the scene: ``goal`` (TCP of a fully inserted peg), ``socket_pos``
    (centre of the hole's mouth), ``hole_width``, ``peg_reach`` (tip beyond the TCP).
    Observations: ``t``, ``tcp_pos``, ``twist``, ``task`` (``insertion_depth``, ``inserted``, ``peg_tip``).
    """

    Config = InsertTeacherConfig
    task = "insert"

    def __init__(self, scene: dict, config: InsertTeacherConfig = InsertTeacherConfig()) -> None:
        try:
            self.goal = np.asarray(scene["goal"], dtype=float).reshape(3)
            self.mouth = np.asarray(scene["socket_pos"], dtype=float).reshape(3)
            self.reach = float(scene.get("peg_reach", self.goal[2] - self.mouth[2] + scene.get("hole_depth", 0.03)))
            self.success_depth = float(scene.get("success_depth", 0.025))
            self.chamfer = float(scene.get("chamfer", 0.0))
            self.hole_depth = float(scene.get("hole_depth", self.success_depth))
            self.clearance = float(scene.get("clearance", 0.0))
            hole_half = float(scene.get("hole_width", 0.0)) / 2
            # half the mouth's width at the top: a peg tip beyond it (per axis) is not over the opening at all
            self.mouth_half = float(scene.get("mouth_width", 2 * (hole_half + self.chamfer))) / 2
        except (KeyError, ValueError, TypeError) as exc:
            raise ConfigError(f"the insert teacher needs the scene's goal and socket_pos: {exc}") from None
        super().__init__(config)
        self.person = persona(config)
        self._rng = np.random.default_rng([config.seed, 0x5EE])
        self.round_input = False
        self.round_kinds: collections.Counter = collections.Counter()
        self.goal_marked = False
        self.last_t: float | None = None
        self.demo_retries = 0
        self.max_depth = 0.0
        self._down_pushes = 0
        self._press_depth = -np.inf  # the depth seen when this round's last press on a stuck peg began
        self._home_presses = 0
        # what was seen, kept a little beyond the reaction delay (memory_s) to judge a drift
        self.view = DelayedView(self.person.reaction_s, config.memory_s)
        self._slow_since: float | None = None
        self._burst_end = -np.inf
        self._path: np.ndarray | None = None
        self._path_s = 0.0
        self._hand_target = np.zeros(3)
        self._aim = self.mouth[:2].copy()
        self._depth_best = 0.0
        self._progress_t = 0.0
        self._counters_needless = False  # see _start_round
        self._presses_failed = False  # see _start_round

    # -- helpers ---------------------------------------------------------------------------------
    def hand(self, target: np.ndarray, action: str = "none") -> HandCommand:
        """The hand toward ``target`` (3,) [m], remembered: the demonstration moves the hand from there."""
        self._hand_target = np.asarray(target, dtype=float)
        return super().hand(target, action)

    def _hover_tcp(self, xy: np.ndarray, hover: float) -> np.ndarray:
        """TCP position with the peg tip ``hover`` above the mouth, over ``xy``."""
        return np.array([xy[0], xy[1], self.mouth[2] + hover + self.reach])

    def _device(self, v: np.ndarray) -> np.ndarray:
        """One device message for the wanted increment ``v`` [m]: per-axis dead band, full-scale clip."""
        s = self.cfg.device_scale
        u = np.clip(v / s, -1.0, 1.0)
        u[np.abs(u) < self.cfg.dead_band] = 0.0
        return u * s

    def _noisy(self, direction: np.ndarray) -> np.ndarray:
        """The person's push direction: the intended unit direction plus noise, same length."""
        n = float(np.linalg.norm(direction))
        if n == 0:
            return direction
        d = direction / n + self._rng.normal(0.0, self.person.direction_noise, 3)
        return d / np.linalg.norm(d) * n

    # -- one observation -----------------------------------------------------------------------------
    def step(self, obs: dict) -> TeacherAction:
        t = float(obs["t"])
        x = np.asarray(obs["tcp_pos"], dtype=float)
        task = obs.get("task", {})
        depth = float(task.get("insertion_depth", 0.0))
        tip = np.asarray(task.get("peg_tip", x - np.array([0, 0, self.reach])), dtype=float)
        speed = float(np.linalg.norm(np.asarray(obs["twist"], dtype=float)[:3]))
        dt = 0.0 if self.last_t is None else max(t - self.last_t, 0.0)
        self.last_t = t
        handler = getattr(self, f"_phase_{self.phase}", None)
        if handler is None:
            return TeacherAction()
        return handler(t, dt, x, tip, depth, speed)

    # -- demonstration ---------------------------------------------------------------------------------
    def _phase_start(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        self._goto("demo_grab", t)
        return TeacherAction(event="record", note=Note.DEMONSTRATION_STARTED, note_detail={"persona":
                                                                                         self.person.to_dict()})

    def _phase_demo_grab(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        if t - self.phase_t >= 0.1:
            p = self.person
            above = self._hover_tcp(self.mouth[:2], self.cfg.approach)
            lift = np.array([x[0], x[1], max(x[2], above[2])])  # a hand carries high, then goes down over the hole
            over = np.array([above[0], above[1], lift[2]])
            mid = 0.5 * (lift + over)
            side = np.cross([0.0, 0.0, 1.0], over - lift)
            side = side / np.linalg.norm(side) if np.linalg.norm(side) > 0 else side
            wob = p.wobble * float(self._rng.uniform(-1.0, 1.0))
            self._path = np.array([x, lift, mid + side * wob, over, above])
            self._path_s = 0.0
            self._goto("demo_carry", t)
        return TeacherAction(hand=self.hand(x))

    def _phase_demo_carry(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        self._path_s += self.person.demo_speed * dt
        target, end = polyline_point(self._path, self._path_s)
        if end:
            self._aim = self._aim_point()
            self._goto("demo_align", t)
        return TeacherAction(hand=self.hand(target))

    def _aim_point(self) -> np.ndarray:
        """Where the person believes the hole's centre is, this time they look (xy) [m]."""
        return self.mouth[:2] + self._rng.normal(0.0, self.person.align_error, 2)

    def _phase_demo_align(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        """Lower the peg to just above the mouth over the aimed point, wait until it is still."""
        target = self._hover_tcp(self._aim, self.cfg.hover)
        step = target - self._hand_target
        n = float(np.linalg.norm(step))
        lim = self.cfg.insert_speed * dt
        hand = target if n <= lim else self._hand_target + step / n * lim
        if n <= lim and speed < self.cfg.stuck_speed and t - self.phase_t > 0.3:
            self._depth_best, self._progress_t = depth, t
            self._goto("demo_insert", t)
        return TeacherAction(hand=self.hand(hand))

    def _phase_demo_insert(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        """Push the peg straight down; caught on the edge (no progress), lift, aim again and retry."""
        target = np.array([self._aim[0], self._aim[1], self.goal[2]])
        step = target - self._hand_target
        n = float(np.linalg.norm(step))
        lim = self.cfg.insert_speed * dt
        hand = target if n <= lim else self._hand_target + step / n * lim
        if depth > self._depth_best + 0.001:
            self._depth_best, self._progress_t = depth, t
        if depth >= self.success_depth and n <= lim and speed < self.cfg.stuck_speed:
            self._goto("demo_dwell", t)
        elif t - self._progress_t > self.person.patience_s + 1.0 and depth < self.success_depth:
            self.demo_retries += 1  # caught on the edge: back up, look again
            self._aim = self._aim_point()
            self._goto("demo_align", t)
            return TeacherAction(hand=self.hand(self._hover_tcp(self._aim, 2 * self.cfg.hover)),
                                 note=Note.DEMONSTRATION_RETRY, note_detail={"retry": self.demo_retries})
        return TeacherAction(hand=self.hand(hand))

    def _phase_demo_dwell(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        if t - self.phase_t >= 0.5:
            self._goto("demo_done", t)
            return TeacherAction(event="train", note=Note.DEMONSTRATION_FINISHED,
                                 note_detail={"retries": self.demo_retries, "depth": depth})
        return TeacherAction(hand=self.hand(self._hand_target))

    def _phase_demo_done(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        if t - self.phase_t >= 0.1:
            return self._start_round(t)
        return TeacherAction()

    # -- rounds ----------------------------------------------------------------------------------------
    def _start_round(self, t: float) -> TeacherAction:
        last = self.rounds[-1] if self.rounds else None
        clean = last is not None and last.success and not last.feedback
        if clean or self.round >= self.cfg.max_rounds:
            return self.finish_session(t, clean, rounds_of_correction=sum(1 for r in self.rounds if r.feedback),
                                       persona=self.person.to_dict())
        # a person who saw the peg go in last round with nothing but drift counters from them knows the robot
        # manages that slide: they no longer pre-empt it (seed 8300 countered once every round, each time
        # needlessly, so no round was ever clean); a stalled peg still gets their help
        self._counters_needless = (last is not None and last.inserted and bool(last.pushes)
                                   and set(last.pushes) == {"counter"})
        # a "down" person whose presses on a stuck peg did not get it in (the round failed) lines it up first
        # from then on: pressing on the rim teaches the policy to press there (seeds 8301, 8313)
        if last is not None and not last.inserted and last.pushes.get("down"):
            self._presses_failed = True
        self.round += 1
        self.round_input = False
        self.new_round()
        self.round_kinds = collections.Counter()
        self.max_depth = 0.0
        self._down_pushes = 0
        self._press_depth = -np.inf
        self._home_presses = 0
        self._goto("round_reset", t)
        return TeacherAction(hand=HandCommand(action="reset"), note=Note.ROUND_STARTED, note_detail={"round": self.round})

    def _phase_round_reset(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        if t - self.phase_t >= self.cfg.between_rounds_s:
            self._goto("executing", t)
            self.view.clear()
            self._slow_since = None
            self.burst.clear()
            self._burst_end = -np.inf
            return TeacherAction(event="execute")
        return TeacherAction()

    def _phase_round_end(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        if t - self.phase_t >= 0.1:
            return self._start_round(t)
        return TeacherAction()

    def _phase_executing(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        p, c = self.person, self.cfg
        self.max_depth = max(self.max_depth, depth)
        t_s, x_s, tip_s, depth_s, speed_s = self.view.see(t, x, tip, depth, speed)
        inserted = depth_s >= self.success_depth
        slow = speed_s < c.stuck_speed
        self._slow_since = (self._slow_since if self._slow_since is not None else t) if slow else None
        slow_for = 0.0 if self._slow_since is None else t - self._slow_since
        device_tick = self.device_ready(t)
        home = (not p.presses_home or depth_s >= self.hole_depth - c.seat_margin or self._home_presses >= c.stubborn)
        # the stopping rule (Teacher.judge): the peg seen in, as far as this person wants it
        self.judge(inserted and home)
        if t - self.phase_t > c.round_timeout_s:
            return self._end_round(t, depth, "timeout")
        if self.burst:  # a push in progress: one message per device period
            if device_tick:
                return self._send(t, self.burst.popleft())
            return TeacherAction()
        if inserted and slow_for >= c.settle_s:
            if not self.goal_marked:  # the peg is in: label the goal, once in the session
                if not home:  # in, but not pressed home yet: press it down first, then label
                    if slow_for >= c.settle_s + p.patience_s and t - self._burst_end >= p.patience_s and device_tick:
                        self._home_presses += 1
                        return self._plan(t, "press", np.array([0.0, 0.0, -(self.hole_depth - depth_s) - c.push_depth]),
                                          tip_s, depth_s)
                    return TeacherAction()
                self.goal_marked = self.round_input = True
                self._slow_since = t
                return TeacherAction(event="goal", note=Note.GOAL_PRESSED, note_detail={"depth": depth_s})
            return self._end_round(t, depth, "inserted")
        if inserted or t - self._burst_end < p.patience_s or not device_tick:
            return TeacherAction()
        if slow_for >= p.patience_s:
            return self._push(t, x_s, tip_s, depth_s)
        drift = self._drift(t_s, tip_s) if depth_s <= 0.0 and not self._counters_needless else None
        if drift is not None:
            return self._plan(t, "counter", drift, tip_s, depth_s)
        return TeacherAction()

    def _drift(self, t_s: float, tip: np.ndarray) -> np.ndarray | None:
        """A counter-push if the peg, near the mouth and not in, is seen sliding away from the hole."""
        c = self.cfg
        if len(self.view) < 2 or tip[2] - self.mouth[2] > c.approach:
            return None
        # the lateral velocity seen over the memory_s before what is acted on now
        old = self.view.oldest
        if t_s - old[0] < 0.5 * c.memory_s:
            return None
        v = (tip[:2] - old[2][:2]) / (t_s - old[0])
        to_hole = self.mouth[:2] - tip[:2]
        # a peg seen over the mouth (hole plus lead-in) is guided in by the bevel: no need to counter
        beyond = max(c.counter_beyond, self.chamfer + self.clearance / 2)
        if float(np.max(np.abs(to_hole))) <= beyond or float(np.linalg.norm(v)) < c.drift_speed or v @ to_hole >= 0:
            return None
        return np.r_[-v * c.counter_s + 0.3 * to_hole, 0.0]

    def _window(self) -> float:
        """Lined up: the peg tip seen within the clearance of the hole's centre, or as far into the visible
        lead-in as this person trusts the bevel to guide a pressed peg (per axis, the hole is square) [m]."""
        return max(self.cfg.lateral_tolerance, self.person.lead_in_trust * (self.chamfer + self.clearance / 2))

    def _push(self, t: float, x: np.ndarray, tip: np.ndarray, depth: float) -> TeacherAction:
        """Plan a burst from what was seen: line the peg up over the hole and/or push it down."""
        p, c = self.person, self.cfg
        lateral = np.r_[self.mouth[:2] - tip[:2], 0.0]
        off = float(np.max(np.abs(lateral)))
        misaligned = off > self._window()
        down = np.array([0.0, 0.0, min(0.0, self.goal[2] - x[2]) - c.push_depth])
        if off > self.mouth_half:
            # the peg came down beside the hole (on the socket's top or the table), not over the opening:
            # pressing cannot put it in, and the robot's own press holds it there by friction. Whatever their
            # habit, a person lifts it a little and moves it over the hole, as they did in the demonstration
            # (seeds 8313, 9702: after presses on the rim the policy pressed early and landed 3 cm short)
            kind, total = "lift", lateral + np.array([0.0, 0.0, c.lift])
        elif misaligned:
            if p.habit == "align":  # line up first; the robot's own push down holds the peg on the rim
                kind, total = "align", lateral
            elif (p.habit == "down" and self._down_pushes < c.stubborn and not self._presses_failed
                  and depth > self._press_depth + c.press_progress):
                # pressing a stuck peg first, again only while a press is seen to take it deeper: a press
                # that did not help is not repeated (seeds 8313, 9702: three presses on the rim stiffened
                # the whole descent, ℓ = 0.1 m, and later landings came down 3 cm short)
                self._down_pushes += 1
                self._press_depth = depth
                kind, total = "down", 0.5 * lateral + down
            elif p.habit == "mixed" and float(np.linalg.norm(lateral)) < c.mixed_within:
                kind, total = "mixed", lateral + 0.3 * down
            else:
                kind, total = "align", lateral
        else:
            kind, total = "press", down
        return self._plan(t, kind, total, tip, depth)

    def _plan(self, t: float, kind: str, total: np.ndarray, tip: np.ndarray, depth: float) -> TeacherAction:
        """Turn a wanted total increment into a burst of device messages (gain, noise, dead band)."""
        p, c = self.person, self.cfg
        total = p.gain * np.asarray(total, dtype=float)
        lat = float(np.linalg.norm(total[:2]))
        if lat > p.nudge:
            total[:2] *= p.nudge / lat
        total = self._noisy(total)
        # the cap is pushed to the person's deflection, message after message, until the total is given
        step_len = p.deflection * c.device_scale
        n = int(min(c.burst_messages, max(1, round(float(np.linalg.norm(total)) / step_len))))
        step = total / max(float(np.linalg.norm(total)), 1e-12) * step_len
        msgs = [self._device(step) for _ in range(n)]
        msgs = [m for m in msgs if np.any(m != 0.0)] or [self._device(step / np.max(np.abs(step)) * step_len)]
        self.round_kinds[kind] += 1
        self.burst.clear()
        self.queue_burst(msgs[1:])
        act = self._send(t, msgs[0])
        lateral = self.mouth[:2] - tip[:2]
        return TeacherAction(feedback=act.feedback, note=Note.PUSH, note_detail={
            "kind": kind, "messages": len(msgs), "depth": depth, "lateral_mm": float(np.linalg.norm(lateral) * 1e3)})

    def _send(self, t: float, msg: np.ndarray) -> TeacherAction:
        self._burst_end = t
        self.round_input = True
        return self.send(t, msg)

    def _end_round(self, t: float, depth: float, why: str) -> TeacherAction:
        c = self.cfg
        inserted = depth >= self.success_depth
        times = [m[0] for m in self.round_messages]
        return self.finish_round(t, InsertRound(
            round=self.round, feedback=self.round_input, success=inserted, ended=why, inserted=inserted,
            depth_seen=depth, max_depth=self.max_depth, feedback_messages=len(times),
            feedback_time_s=push_time(times, period_s=1.0 / c.feedback_hz), pushes=dict(self.round_kinds),
            goal_marked=self.goal_marked))

