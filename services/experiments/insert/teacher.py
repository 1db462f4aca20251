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
import math
from dataclasses import dataclass, fields

import numpy as np

from ilosa.errors import ConfigError

from ..teacher import HandCommand, TeacherAction, polyline_point, require_positive
from ..metrics import push_time

HABITS = ("down", "align", "mixed")
#: the persona traits drawn uniformly from the config's (low, high) ranges
TRAITS = ("gain", "direction_noise", "reaction_s", "patience_s", "deflection", "demo_speed", "wobble", "nudge",
          "align_error", "lead_in_trust")


@dataclass(frozen=True)
class InsertTeacherConfig:
    """How the inserting person behaves (SI units: m, s); ranges are (low, high) for :func:`persona`.

    seed: which participant (draws the persona); vary: False gives every seed the middle of each range
      and the "mixed" habit (a nominal person, for tests).
    feedback_hz, device_scale, dead_band: the SpaceNavigator: message rate [Hz], attractor increment at
      full deflection [m] (0.04), normalised deflection below which an axis reads zero (0.05).
    gain: share of the seen error a burst adds up to; direction_noise: std of the noise added to the
      unit direction of a push; nudge: the sideways part of a push is at most this [m] (the person knows
      the hole is small and nudges until the peg slides); reaction_s: perception and reaction delay; patience_s: how long a stuck
      peg is watched before a push, and between pushes; deflection: how far the cap is pushed (0..1);
      demo_speed: hand speed while carrying the peg [m/s]; wobble: lateral wander of the carrying hand
      [m]; align_error: std of where the person thinks the hole's centre is when lining up the peg
      [m]; habit: "down" pushes mostly down and only a little sideways, "align" lines up first and
      then pushes down, "mixed" does both in one push once the peg is within ``mixed_within`` [m] of the
      hole ("random": the habits in turn by seed, so any three consecutive participants have all three).
      A "down" person presses a stuck peg ``stubborn`` times in a round before lining it up.
    seat_margin, presses_home: a careful person labels the goal with the peg pressed home, seen within
      ``seat_margin`` of the hole's floor [m], and presses a peg that is in but stops short down first
      (at most ``stubborn`` times); the others press the goal button as soon as the peg is in (past the
      success depth). ``presses_home`` is the share of careful people among the participants.
    hover: height of the peg tip above the mouth where the demonstrating hand lines it up [m].
    approach: height of the peg tip above the mouth where the carry ends, over the hole [m].
    insert_speed: hand speed pushing the peg down in the demonstration [m/s].
    lateral_tolerance: a peg whose tip is seen within this of the hole's centre counts as lined up [m].
    lead_in_trust: the socket's mouth is visibly bevelled (``chamfer`` in the scene); a person trusts
      this share of the bevel (plus half the clearance) to guide a pressed peg in, and presses instead
      of lining up once the peg is seen that close to the hole's centre (a trait: some are careful).
    stuck_speed: below this TCP speed [m/s] the peg is seen as stuck; settle_s: an inserted peg this
      long still ends the round; round_timeout_s: a round lasting longer fails; max_rounds: the
      person gives up after this many rounds; between_rounds_s: pause between rounds.
    burst_messages: at most this many messages in one push; push_depth: a downward push adds this
      much beyond the remaining depth [m].
    drift_speed, counter_s: a peg near the mouth seen sliding away from the hole faster than this [m/s]
      gets a counter-push of its velocity times counter_s [s] (and a little toward the hole); the velocity
      is judged over memory_s [s], and only beyond counter_beyond [m] from the hole's centre.
    hand_stiffness, hand_damping: the virtual hand [N/m, N s/m].
    """

    seed: int = 0
    vary: bool = True
    feedback_hz: float = 20.0
    device_scale: float = 0.04
    dead_band: float = 0.05
    gain: tuple = (0.5, 1.2)
    direction_noise: tuple = (0.05, 0.35)
    reaction_s: tuple = (0.2, 0.5)
    patience_s: tuple = (0.4, 1.5)
    deflection: tuple = (0.05, 0.1)
    demo_speed: tuple = (0.05, 0.12)
    wobble: tuple = (0.0, 0.008)
    nudge: tuple = (0.002, 0.005)
    align_error: tuple = (0.0005, 0.003)
    lead_in_trust: tuple = (0.2, 0.7)
    habit: str = "random"
    hover: float = 0.01
    approach: float = 0.03
    insert_speed: float = 0.03
    lateral_tolerance: float = 0.0004
    stuck_speed: float = 0.0015
    settle_s: float = 0.5
    round_timeout_s: float = 12.0
    max_rounds: int = 6
    between_rounds_s: float = 0.3
    burst_messages: int = 6
    push_depth: float = 0.005
    drift_speed: float = 0.005
    counter_s: float = 0.25
    memory_s: float = 0.2
    counter_beyond: float = 0.002
    stubborn: int = 3
    seat_margin: float = 0.0015
    presses_home: float = 0.5
    mixed_within: float = 0.004
    hand_stiffness: float = 1000.0
    hand_damping: float = 60.0

    def __post_init__(self) -> None:
        for name in TRAITS:
            v = getattr(self, name)
            try:
                lo, hi = (float(a) for a in v)
            except (TypeError, ValueError):
                raise ConfigError(f"InsertTeacherConfig.{name}={v!r} must be a range (low, high)") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
                raise ConfigError(f"InsertTeacherConfig.{name}={v!r} must satisfy 0 <= low <= high")
            object.__setattr__(self, name, (lo, hi))
        if not 0 < self.deflection[1] <= 1:
            raise ConfigError(f"InsertTeacherConfig.deflection={self.deflection} must lie in (0, 1]")
        require_positive(self, ("feedback_hz", "device_scale", "hover", "insert_speed", "lateral_tolerance", "stuck_speed",
                     "settle_s", "round_timeout_s", "hand_stiffness", "approach"))
        if self.demo_speed[0] <= 0 or self.patience_s[0] <= 0 or self.gain[0] <= 0:
            raise ConfigError("InsertTeacherConfig: demo_speed, patience_s and gain must be > 0")
        if not 0 <= self.dead_band < 1:
            raise ConfigError(f"InsertTeacherConfig.dead_band={self.dead_band} must be in [0, 1)")
        if self.habit not in HABITS + ("random",):
            raise ConfigError(f"InsertTeacherConfig.habit={self.habit!r}; valid: {', '.join(HABITS)}, random")
        if not 0 <= self.presses_home <= 1:
            raise ConfigError(f"InsertTeacherConfig.presses_home={self.presses_home} must be in [0, 1]")
        if self.max_rounds < 1 or self.burst_messages < 1:
            raise ConfigError("InsertTeacherConfig.max_rounds and burst_messages must be >= 1")


