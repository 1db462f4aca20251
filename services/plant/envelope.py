"""The motion envelope of a real arm: equilibrium speed, TCP speed, workspace box, joint positions and speeds.

Pure (numpy only). One frozen, validated :class:`Envelope` per robot (:data:`ENVELOPES`, by
robot name), printed whole by ``--print-config``. Its rules, applied by every real-arm backend:

1. **equilibrium speed** -- the commanded equilibrium moves at most ``max_equilibrium_speed·dt`` [m]
   and ``max_equilibrium_angular_speed·dt`` [rad] per control tick of dt [s]
   (:class:`services.plant.equilibrium.Equilibrium`, which also ramps out of every hold);
2. **workspace** -- the attractor is clipped into the box ``[workspace_lower, workspace_upper]`` [m]
   (base frame, :meth:`Envelope.clip`); a measured TCP outside it holds ``workspace`` (at the last pose
   inside, moved ``workspace_release`` in from the faces, :attr:`Envelope.inset_box`, so the hold pulls it
   back in and friction cannot leave it just outside);
3. **TCP speed** -- a measured TCP speed ‖v‖ [m/s] over ``max_tcp_speed`` holds ``speed_limit``, and the hold
   ends only once ‖v‖ is at most ``speed_release_fraction``·``max_tcp_speed`` (:func:`guard`);
4. **joints** -- a joint angle closer than ``joint_margin`` [rad] to a limit, or a joint speed
   |q̇_i| over ``joint_speed_fraction``·``joint_speed_limits``\\ :sub:`i` [rad/s], holds ``joint_limit``.

Rules 2-4 are :meth:`Envelope.check` (the first that fires is the verdict). Every backend runs them
through :func:`guard` once per tick: it reports a violation to the shared hold policy
(:meth:`services.plant.hold.HoldPolicy.hold`: the hold lasts until a command received after it, and a
still-violated envelope holds again on that tick), and the hold latches the last pose measured inside the
envelope (:meth:`services.plant.equilibrium.Equilibrium.hold_at_inside`), so it pulls the arm back in.

Defaults and their sources (``panda``, ``fr3``):

- joint limits [rad]: Panda, Franka's "Robot and interface specifications" (libfranka docs,
  ``control_parameters``: q1,q3,q5,q7 ±2.8973, q2 ±1.7628, q4 [−3.0718, −0.0698], q6 [−0.0175,
  3.7525], :mod:`sim_bridge.kinematics`); FR3, the URDF franky-sim ships
  (``franky_sim/assets/fr3_clean.urdf``, franky-sim c24ae82, ``<limit lower upper>``);
- joint speed limits [rad/s]: Panda 2.175 ×4, 2.61 ×3 (the same specification); FR3 2.62 ×4, 5.26,
  4.18, 5.26 (``fr3_clean.urdf`` ``<limit velocity>``); a hold at 0.8 of them
  (``joint_speed_fraction``, the project's margin, so that the arm, braking in the hold, stays under
  the limit itself);
- ``joint_margin`` 0.05 rad: the project's (50 ms at 1 rad/s), inside the robot's own limits; a joint-limit hold
  ends within half of it (the *band*), and an arm released in the band is judged by half the margin until it is
  back inside the full one (:func:`guard`: hysteresis, so that a kinesthetic arm parked in the band is not held
  and released on alternate ticks); a workspace hold latches its position ``workspace_release`` 0.01 m inside the box
  and ends once the TCP is back in the box (the project's: franky-sim's joint friction leaves a held arm up to
  ~5 mm short of its hold pose, which must not keep it held for good, nor leave it just outside, where a
  kinesthetic arm with no stiffness to pull it in entered the hold again every other tick);
- ``max_equilibrium_speed`` 0.25 m/s: the "reduced speed" of collaborative operation in ISO 10218-1:2011
  §5.6 (250 mm/s); ``max_equilibrium_angular_speed`` 1.0 rad/s: the project's, 40 % of both robots'
  Cartesian rotational limit of 2.5 rad/s (the specification above);
- ``max_tcp_speed`` 0.5 m/s: the project's, twice the equilibrium speed (an arm tracking a ramping
  equilibrium never reaches it) and far under the robots' Cartesian limits (Panda 1.7 m/s, FR3 3.0 m/s);
  ``speed_release_fraction`` 0.8 (0.4 m/s): the project's hysteresis. An arm braking in the hold, or pushed at
  the limit, makes one hold; without the band it was released at 0.5 m/s, on the tick it came under the limit,
  and a push that went on was held and let go tick after tick;
- workspace box: x, y ∈ [−0.855, 0.855] m, z ∈ [0.05, 1.19] m above the mounting plane: the maximum
  reach of 855 mm of both datasheets (Franka Emika "Panda datasheet", Franka Research 3 "Product
  datasheet") around the base, the shoulder height 0.333 m plus that reach on top (DH d1), and 5 cm
  above the mounting plane (the project's: the hand stays off the table the arm stands on).

The policy's own bound on the attractor (Δ_lim 0.04 m per axis, the authors' release; the shaping's
``max_attractor_offset`` 0.08 m) is applied before these.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Mapping

import numpy as np

from ilosa.errors import ConfigError
from sim_bridge.kinematics import JOINT_LOWER, JOINT_UPPER

from .equilibrium import Equilibrium, Pose
from .hold import FORWARD, HoldPolicy, HoldReason, Verdict


def _vec(name: str, value: Any, n: int) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"envelope {name} must be {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"envelope {name} must be {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class Envelope:
    """The motion envelope of one robot (see the module docstring for each rule and default's source).

    robot: ``panda`` or ``fr3`` (a label). Speeds [m/s, rad/s], positions [m, rad], base frame.
    """

    robot: str
    joint_lower: tuple[float, ...]
    joint_upper: tuple[float, ...]
    joint_speed_limits: tuple[float, ...]
    joint_speed_fraction: float = 0.8
    joint_margin: float = 0.05
    max_equilibrium_speed: float = 0.25
    max_equilibrium_angular_speed: float = 1.0
    max_tcp_speed: float = 0.5
    speed_release_fraction: float = 0.8
    workspace_lower: tuple[float, ...] = (-0.855, -0.855, 0.05)
    workspace_upper: tuple[float, ...] = (0.855, 0.855, 1.19)
    workspace_release: float = 0.01

    def __post_init__(self) -> None:
        for name, n in (("joint_lower", 7), ("joint_upper", 7), ("joint_speed_limits", 7),
                        ("workspace_lower", 3), ("workspace_upper", 3)):
            object.__setattr__(self, name, _vec(name, getattr(self, name), n))
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "robot" or isinstance(v, tuple):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"envelope {f.name}={v!r} must be a finite number > 0")
        for name in ("joint_speed_fraction", "speed_release_fraction"):
            if getattr(self, name) > 1.0:
                raise ConfigError(f"envelope {name}={getattr(self, name)} must be in (0, 1]")
        if any(s <= 0 for s in self.joint_speed_limits):
            raise ConfigError(f"envelope joint_speed_limits={self.joint_speed_limits} must all be > 0")
        lo, hi = np.array(self.joint_lower), np.array(self.joint_upper)
        if np.any(hi - lo <= 2 * self.joint_margin):
            raise ConfigError(f"envelope joint limits {self.joint_lower} .. {self.joint_upper} leave no room "
                              f"inside joint_margin={self.joint_margin} rad")
        if np.any(np.array(self.workspace_upper) <= np.array(self.workspace_lower)):
            raise ConfigError(f"envelope workspace_lower={self.workspace_lower} must be below "
                              f"workspace_upper={self.workspace_upper} on every axis")

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """The workspace box (lower (3,), upper (3,)) [m]."""
        return np.array(self.workspace_lower), np.array(self.workspace_upper)

    @property
    def inset_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The workspace box shrunk by ``workspace_release`` on every side (never past its middle) [m]: where a
        workspace hold latches its position."""
        lo, hi = self.box
        d = np.minimum(self.workspace_release, (hi - lo) / 2)
        return lo + d, hi - d

    def clip(self, pos: Any) -> np.ndarray:
        """``pos`` (3,) [m] clipped into the workspace box."""
        return np.clip(np.asarray(pos, dtype=float), self.workspace_lower, self.workspace_upper)

    def check(self, pos: Any, twist: Any, q: Any, dq: Any, releasing: bool = False) -> Verdict:
        """The envelope's verdict on a measured state: TCP ``pos`` (3,) [m], ``twist`` (6,) [m/s, rad/s]
        (linear first), ``q``, ``dq`` (7,) [rad, rad/s] (None: not measured); FORWARD when inside.

        releasing: an envelope hold is in force, or one ended in the band (:func:`guard`); it ends inside a wider
        joint envelope (the joint margin halved), so that joint friction, which leaves the held arm a few
        millimetres short of its hold pose, cannot keep it in hold for good. The box is not widened: a workspace
        hold latches its position ``workspace_release`` inside the box (:attr:`inset_box`), so the same friction
        leaves the held arm inside, and the hold ends only there (a hold that ended outside, with no stiffness
        to pull the arm in, as in ``kinesthetic`` mode, would be entered again on the next tick, over and over)."""
        p = np.asarray(pos, dtype=float)
        grow = 0.0
        margin = self.joint_margin / 2 if releasing else self.joint_margin
        lo, hi = self.workspace_lower, self.workspace_upper
        for i, axis in enumerate("xyz"):
            if not lo[i] - grow <= p[i] <= hi[i] + grow:
                return Verdict(HoldReason.WORKSPACE, f"TCP {axis} = {p[i]:.3f} m outside [{lo[i]:.3f}, {hi[i]:.3f}] m")
        if twist is not None:
            v = float(np.linalg.norm(np.asarray(twist, dtype=float)[:3]))
            if not v <= self.max_tcp_speed:
                return Verdict(HoldReason.SPEED_LIMIT, f"TCP speed {v:.3f} m/s > {self.max_tcp_speed:.3f} m/s")
        if q is not None:
            qa = np.asarray(q, dtype=float)
            for i in range(7):
                if not self.joint_lower[i] + margin <= qa[i] <= self.joint_upper[i] - margin:
                    return Verdict(HoldReason.JOINT_LIMIT,
                                   f"joint {i + 1} at {qa[i]:.3f} rad, within {margin:.3f} rad of "
                                   f"[{self.joint_lower[i]:.3f}, {self.joint_upper[i]:.3f}]")
        if dq is not None:
            da = np.abs(np.asarray(dq, dtype=float))
            for i in range(7):
                limit = self.joint_speed_fraction * self.joint_speed_limits[i]
                if not da[i] <= limit:
                    return Verdict(HoldReason.JOINT_LIMIT, f"joint {i + 1} speed {da[i]:.3f} rad/s > {limit:.3f} "
                                   f"rad/s ({self.joint_speed_fraction:g} of {self.joint_speed_limits[i]:g})")
        return FORWARD

    def as_dict(self) -> dict[str, Any]:
        """Every field, JSON-able (``--print-config``)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def replace(self, overrides: Mapping[str, Any]) -> "Envelope":
        """A copy with ``overrides``; an unknown name raises ConfigError naming the valid ones."""
        names = [f.name for f in fields(self)]
        unknown = sorted(set(overrides) - set(names))
        if unknown:
            raise ConfigError(f"unknown envelope fields {unknown}; valid: {', '.join(names)}")
        return replace(self, **dict(overrides))


#: the default envelope of each robot (sources in the module docstring)
ENVELOPES: dict[str, Envelope] = {
    "panda": Envelope("panda", tuple(float(v) for v in JOINT_LOWER), tuple(float(v) for v in JOINT_UPPER),
                      (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)),
    "fr3": Envelope("fr3", (-2.9007, -1.8361, -2.9007, -3.077, -2.8763, 0.4398, -3.0508),
                    (2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508),
                    (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)),
}


def envelope_for(robot: str) -> Envelope:
    """The default envelope of ``robot``; ConfigError naming the valid ones otherwise."""
    if robot not in ENVELOPES:
        raise ConfigError(f"robot {robot!r} has no envelope; valid: {', '.join(ENVELOPES)}")
    return ENVELOPES[robot]


def guard(envelope: Envelope, eq: Equilibrium, gate: HoldPolicy, verdict: Verdict, index: int, pos: Any, quat: Any,
          q: Any, twist: Any, dq: Any) -> Verdict:
    """One tick of the envelope for a backend: the tick's ``verdict`` from the hold policy, or the envelope's hold.

    Inside the envelope the measured pose becomes :attr:`Equilibrium.inside`. Outside it, unless the arm already
    holds for another reason, the hold policy holds (transient, until a command after ``index``) and the
    equilibrium latches the last pose inside. pos (3,) [m], quat (4,) wxyz, q, dq (7,), twist (6,) linear first.

    Hysteresis (:attr:`Equilibrium.in_band`): an envelope hold ends inside the band (``check(releasing=True)``,
    the joint margin halved), and from then on the arm is judged by the band, not the full margin, until it is
    back inside the strict envelope. So an arm released in the band (a kinesthetic one has no stiffness to pull
    it further in) makes one transition, not one a tick, and it is held again only closer than margin/2 to a
    limit. A hold entered from the band latches, as every envelope hold, the last pose inside the strict
    envelope, at least margin/2 deeper than the line where it ends: a pose latched in the band, one tick back,
    would sit at that line, where any residual (joint friction on FCI; in the simulator the Cartesian hold's
    own joint-space error, measured: the arm never came back over it) keeps the arm held for good. The price:
    an arm guided far inside the band is pulled back that far by the hold.

    Speed (:attr:`Equilibrium.speed_band`): a ``speed_limit`` hold goes on, reported each tick, while the TCP
    speed is under ``max_tcp_speed`` but over ``speed_release_fraction`` of it, at the pose it latched, so that
    an arm braking through the limit is released once, well under it, not on the first tick it is under it.
    """
    out_of = envelope.check(pos, twist, q, dq)
    if not out_of.hold and eq.speed_band:  # under the speed limit, after a speed hold: it ends at the release speed
        v = None if twist is None else float(np.linalg.norm(np.asarray(twist, dtype=float)[:3]))
        release = envelope.speed_release_fraction * envelope.max_tcp_speed
        if v is not None and v > release:  # no measured twist: nothing to judge the band by, so it ends
            if verdict.hold:
                return verdict
            return gate.hold(HoldReason.SPEED_LIMIT, f"TCP speed {v:.3f} m/s, not yet at the release speed "
                                                     f"{release:.3f} m/s", index)
        eq.speed_band = False
    if not out_of.hold:  # inside the strict envelope: the band's judgement, if any, ends here
        eq.inside = Pose(np.array(pos, dtype=float), np.array(quat, dtype=float), np.array(q, dtype=float))
        eq.in_band = False
        return verdict
    if eq.latched_at_inside or eq.in_band:
        if not envelope.check(pos, twist, q, dq, releasing=True).hold:
            # inside the band: an envelope hold may end here, and from now on the arm is judged by the band until
            # it is back inside the strict envelope (else, released in the band, it would be held again on the
            # next tick, over and over); the pose inside stays the last strict one
            eq.in_band = True
            return verdict
    if verdict.hold:
        return verdict
    eq.hold_at_inside(pos, quat, q, envelope.inset_box if out_of.reason is HoldReason.WORKSPACE else None)
    eq.speed_band = eq.speed_band or out_of.reason is HoldReason.SPEED_LIMIT
    return gate.hold(out_of.reason, out_of.detail, index)
