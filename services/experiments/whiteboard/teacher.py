"""A scripted person teaching ILoSA to wipe a whiteboard (paper §IV, "Cleaning a Whiteboard").

The person demonstrates a closed wiping loop kinesthetically: the hand brings the eraser from
the start to the board and traces a rounded rectangle in the board plane (y–z) for ``demo_loops`` loops,
pressing lightly, and presses "train" while still moving. A demonstration cannot show the force
(the robot has no force sensor, so the attractor that presses must lie *behind* the board), so
the learned loop slides along the surface without wiping. While the robot runs, the person
watches the trail the eraser leaves: when a cell of the area they want clean (the cells along
their loop) is left dirty, they push the SpaceNavigator toward the board (−normal, +x) for a
short burst, then watch the effect. A round ends after one loop with nothing left dirty; the
clean round is ``clean_loops`` loops without any input, from a reset.

With ``obstacle`` set, after the clean round an obstacle is placed above part of the loop (a
height limit ``obstacle_z_max`` for y in ``obstacle_y``; the person sees it, the simulation has
no geometry for it). In further rounds the person pushes the eraser down and along its way
wherever it comes closer than ``obstacle_margin`` to that limit (from ``obstacle_lead`` before the
obstacle), levels it off where it dives into the loop under the obstacle, and keeps pressing where
it leaves dirt, until a round of ``clean_loops`` loops passes under the obstacle without input.
Known limitation: after the obstacle the adapted loop may take a short cut down to the bottom edge
instead of climbing back to the top; this person only corrects dirt the eraser passes over, so
the cells it no longer reaches stay dirty (the analysis reports that coverage).

The person sees the eraser (TCP + tip offset, or the contact point), whether it wipes (the ink
disappears when the normal force reaches the scene's wipe force: the task's ``normal_force``),
the wiped cells and the time; never the policy. They act on what they saw ``reaction_s`` ago.
The persona (demonstration speed, loop size, reaction time, push size) is drawn from ``seed``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ilosa.errors import ConfigError

from ..contract import Note, RoundRecord
from ..teacher import DelayedView, HandCommand, Teacher, TeacherAction, polyline_point, require_positive
from .loop import loop_cells, loop_points


@dataclass(frozen=True)
class WhiteboardTeacherConfig:
    """How the wiping person behaves (SI units; angles in degrees).

    loop_center: (y, z) of the wiping loop on the board [m]; loop_half: its half-sizes (y, z) [m];
      loop_corner: radius of its rounded corners [m]. A rounded rectangle, not an ellipse: an ellipse's
      look-ahead field is nearly linear in position, so the GP learns it with long lengthscales, the
      look-ahead chords point inward and the executed loop spirals into the centre.
    loop_direction: +1 or −1, the sense the loop is traversed (angle of (y, z) about the centre).
    loop_start_deg: where on the loop (angle about the centre) the demonstration joins the loop.
    demo_loops: loops traced in the demonstration (the last part overlaps the first, so the
      demonstration's end, where Δx falls to 0, lies where earlier passes already flow on).
    demo_speed, approach_speed: hand speed along the loop and while bringing the eraser in [m/s].
    press_depth: how far behind the surface the hand aims while demonstrating [m] (pressing lightly).
    reaction_s: perception and reaction delay [s]; patience_s: pause after a burst before the next.
    press_deflection, press_messages: a push toward the board is ``press_messages`` device messages at
      this deflection (0..1) of ``device_scale`` each (a gentle push held for a quarter second).
    dirty_ticks: a cell is seen left dirty only if the eraser spent at least this many observations in it
      (5 at 100 Hz: about 5 mm of travel); grazing a cell's corner leaves no streak a person would notice.
    clean_loops: loops of a clean round, counted from the first contact (6: the joining loop and the
      paper's 5 that are compared); confirm_loops: loops with nothing dirty that
      end a correction round.
    obstacle: run the adaptation phase; obstacle_y: (y_min, y_max) under the obstacle [m];
      obstacle_z_max: height limit there [m]; obstacle_margin: the person pushes down once the eraser
      comes this close to the limit [m], within obstacle_lead [m] of the obstacle's sides; the push points
      toward a spot obstacle_lead ahead along the eraser's motion and 2 margins below the limit (down and
      along: a push straight down only turns the loop into a short cut); down_deflection, down_messages,
      down_patience_s: that burst and the pause after it.
    jitter: persona spread (relative, uniform ±) of speed, loop size, reaction and push size; 0 = nominal.
    seed: persona seed (the runner sets it per run).
    """

    feedback_hz: float = 20.0
    device_scale: float = 0.04
    loop_center: tuple[float, float] = (0.0, 0.40)
    loop_half: tuple[float, float] = (0.12, 0.08)
    loop_corner: float = 0.03
    loop_direction: int = 1
    loop_start_deg: float = 135.0
    demo_loops: float = 2.25
    demo_speed: float = 0.10
    approach_speed: float = 0.08
    press_depth: float = 0.003
    hand_stiffness: float = 1000.0
    hand_damping: float = 60.0
    reaction_s: float = 0.25
    patience_s: float = 0.5
    press_deflection: float = 0.025
    press_messages: int = 5
    dirty_ticks: int = 5
    stuck_speed: float = 0.01
    stuck_s: float = 1.5
    nudge_deflection: float = 0.2
    clean_loops: int = 6
    confirm_loops: int = 1
    round_timeout_s: float = 80.0
    max_rounds: int = 6
    obstacle: bool = False
    obstacle_y: tuple[float, float] = (-0.06, 0.06)
    obstacle_z_max: float = 0.455
    obstacle_margin: float = 0.01
    obstacle_lead: float = 0.03
    down_deflection: float = 0.15
    down_messages: int = 1
    down_patience_s: float = 0.2
    jitter: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        require_positive(self, ("feedback_hz", "device_scale", "demo_loops", "demo_speed", "approach_speed", "hand_stiffness",
                     "patience_s", "stuck_speed", "stuck_s", "round_timeout_s", "obstacle_margin", "obstacle_lead",
                     "down_patience_s"))
        for name in ("press_deflection", "down_deflection", "nudge_deflection"):
            if not 0 < getattr(self, name) <= 1:
                raise ConfigError(f"WhiteboardTeacherConfig.{name}={getattr(self, name)} must be in (0, 1]")
        if self.loop_direction not in (1, -1):
            raise ConfigError(f"WhiteboardTeacherConfig.loop_direction must be +1 or -1, got {self.loop_direction}")
        if len(self.loop_half) != 2 or not 0 < self.loop_corner < min(self.loop_half):
            raise ConfigError(f"WhiteboardTeacherConfig.loop_half must be two half-sizes [m] larger than "
                              f"loop_corner, got {self.loop_half} and {self.loop_corner}")
        if min(self.press_messages, self.down_messages, self.clean_loops, self.confirm_loops, self.max_rounds) < 1:
            raise ConfigError("press_messages, down_messages, clean_loops, confirm_loops and max_rounds must be >= 1")
        if not 0 <= self.jitter < 0.5 or self.reaction_s < 0 or self.press_depth < 0:
            raise ConfigError("jitter must be in [0, 0.5); reaction_s and press_depth must be >= 0")
        if not self.obstacle_y[0] < self.obstacle_y[1]:
            raise ConfigError(f"obstacle_y must be (y_min, y_max) with y_min < y_max, got {self.obstacle_y}")


@dataclass(frozen=True)
class WhiteboardRound(RoundRecord):
    """A wiping round as the person saw it.

    stage: "original" or "obstacle"; loops: loops completed from the first contact; misses: wanted cells
    seen left dirty; violations: observations above the height limit under the obstacle;
    feedback_messages, pushes: the round's device messages and each one as [t, dx, dy, dz] ([s], [m]);
    max_z_under_obstacle: the highest eraser z seen under the obstacle [m] (None if it never passed under;
    obstacle stage only, absent from the note otherwise).
    """

    stage: str
    loops: int
    misses: int
    violations: int
    feedback_messages: int
    pushes: list
    max_z_under_obstacle: float | None = None

    def to_dict(self) -> dict:
        d = super().to_dict()
        if self.stage != "obstacle":
            del d["max_z_under_obstacle"]
        return d


class WhiteboardTeacher(Teacher):
    """The wiping person: demonstrate a loop, press where it leaves dirt, watch clean loops; adapt to an obstacle."""

    Config = WhiteboardTeacherConfig
    task = "whiteboard"

    def __init__(self, scene: dict, config: WhiteboardTeacherConfig = WhiteboardTeacherConfig()) -> None:
        try:
            board = np.asarray(scene["board_point"], dtype=float).reshape(3)
            self.normal = np.asarray(scene["board_normal"], dtype=float).reshape(3)
            w, h = (float(v) for v in scene["board_size"])
            self.cell = float(scene["cell_size"])
            self.shape = tuple(int(v) for v in scene["cells_shape"])
            self.wipe_force = float(scene["wipe_force"])
            self.tip_offset = np.asarray(scene["tip_offset"], dtype=float).reshape(3)
            self.contact_x = float(scene["tcp_x_at_contact"])
        except (KeyError, ValueError, TypeError) as exc:
            raise ConfigError(f"the whiteboard teacher needs the whiteboard scene's info: {exc}") from None
        super().__init__(config)
        rng = np.random.default_rng(config.seed)
        j = config.jitter
        u = rng.uniform(-j, j, size=5) if j > 0 else np.zeros(5)
        # the persona: how this person demonstrates and reacts in this trial
        self.demo_speed = config.demo_speed * (1 + u[0])
        self.half = (config.loop_half[0] * (1 + 0.5 * u[1]), config.loop_half[1] * (1 + 0.5 * u[1]))
        self.corner = config.loop_corner
        self.reaction_s = config.reaction_s * (1 + u[2])
        self.press_step = config.press_deflection * (1 + u[3]) * config.device_scale
        self.patience_s = config.patience_s * (1 + u[4])
        self.center = tuple(float(v) for v in config.loop_center)
        self.direction = config.loop_direction
        self.origin = (board[1] - w / 2, board[2] - h / 2)
        self.desired = {tuple(c) for c in loop_cells(self.center, self.half, self.corner, self.origin, self.cell, self.shape)}
        self.stage = "original"  # then "obstacle"
        self.stage_rounds = 0
        self.last_t: float | None = None
        self.view = DelayedView(self.reaction_s)
        self.path: np.ndarray | None = None
        self.path_s = 0.0
        self._reset_round_state()

    # -- helpers ---------------------------------------------------------------------------------
    def _reset_round_state(self) -> None:
        self.view.clear()
        self.new_round()
        self._cell: tuple[int, int] | None = None
        self._cell_wiped = False
        self._cell_yz = np.zeros(2)
        self._cell_ticks = 0
        self._phi_ref: float | None = None
        self._phi_prev: float | None = None
        self._phi_unwrapped = 0.0
        self._loops_done = 0
        self._loop_dirty = False
        self._clean_streak = 0
        self._burst_end = -np.inf
        self._down_end = -np.inf
        self._slow_since: float | None = None
        self._round_misses = 0
        self._round_violations = 0
        self._max_z_under = -np.inf

    def _cell_of(self, yz: np.ndarray) -> tuple[int, int] | None:
        i = int((yz[0] - self.origin[0]) // self.cell)
        k = int((yz[1] - self.origin[1]) // self.cell)
        return (i, k) if 0 <= i < self.shape[0] and 0 <= k < self.shape[1] else None

    def _angle(self, yz: np.ndarray) -> float:
        return float(np.arctan2((yz[1] - self.center[1]) / self.half[1], (yz[0] - self.center[0]) / self.half[0]))

    def _under_obstacle(self, y: float) -> bool:
        return self.stage == "obstacle" and self.cfg.obstacle_y[0] <= y <= self.cfg.obstacle_y[1]

    def _wanted(self, cell: tuple[int, int] | None, yz: np.ndarray) -> bool:
        """Does the person want this cell clean? Their loop's cells; under the obstacle, wherever it wipes."""
        if cell is None:
            return False
        if self._under_obstacle(float(yz[0])):
            return True
        if self.stage == "obstacle":  # cells above the limit are no longer part of the job
            y_c = self.origin[0] + (cell[0] + 0.5) * self.cell
            if self.cfg.obstacle_y[0] <= y_c <= self.cfg.obstacle_y[1]:
                return False
        return cell in self.desired

    # -- one observation -----------------------------------------------------------------------------
    def step(self, obs: dict) -> TeacherAction:
        t = float(obs["t"])
        x = np.asarray(obs["tcp_pos"], dtype=float)
        dt = 0.0 if self.last_t is None else max(t - self.last_t, 0.0)
        self.last_t = t
        c = self.cfg
        if self.phase == "start":
            self._goto("demo_wait", t)
            return TeacherAction(event="record", note=Note.DEMONSTRATION_STARTED)
        if self.phase == "demo_wait":
            if t - self.phase_t >= 0.1:
                self.path = self._demo_path(x)
                self.path_s = 0.0
                self._goto("demo", t)
            return TeacherAction(hand=self.hand(x))
        if self.phase == "demo":
            speed = c.approach_speed if self.path_s < self._approach_len else self.demo_speed
            self.path_s += speed * dt
            target, end = polyline_point(self.path, self.path_s)
            if end:  # "train" while the hand still moves along the loop
                self._goto("demo_done", t)
                return TeacherAction(event="train", note=Note.DEMONSTRATION_FINISHED, note_detail=self._plan())
            return TeacherAction(hand=self.hand(target))
        if self.phase in ("demo_done", "round_end"):
            if t - self.phase_t >= 0.1:
                return self._start_round(t)
            return TeacherAction()
        if self.phase == "round_reset":
            if t - self.phase_t >= 0.3:
                self._goto("executing", t)
                self._reset_round_state()
                return TeacherAction(event="execute")
            return TeacherAction()
        if self.phase == "executing":
            task = obs.get("task", {})
            cp = task.get("contact_point")
            tip = np.asarray(cp, dtype=float) if cp is not None else x + self.tip_offset
            force = float(task.get("normal_force", 0.0))  # averaged; in_contact alone flickers while sliding
            wiping = force >= self.wipe_force
            speed = float(np.linalg.norm(np.asarray(obs["twist"], dtype=float)[:3]))
            contact = bool(task.get("in_contact", False)) or force > 0.1 * self.wipe_force
            tw = np.asarray(obs["twist"], dtype=float)
            return self._watch(t, *self.view.see(t, tip[1:].copy(), wiping, contact, speed, tw[1:3].copy())[1:])
        return TeacherAction()

    def _demo_path(self, x0: np.ndarray) -> np.ndarray:
        c = self.cfg
        loop = loop_points(self.center, self.half, self.corner, c.loop_start_deg, self.direction, c.demo_loops)
        press_x = self.contact_x + c.press_depth
        first = np.r_[self.contact_x - 0.01, loop[0]]
        pts = np.vstack([x0, first, np.r_[press_x, loop[0]], np.c_[np.full(len(loop), press_x), loop]])
        self._approach_len = float(np.sum(np.linalg.norm(np.diff(pts[:3], axis=0), axis=1)))
        return pts

    def _plan(self) -> dict:
        """What the person intends, noted for the analysis: the loop and the area to keep clean."""
        c = self.cfg
        plan = {"loop_center": list(self.center), "loop_half": [float(r) for r in self.half], "loop_corner": self.corner,
                "loop_direction": self.direction, "desired_cells": sorted([list(k) for k in self.desired]),
                "demo_speed": float(self.demo_speed), "reaction_s": float(self.reaction_s),
                "clean_loops": c.clean_loops, "wipe_force": self.wipe_force, "seed": c.seed,
                "cell_origin": [float(v) for v in self.origin], "cell_size": self.cell}
        if c.obstacle:
            plan.update(obstacle_y=list(c.obstacle_y), obstacle_z_max=c.obstacle_z_max)
        return plan

    def _start_round(self, t: float) -> TeacherAction:
        c = self.cfg
        last = self.rounds[-1] if self.rounds else None
        stage_clean = last is not None and last.stage == self.stage and last.success and not last.feedback
        if stage_clean and self.stage == "original" and c.obstacle:
            self.stage, self.stage_rounds = "obstacle", 0
            self.round += 1
            self.stage_rounds += 1
            self._goto("round_reset", t)
            return TeacherAction(hand=HandCommand(action="reset"), note=Note.OBSTACLE_PLACED,
                                 note_detail={"round": self.round, "obstacle_y": list(c.obstacle_y),
                                              "obstacle_z_max": c.obstacle_z_max})
        if stage_clean or self.stage_rounds >= c.max_rounds:
            return self.finish_session(t, stage_clean, stage=self.stage)
        self.round += 1
        self.stage_rounds += 1
        self._goto("round_reset", t)
        return TeacherAction(hand=HandCommand(action="reset"), note=Note.ROUND_STARTED,
                             note_detail={"round": self.round, "stage": self.stage})

    def _watch(self, t: float, yz: np.ndarray, wiping: bool, contact: bool, speed: float,
               vel: np.ndarray) -> TeacherAction:
        c = self.cfg
        # loops: the unwrapped angle of the eraser about the loop centre, counted from the first contact
        phi = self._angle(yz)
        if self._phi_prev is not None:
            self._phi_unwrapped += self.direction * float(np.angle(np.exp(1j * (phi - self._phi_prev))))
        self._phi_prev = phi
        if self._phi_ref is None and (contact or t - self.phase_t > 5.0):
            self._phi_ref = self._phi_unwrapped
        # the trail: a wanted cell the eraser has left without wiping it is dirt the person sees
        cell = self._cell_of(yz)
        if cell != self._cell:
            if self._phi_ref is not None and self._cell is not None and not self._cell_wiped \
                    and self._cell_ticks >= c.dirty_ticks and self._wanted(self._cell, self._cell_yz):
                self._loop_dirty = True
                self._round_misses += 1
                if not self.burst and t - self._burst_end >= self.patience_s:
                    self.queue_burst([-self.normal * self.press_step] * c.press_messages)
            self._cell, self._cell_wiped, self._cell_yz, self._cell_ticks = cell, wiping, yz.copy(), 1
        else:
            self._cell_wiped = self._cell_wiped or wiping
            self._cell_ticks += 1
        # the obstacle: the eraser coming up to the height limit under it (or about to pass under it): push it
        # toward where it should go, a little ahead along its motion and below the limit
        if self._phi_ref is not None and self.stage == "obstacle" \
                and self.cfg.obstacle_y[0] - c.obstacle_lead <= yz[0] <= self.cfg.obstacle_y[1] + c.obstacle_lead:
            if self._under_obstacle(float(yz[0])):
                self._max_z_under = max(self._max_z_under, float(yz[1]))
                if yz[1] > c.obstacle_z_max:
                    self._round_violations += 1
            if yz[1] > c.obstacle_z_max - c.obstacle_margin and t - self._down_end >= c.down_patience_s \
                    and not self.burst:
                vn = float(np.linalg.norm(vel))
                ahead = vel / vn if vn > c.stuck_speed else self._tangent(phi)[1:]
                target = yz + ahead * c.obstacle_lead
                target[1] = min(target[1], c.obstacle_z_max - 2 * c.obstacle_margin)
                d = target - yz
                self._loop_dirty = True
                self.queue_burst([np.r_[0.0, d / np.linalg.norm(d)] * c.down_deflection * c.device_scale]
                                 * c.down_messages)
                self._down_end = t
            elif self._under_obstacle(float(yz[0])) and yz[1] < c.obstacle_z_max - 3 * c.obstacle_margin \
                    and vel[1] < -0.5 * float(np.linalg.norm(vel)) and t - self._down_end >= c.down_patience_s \
                    and not self.burst:
                # diving under the obstacle into the loop: level it off, along the way it was going
                along = np.array([0.0, np.sign(vel[0]) if vel[0] != 0 else -self.direction, 0.0])
                self._loop_dirty = True
                self.queue_burst([along * c.down_deflection * c.device_scale] * c.down_messages)
                self._down_end = t
        # stuck (friction or a dead spot of the field): nudge along the loop
        self._slow_since = (self._slow_since if self._slow_since is not None else t) if speed < c.stuck_speed \
            else None
        if self._slow_since is not None and t - self._slow_since >= c.stuck_s and not self.burst \
                and t - self.phase_t > 3.0:
            self.queue_burst([self._tangent(phi) * c.nudge_deflection * c.device_scale])
            self._slow_since = t
        # a loop completed
        if self._phi_ref is not None and self._phi_unwrapped - self._phi_ref >= 2 * np.pi * (self._loops_done + 1):
            self._loops_done += 1
            self._clean_streak = 0 if self._loop_dirty else self._clean_streak + 1
            self._loop_dirty = False
            fed = bool(self.round_messages)
            if not fed and self._loops_done >= c.clean_loops:
                return self._end_round(t, "loops")
            if fed and self._clean_streak >= c.confirm_loops:
                return self._end_round(t, "corrected")
        if t - self.phase_t > c.round_timeout_s:
            return self._end_round(t, "timeout")
        sent = self.send_queued(t)
        if sent is not None:
            if not self.burst:
                self._burst_end = t
            return sent
        return TeacherAction()

    def _tangent(self, phi: float) -> np.ndarray:
        """Unit direction (3,) of travel along the loop at angle phi, in the board plane."""
        v = np.array([0.0, -self.half[0] * np.sin(phi), self.half[1] * np.cos(phi)]) * self.direction
        return v / np.linalg.norm(v)

    def _end_round(self, t: float, why: str) -> TeacherAction:
        fed = bool(self.round_messages)
        success = self._loops_done >= (1 if fed else self.cfg.clean_loops) and self._round_violations == 0 \
            and why != "timeout"
        z = float(self._max_z_under) if np.isfinite(self._max_z_under) else None
        return self.finish_round(t, WhiteboardRound(
            round=self.round, feedback=fed, success=bool(success), ended=why, stage=self.stage,
            loops=self._loops_done, misses=self._round_misses, violations=self._round_violations,
            feedback_messages=len(self.round_messages), pushes=[[m[0], *m[1]] for m in self.round_messages],
            max_z_under_obstacle=z if self.stage == "obstacle" else None))