@dataclass(frozen=True)
class Persona:
    """One participant (units as in :class:`InsertTeacherConfig`)."""

    gain: float
    direction_noise: float
    reaction_s: float
    patience_s: float
    deflection: float
    demo_speed: float
    wobble: float
    nudge: float
    align_error: float
    lead_in_trust: float
    habit: str
    presses_home: bool = True

    def to_dict(self) -> dict:
        return {f.name: (getattr(self, f.name) if isinstance(getattr(self, f.name), (str, bool))
                         else round(float(getattr(self, f.name)), 6)) for f in fields(self)}


def persona(config: InsertTeacherConfig) -> Persona:
    """The participant for ``config.seed``: each trait uniform in its range (the middle if not ``vary``)."""
    rng = np.random.default_rng([config.seed, 0x1A5E27])
    traits = {}
    for name in TRAITS:
        lo, hi = getattr(config, name)
        u = float(rng.uniform()) if config.vary else 0.5
        traits[name] = lo + u * (hi - lo)
    habit = config.habit
    if habit == "random":  # balanced like a study's groups: seeds 0, 3, 6, ... push down first, and so on
        habit = HABITS[config.seed % len(HABITS)] if config.vary else "mixed"
    home = bool(rng.uniform() < config.presses_home) if config.vary else True
    return Persona(habit=habit, presses_home=home, **traits)


