"""The equilibrium a real arm's controller receives: a hold latches its pose; leaving it never steps the force.

Pure (numpy only, no clock). One rule for every real-arm backend (the ROS 2 bridge through
:func:`services.plant.shaping.decide`, the Franka backend's Zenoh side and its 1 kHz torque loop):

- **A hold latches.** The equilibrium of a hold (any reason: a safe hold, ``--hold-only``, or the
  policy's own ``hold`` mode) is the pose measured on the first tick of the hold -- position (3,) [m],
  orientation (4,) wxyz and joint angles (7,) [rad] -- and stays that pose, whatever the arm does,
  until the hold ends (:meth:`HoldLatch.pose`). A push is resisted by the hold's stiffness K: the
  force is K (p_hold − p), and the arm comes back when the push stops. (Before this rule, the ROS 2
  holds and FCI's policy ``hold`` sent the pose measured *that* tick, so the spring re-centred every
  tick and a 10 N push moved an FR3 246 mm for good.) A pose measured outside the workspace box is
  latched at its projection into the box (:meth:`services.plant.envelope.Envelope.clip`). A hold for
  leaving the motion envelope (``workspace``, ``speed_limit``, ``joint_limit``) latches instead the last
  pose measured inside the envelope, one tick earlier (:meth:`Equilibrium.hold_at`,
  :attr:`Equilibrium.inside`), so that the hold pulls the arm back in and clears itself; the arm never
  creeps past a limit hold by hold.
- **Leaving a hold ramps the equilibrium.** Outside a hold the equilibrium moves from the one sent
  last towards the commanded attractor by at most v_max·dt in position and ω_max·dt in orientation
  per tick of dt [s] (:meth:`Equilibrium.track`: p ← p + min(1, v_max·dt/‖a − p‖)(a − p); q ←
  slerp(q, q_a, min(1, ω_max·dt/θ)) with θ the angle between them). So on the first tick after a
  hold the equilibrium is still the hold pose, and the spring force K (p_eq − p) changes only as
  fast as the arm or the ramp moves. Stiffness *increases* are rate-limited by the shaping
  (:func:`services.plant.shaping.rate_limit`); decreases pass at once (going compliant is the safe
  direction). In ``kinesthetic`` mode the equilibrium is the measured pose (there is no stiffness to
  pull), so the ramp starts from where the person left the arm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ilosa.errors import ConfigError

Box = tuple[np.ndarray, np.ndarray]  # (lower (3,), upper (3,)) [m]


@dataclass(frozen=True)
class Pose:
    """An equilibrium: position (3,) [m], orientation (4,) wxyz (unit), joint angles (7,) [rad] or None."""

    pos: np.ndarray
    quat: np.ndarray
    q: np.ndarray | None = None


def _copy(pos, quat, q) -> Pose:
    return Pose(np.array(pos, dtype=float), np.array(quat, dtype=float), None if q is None else np.array(q, float))


class HoldLatch:
    """The pose of the hold in force: latched on the first :meth:`pose` after a :meth:`release`."""

    def __init__(self, box: Box | None = None) -> None:
        self.box = box
        self.held: Pose | None = None

    def pose(self, pos, quat, q=None) -> Pose:
        """The hold's pose, latching ``pos`` (clipped into the box), ``quat``, ``q`` when no hold is in force."""
        if self.held is None:
            p = np.array(pos, dtype=float)
            if self.box is not None:
                p = np.clip(p, self.box[0], self.box[1])
            self.held = _copy(p, quat, q)
        return self.held

    def adopt(self, pose: Pose) -> Pose:
        """The controller latched ``pose`` itself (the Franka torque loop): hold that one."""
        self.held = _copy(pose.pos, pose.quat, pose.q)
        return self.held

    def release(self) -> None:
        """The hold ended: the next hold latches anew."""
        self.held = None

    @property
    def holding(self) -> bool:
        return self.held is not None


