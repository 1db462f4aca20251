"""A scripted person teaching pick and place with the hand (issue #30): grasp the block at A, carry it, place it at B.

What the person sees: the TCP (position, velocity), the hand's width (``gripper_width`` of the state: a person
sees the fingers), the block (``task.block_pos``, ``task.placed``), the scene's A and B (``block_start``,
``goal``) and the time. It never reads the policy. What it does:

1. **Demonstration** (``record``, kinesthetic): guides the arm by hand in one continuous motion, as a person
   does who knows the arm learns where to move from how it moved (a pause would teach it to stop there): down
   on a slant to the grasp height ``rise`` behind A, then level along +x so the open fingers (they close along
   y) slide round the block, slowing to ``slow_speed`` near it, pressing the gripper button just before the
   hand is at it, going on level ``overrun`` past it while the fingers close, then straight up; across at the carry height along an arc;
   straight down onto B, pressing the button ``release_lead`` above it and leaving level along +x while the fingers open (they
   slide off the block's sides), then up; then a pause and ``train``. Way in and way out differ at both ends,
   so no position is taught twice in opposite directions.
2. **Rounds**: puts the scene back (``reset``: block at A, arm at the start), ``execute``, and watches. The round
   ends when the block rests at B let go and the arm is slow (``placed``), when the block fell elsewhere
   (it rests on the table away from A and from B, or is left at A after the arm has risen away) or at
   ``round_timeout_s``. A round in which the block was placed without any input from the person is the clean
   success the session stops at. After a round in which the hand missed the block (it closed too late, or not
   at all), the person corrects the gripper in the next: as the hand comes low and in line toward the block,
   ``grasp_radius`` behind it, the person presses the gripper button if the hand is still open (a gripper
   correction, :meth:`ilosa.Policy.correct_gripper`: the hand closes there from then on); a hand seen closing
   1.5 cm farther back than that (it would push the block away) the person opens with a press.

Speeds, dwell and the carry arc vary by up to ±``variation`` (relative), drawn from ``seed``: a person never
moves the same way twice. Every step is a pure function of the observations and the configuration.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ilosa.errors import ConfigError

from ..contract import Note, RoundRecord
from ..teacher import HandCommand, Teacher, TeacherAction, polyline_point, require_positive


@dataclass(frozen=True)
class PickTeacherConfig:
    """How the scripted person behaves (SI units).

    grasp_height: TCP height where the button closes the hand on the block [m] (5 mm over its centre, so the
      pads clear the table); place_height: TCP height where the button opens it [m];
    carry_height: height of the carry [m]; rise: how far [m] the way out of A (toward B) and of B (along +x)
      runs horizontally while it climbs to the carry height; arc: sideways bulge of the carry [m];
    move_speed: hand speed along the path [m/s], slow_speed within slow_radius [m] of A and B (the speed ramps
      linearly between); press_lead: the person presses to close this far [m] before the hand is at the block
      (the fingers take 0.4 s to close; the pads hold the block while the TCP is within 3 cm of its centre along x);
      overrun: the hand goes on level this far [m] past A while the fingers close, then up;
      release_lead: the person presses to open this far [m] above the place (the block drops that far);
      dwell_s: the pause at the end before training;
    round_timeout_s: longest round [s]; max_rounds: rounds before the person gives up;
    grasp_radius: after a round in which the hand missed the block, the person presses the gripper button as the
      hand, low and in line with the block, comes within this distance [m] behind it (the fingers' 0.4 s);
    hand_stiffness [N/m], hand_damping [N s/m]: the person's grip on the arm;
    feedback_hz, device_scale: the SpaceNavigator (unused by this teacher but the device's rate is shared);
    variation, seed: ±variation of the speeds, dwell and arc, drawn from seed.
    """

    grasp_height: float = 0.025
    place_height: float = 0.027
    carry_height: float = 0.12
    rise: float = 0.05
    arc: float = 0.02
    move_speed: float = 0.1
    slow_speed: float = 0.01
    slow_radius: float = 0.05
    press_lead: float = 0.015
    release_lead: float = 0.025
    overrun: float = 0.015
    dwell_s: float = 0.5
    round_timeout_s: float = 25.0
    max_rounds: int = 4
    hand_stiffness: float = 1500.0
    hand_damping: float = 80.0
    feedback_hz: float = 20.0
    device_scale: float = 0.04
    grasp_radius: float = 0.035
    variation: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        require_positive(self, ("grasp_height", "place_height", "carry_height", "rise", "move_speed", "slow_speed",
                                "slow_radius", "dwell_s", "round_timeout_s", "hand_stiffness",
                                "feedback_hz", "device_scale", "grasp_radius"))
        if not 0 <= self.variation < 1:
            raise ConfigError(f"PickTeacherConfig.variation={self.variation} must be in [0, 1)")
        if self.max_rounds < 1:
            raise ConfigError(f"PickTeacherConfig.max_rounds={self.max_rounds} must be >= 1")


@dataclass(frozen=True)
class PickRound(RoundRecord):
    """A pick round as the person saw its end: where the block was [m], how far from B [m]."""

    block_seen: tuple[float, float, float]
    place_error_seen: float


class PickTeacher(Teacher):
    """A person teaching pick and place (see the module docstring); ``scene``: ``block_start``, ``goal`` (3,)."""

    Config = PickTeacherConfig
    task = "pick"

    def __init__(self, scene: dict, config: PickTeacherConfig = PickTeacherConfig()) -> None:
        try:
            self.a = np.asarray(scene["block_start"], dtype=float).reshape(3)
            self.b = np.asarray(scene["goal"], dtype=float).reshape(3)
            self.tolerance = float(scene.get("place_tolerance", 0.02))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"the pick teacher needs the scene's block_start and goal: {exc}") from None
        if config.variation > 0:
            rng = np.random.default_rng(config.seed)
            f = lambda: float(1.0 + config.variation * rng.uniform(-1.0, 1.0))  # noqa: E731
            config = dataclasses.replace(config, move_speed=config.move_speed * f(), arc=config.arc * f(),
                                         dwell_s=config.dwell_s * f(), slow_speed=config.slow_speed * f(),
                                         rise=config.rise * f())
        super().__init__(config)
        self.last_t: float | None = None
        self.path: np.ndarray | None = None
        self.keys: list[tuple[float, str]] = []  # arc lengths [m] where the button is pressed
        self.path_s = 0.0
        self.round_feedback = False
        self.correct_grasp = False  # the last round failed to pick the block up: press the button at it
        self._pressed = False
        self._was_held = False
        self._resting_since: float | None = None

    # -- the demonstration's plan ------------------------------------------------------------------------
    def _plan(self, x: np.ndarray) -> None:
        """The hand's path from ``x`` and the arc lengths [m] at which it reaches A and B (module docstring)."""
        c = self.cfg
        grasp = np.array([*self.a[:2], c.grasp_height])
        place = np.array([*self.b[:2], c.place_height])
        toward = (self.b - self.a)[:2]
        toward = np.r_[toward / np.linalg.norm(toward), 0.0]
        along = np.array([1.0, 0.0, 0.0])  # the fingers close along y: the hand slides onto the block along x
        up_a = np.array([*grasp[:2], c.carry_height])
        up_b = np.array([*place[:2], c.carry_height])
        side = np.cross([0.0, 0.0, 1.0], toward)
        mid = 0.5 * (up_a + up_b) + side * c.arc
        # onto A level along +x, off it straight up; onto B straight down, off it level along +x, then up
        # the fingers close during a short level overrun past A, so that they hold the block square, not its top
        over = grasp + along * c.overrun
        up_a = np.array([*over[:2], c.carry_height])
        self.path = np.array([x, grasp - along * c.rise, grasp, over, up_a, mid, up_b, place, place + along * c.rise,
                              up_b + along * c.rise])
        lengths = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.path, axis=0), axis=1))]
        # the fingers take ~0.4 s to close: the person presses a little before the hand is at the block
        # and lets go a little above the place, so the block is free before the hand turns away
        self.keys = [(float(lengths[2]) - c.press_lead, "close"), (float(lengths[7]) - c.release_lead, "open")]

    def _speed(self) -> float:
        c = self.cfg
        near = min(abs(self.path_s - s) for s, _ in self.keys)
        return c.slow_speed + (c.move_speed - c.slow_speed) * min(1.0, near / c.slow_radius)

    def step(self, obs: dict) -> TeacherAction:
        t = float(obs["t"])
        x = np.asarray(obs["tcp_pos"], dtype=float)
        task = obs.get("task", {})
        dt = 0.0 if self.last_t is None else max(t - self.last_t, 0.0)
        self.last_t = t
        c = self.cfg
        if self.phase == "start":
            self._goto("demo_wait", t)
            return TeacherAction(event="record", note=Note.DEMONSTRATION_STARTED)
        if self.phase == "demo_wait":
            if t - self.phase_t >= 0.1:
                self._plan(x)
                self.path_s = 0.0
                self._goto("demo", t)
            return TeacherAction(hand=self.hand(x))
        if self.phase == "demo":
            self.path_s += self._speed() * dt
            target, end = polyline_point(self.path, self.path_s)
            event = "none"
            if self.keys and self.path_s >= self.keys[0][0]:  # the hand is at the block (or the place): press
                self.keys.pop(0)
                event = "gripper"
                if not self.keys:
                    self.keys = [(np.inf, "none")]
            if end:
                self._goto("demo_dwell", t)
            return TeacherAction(event=event, hand=self.hand(target))
        if self.phase == "demo_dwell":
            if t - self.phase_t >= c.dwell_s:
                self._goto("demo_done", t)
                return TeacherAction(event="train", note=Note.DEMONSTRATION_FINISHED,
                                     note_detail={"A": self.a.tolist(), "B": self.b.tolist()})
            return TeacherAction(hand=self.hand(self.path[-1]))
        if self.phase == "demo_done":
            if t - self.phase_t >= 0.1:
                return self.next_round(t)
            return TeacherAction()
        if self.phase == "round_reset":
            if t - self.phase_t >= 0.3:
                self._goto("executing", t)
                self.new_round()
                self._pressed, self._was_held, self._resting_since = False, False, None
                return TeacherAction(event="execute")
            return TeacherAction()
        if self.phase == "executing":
            return self._watch(t, x, obs, task)
        if self.phase == "round_end":
            if t - self.phase_t >= 0.1:
                return self.next_round(t)
            return TeacherAction()
        return TeacherAction()

    def _watch(self, t: float, x: np.ndarray, obs: dict, task: dict) -> TeacherAction:
        c = self.cfg
        block = np.asarray(task.get("block_pos", self.a), dtype=float)
        held = bool(task.get("held", False))
        self._was_held = self._was_held or held
        speed = float(np.linalg.norm(np.asarray(obs["twist"], dtype=float)[:3]))
        err = float(np.linalg.norm(block[:2] - self.b[:2]))
        placed = bool(task.get("placed", False))
        self.judge(placed)
        elapsed = t - self.phase_t
        if placed and speed < 0.01 and x[2] > block[2] + 0.05:
            return self._end_round(t, block, err, "placed")
        width = obs.get("gripper_width")
        let_go = width is None or float(width) > 0.07
        resting = abs(block[2] - self.a[2]) < 0.003 and not held and let_go
        away_from_a = float(np.linalg.norm(block[:2] - self.a[:2])) > 0.03
        self._resting_since = (self._resting_since if self._resting_since is not None else t) \
            if resting and away_from_a and not placed else None
        if self._resting_since is not None and t - self._resting_since >= 0.5 and err > self.tolerance:
            return self._end_round(t, block, err, "dropped")  # it lies on the table, let go, not at B
        if elapsed > c.round_timeout_s:
            return self._end_round(t, block, err, "timeout")
        # a person who saw the hand miss the block last time presses the button as the hand reaches it
        behind = float(self.a[0] - x[0])  # the hand slides onto the block along +x
        at_block = 0.0 <= behind <= c.grasp_radius and abs(x[1] - self.a[1]) < 0.01 and x[2] < c.grasp_height + 0.02
        width = obs.get("gripper_width")
        open_seen = width is None or float(width) > 0.07
        if self.correct_grasp and not self._pressed and not held and at_block and open_seen:
            self._pressed = True  # the hand comes onto the block open, as it missed it last time: close it now
            self.round_feedback = True
            return TeacherAction(event="gripper")
        early = c.grasp_radius + 0.015 < behind < 2.5 * c.grasp_radius and abs(x[1] - self.a[1]) < 0.01 \
            and x[2] < c.grasp_height + 0.02
        if early and not open_seen and not held and not self._pressed:
            self.round_feedback = True  # it closes before the block is between the fingers: open it again
            return TeacherAction(event="gripper")
        return TeacherAction()

    def _end_round(self, t: float, block: np.ndarray, err: float, ended: str) -> TeacherAction:
        success = ended == "placed"
        self.correct_grasp = not success and not self._was_held
        record = PickRound(self.round, self.round_feedback, success, ended, tuple(float(v) for v in block), err)
        return self.finish_round(t, record)