class InsertTeacher:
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
        except (KeyError, ValueError, TypeError) as exc:
            raise ConfigError(f"the insert teacher needs the scene's goal and socket_pos: {exc}") from None
        self.cfg = config
        self.person = persona(config)
        self._rng = np.random.default_rng([config.seed, 0x5EE])
        self.phase = "start"
        self.phase_t = 0.0
        self.round = 0
        self.round_input = False
        self.round_msgs: list[float] = []
        self.round_kinds: collections.Counter = collections.Counter()
        self.goal_marked = False
        self.last_t: float | None = None
        self.rounds: list[dict] = []
        self.finished = False
        self.success = False
        self.demo_retries = 0
        self.max_depth = 0.0
        self._down_pushes = 0
        self._home_presses = 0
        self._seen: collections.deque = collections.deque()
        self._slow_since: float | None = None
        self._burst: list[np.ndarray] = []
        self._burst_end = -np.inf
        self._last_msg_t = -np.inf
        self._path: np.ndarray | None = None
        self._path_s = 0.0
        self._hand_target = np.zeros(3)
        self._aim = self.mouth[:2].copy()
        self._depth_best = 0.0
        self._progress_t = 0.0

    # -- helpers ---------------------------------------------------------------------------------
    def _goto(self, phase: str, t: float) -> None:
        self.phase, self.phase_t = phase, t

    def _hand(self, target: np.ndarray, action: str = "none") -> HandCommand:
        self._hand_target = np.asarray(target, dtype=float)
        return HandCommand(True, tuple(float(a) for a in target), self.cfg.hand_stiffness, self.cfg.hand_damping,
                           action)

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
        return TeacherAction(event="record", note="demonstration_started", note_detail={"persona":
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
        return TeacherAction(hand=self._hand(x))

    def _phase_demo_carry(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        self._path_s += self.person.demo_speed * dt
        target, end = polyline_point(self._path, self._path_s)
        if end:
            self._aim = self._aim_point()
            self._goto("demo_align", t)
        return TeacherAction(hand=self._hand(target))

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
        return TeacherAction(hand=self._hand(hand))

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
            return TeacherAction(hand=self._hand(self._hover_tcp(self._aim, 2 * self.cfg.hover)),
                                 note="demonstration_retry", note_detail={"retry": self.demo_retries})
        return TeacherAction(hand=self._hand(hand))

    def _phase_demo_dwell(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        if t - self.phase_t >= 0.5:
            self._goto("demo_done", t)
            return TeacherAction(event="train", note="demonstration_finished",
                                 note_detail={"retries": self.demo_retries, "depth": depth})
        return TeacherAction(hand=self._hand(self._hand_target))

    def _phase_demo_done(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        if t - self.phase_t >= 0.1:
            return self._start_round(t)
        return TeacherAction()

    # -- rounds ----------------------------------------------------------------------------------------
    def _start_round(self, t: float) -> TeacherAction:
        last = self.rounds[-1] if self.rounds else None
        if last is not None and last["success"] and not last["feedback"]:
            self.finished, self.success = True, True
        elif self.round >= self.cfg.max_rounds:
            self.finished, self.success = True, False
        if self.finished:
            self._goto("done", t)
            return TeacherAction(note="session_finished", note_detail={
                "rounds": self.round, "success": self.success,
                "rounds_of_correction": sum(1 for r in self.rounds if r["feedback"]),
                "persona": self.person.to_dict()})
        self.round += 1
        self.round_input = False
        self.round_msgs = []
        self.round_kinds = collections.Counter()
        self.max_depth = 0.0
        self._down_pushes = 0
        self._home_presses = 0
        self._goto("round_reset", t)
        return TeacherAction(hand=HandCommand(action="reset"), note="round_started", note_detail={"round": self.round})

    def _phase_round_reset(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        if t - self.phase_t >= self.cfg.between_rounds_s:
            self._goto("executing", t)
            self._seen.clear()
            self._slow_since = None
            self._burst, self._burst_end = [], -np.inf
            return TeacherAction(event="execute")
        return TeacherAction()

    def _phase_round_end(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        if t - self.phase_t >= 0.1:
            return self._start_round(t)
        return TeacherAction()

    def _phase_executing(self, t, dt, x, tip, depth, speed) -> TeacherAction:
        p, c = self.person, self.cfg
        self.max_depth = max(self.max_depth, depth)
        self._seen.append((t, x, tip, depth, speed))  # what was seen, kept a little beyond the reaction delay
        while len(self._seen) > 1 and self._seen[1][0] <= t - p.reaction_s - c.memory_s:
            self._seen.popleft()
        i = 0
        while i + 1 < len(self._seen) and self._seen[i + 1][0] <= t - p.reaction_s:
            i += 1
        t_s, x_s, tip_s, depth_s, speed_s = self._seen[i]
        inserted = depth_s >= self.success_depth
        slow = speed_s < c.stuck_speed
        self._slow_since = (self._slow_since if self._slow_since is not None else t) if slow else None
        slow_for = 0.0 if self._slow_since is None else t - self._slow_since
        device_tick = t - self._last_msg_t >= 1.0 / c.feedback_hz - 1e-9
        if t - self.phase_t > c.round_timeout_s:
            return self._end_round(t, depth, "timeout")
        if self._burst:  # a push in progress: one message per device period
            if device_tick:
                return self._send(t, self._burst.pop(0))
            return TeacherAction()
        if inserted and slow_for >= c.settle_s:
            if not self.goal_marked:  # the peg is in: label the goal, once in the session
                home = (not p.presses_home or depth_s >= self.hole_depth - c.seat_margin
                        or self._home_presses >= c.stubborn)
                if not home:  # in, but not pressed home yet: press it down first, then label
                    if slow_for >= c.settle_s + p.patience_s and t - self._burst_end >= p.patience_s and device_tick:
                        self._home_presses += 1
                        return self._plan(t, "press", np.array([0.0, 0.0, -(self.hole_depth - depth_s) - c.push_depth]),
                                          tip_s, depth_s)
                    return TeacherAction()
                self.goal_marked = self.round_input = True
                self._slow_since = t
                return TeacherAction(event="goal", note="goal_pressed", note_detail={"depth": depth_s})
            return self._end_round(t, depth, "inserted")
        if inserted or t - self._burst_end < p.patience_s or not device_tick:
            return TeacherAction()
        if slow_for >= p.patience_s:
            return self._push(t, x_s, tip_s, depth_s)
        drift = self._drift(t_s, tip_s) if depth_s <= 0.0 else None
        if drift is not None:
            return self._plan(t, "counter", drift, tip_s, depth_s)
        return TeacherAction()

    def _drift(self, t_s: float, tip: np.ndarray) -> np.ndarray | None:
        """A counter-push if the peg, near the mouth and not in, is seen sliding away from the hole."""
        c = self.cfg
        if len(self._seen) < 2 or tip[2] - self.mouth[2] > c.approach:
            return None
        # the lateral velocity seen over the memory_s before what is acted on now
        old = self._seen[0]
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
        misaligned = float(np.max(np.abs(lateral))) > self._window()
        down = np.array([0.0, 0.0, min(0.0, self.goal[2] - x[2]) - c.push_depth])
        if misaligned:
            if p.habit == "align":  # line up first; the robot's own push down holds the peg on the rim
                kind, total = "align", lateral
            elif p.habit == "down" and self._down_pushes < c.stubborn:  # pressing a stuck peg first
                self._down_pushes += 1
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
        self._burst = msgs[1:]
        act = self._send(t, msgs[0])
        lateral = self.mouth[:2] - tip[:2]
        return TeacherAction(feedback=act.feedback, note="push", note_detail={
            "kind": kind, "messages": len(msgs), "depth": depth, "lateral_mm": float(np.linalg.norm(lateral) * 1e3)})

    def _send(self, t: float, msg: np.ndarray) -> TeacherAction:
        self._last_msg_t = self._burst_end = t
        self.round_input = True
        self.round_msgs.append(t)
        return TeacherAction(feedback=tuple(float(v) for v in msg))

    def _end_round(self, t: float, depth: float, why: str) -> TeacherAction:
        c = self.cfg
        inserted = depth >= self.success_depth
        record = {"round": self.round, "feedback": self.round_input, "success": inserted, "inserted": inserted,
                  "depth_seen": depth, "max_depth": self.max_depth, "ended": why,
                  "feedback_messages": len(self.round_msgs),
                  "feedback_time_s": push_time(self.round_msgs, period_s=1.0 / c.feedback_hz),
                  "pushes": dict(self.round_kinds), "goal_marked": self.goal_marked}
        self.rounds.append(record)
        self._goto("round_end", t)
        return TeacherAction(event="stop", note="round_finished", note_detail=record)