def slerp_towards(q0: np.ndarray, q1: np.ndarray, max_angle: float) -> np.ndarray:
    """``q0`` turned towards ``q1`` (both (4,) wxyz, unit) by at most ``max_angle`` [rad], the short way round."""
    q0 = np.asarray(q0, dtype=float)
    target = np.asarray(q1, dtype=float)
    q1, dot = target, float(np.dot(q0, target))
    if dot < 0.0:  # the same rotation, the short way round
        q1, dot = -target, -dot
    theta = 2.0 * math.acos(min(1.0, dot))  # angle of the rotation between them
    if theta <= max_angle or theta < 1e-12:
        return target.copy()  # reached: the commanded quaternion as it was sent (either sign)
    s = max_angle / theta  # slerp fraction
    half = theta / 2.0
    out = (math.sin((1.0 - s) * half) * q0 + math.sin(s * half) * q1) / math.sin(half)
    return out / np.linalg.norm(out)


class Equilibrium:
    """The equilibrium sent to one arm, tick by tick (see the module docstring); one per backend instance.

    max_speed [m/s] and max_angular_speed [rad/s]: v_max and ω_max of the ramp (``math.inf``: none);
    box: the workspace box a hold's latched position is clipped into (None: no box).
    """

    def __init__(self, max_speed: float, max_angular_speed: float, box: Box | None = None) -> None:
        for name, v in (("max_speed", max_speed), ("max_angular_speed", max_angular_speed)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(f"{name}={v!r} must be a number > 0 (math.inf: no ramp)")
        self.max_speed, self.max_angular_speed = float(max_speed), float(max_angular_speed)
        self.latch = HoldLatch(box)
        self.last: Pose | None = None  # the equilibrium sent last (None: nothing yet)
        self.inside: Pose | None = None  # the last pose measured inside the motion envelope (the backend sets it)
        self.latched_at_inside = False  # the hold in force latched ``inside`` (not the pose of its first tick)
        self.in_band = False  # released in the joint-limit hold's band: judged by it until strictly inside again
        self.speed_band = False  # a speed_limit hold began: it ends at the envelope's release speed (guard)

    def hold_at_inside(self, pos, quat, q=None, inset: Box | None = None) -> Pose:
        """A hold for leaving the envelope: latch the last pose measured inside it (``pos``... when none is known),
        its position clipped into ``inset`` (lower (3,), upper (3,)) [m] when given (a box inside the workspace,
        so that a held arm friction leaves short of its pose still ends up inside); a hold already in force keeps
        its pose."""
        if not self.latch.holding:
            pose = self.inside if self.inside is not None else _copy(pos, quat, q)
            if inset is not None:
                pose = Pose(np.clip(pose.pos, inset[0], inset[1]), pose.quat, pose.q)
            self.latch.adopt(pose)
            self.latched_at_inside = True
        self.last = self.latch.held
        return self.last

    def hold(self, pos, quat, q=None) -> Pose:
        """The equilibrium of a hold this tick: the pose latched when the hold began."""
        self.last = self.latch.pose(pos, quat, q)
        return self.last

    def adopt(self, pose: Pose) -> Pose:
        """The controller holds ``pose`` (latched by it): the hold, and the start of the next ramp."""
        self.last = self.latch.adopt(pose)
        return self.last

    def _release(self) -> None:
        self.latch.release()
        self.latched_at_inside = False

    def follow(self, pos, quat) -> Pose:
        """Kinesthetic: the equilibrium is the measured pose (no stiffness), and no hold is in force."""
        self._release()
        self.last = _copy(pos, quat, None)
        return self.last

    def track(self, pos, quat, measured_pos, measured_quat, dt: float) -> Pose:
        """The equilibrium this tick of ``dt`` [s] towards the attractor ``pos`` (3,), ``quat`` (4,).

        It starts from the equilibrium sent last (the measured pose when nothing was sent yet) and moves
        at most ``max_speed·dt`` [m] and ``max_angular_speed·dt`` [rad]. Ends any hold.
        """
        self._release()
        start = self.last if self.last is not None else _copy(measured_pos, measured_quat, None)
        target = np.asarray(pos, dtype=float)
        d = target - start.pos
        n = float(np.linalg.norm(d))
        step = self.max_speed * dt
        p = target.copy() if n <= step else start.pos + d * (step / n)
        qt = slerp_towards(start.quat, np.asarray(quat, dtype=float), self.max_angular_speed * dt)
        self.last = Pose(p, qt, None)
        return self.last
