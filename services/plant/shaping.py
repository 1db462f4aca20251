"""What reaches a real arm's controller: the policy's command, shaped to the limits, or a compliant hold.

Shared by every real-arm backend (the ROS 2 bridge, the Franka backend): pure, numpy only.
:func:`decide` takes the measured robot state, the latest command, the limits, the stiffness the
controller holds now (:class:`Stiffness`, what the previous tick sent) and the tick's
:class:`services.plant.hold.Verdict` (the shared hold policy already ruled on missing or stale
state, the start-up latch, robot errors, the policy's liveliness and command age), and returns the
:class:`Output` to send. Hold reasons are the shared :class:`services.plant.hold.HoldReason` codes.

Rules, in order (the first that fires gives the hold reason):

1. the hold policy holds               -> its reason: the compliant hold (for ``state_stale``, at the
                                          last measured pose); with no measured state at all,
                                          **nothing** is sent (``Output.pose`` None): a stiffness is
                                          never sent without a pose
2. a non-finite or malformed command   -> hold, ``command_invalid``
3. the command asks for ``hold``       -> the compliant hold, forwarded (the policy's choice, not a
                                          safe hold: no hold reason)
4. ``kinesthetic``                     -> equilibrium at the measured pose, zero stiffness (all of it)
5. attractor farther than ``max_attractor_offset`` [m] from the measured position, or its
   orientation farther than ``max_orientation_offset`` [rad] from the measured orientation
                                       -> hold, ``attractor_jump``
6. ``impedance``                       -> the command, the attractor clipped into the envelope's
                                          workspace box, the equilibrium moved towards it at most
                                          v_max·dt (:class:`~services.plant.equilibrium.Equilibrium`),
                                          stiffness clipped to ``[0, max_stiffness]``

Every hold, whatever its reason (the policy's own ``hold`` included), is at the pose measured on the
tick the hold began, latched until the hold ends (:mod:`services.plant.equilibrium`): a push is
resisted by the hold's stiffness, and the first equilibrium after the hold is the hold pose.

The orientation offset is the angle of the rotation taking the measured orientation q_m to the
commanded one q_c: θ = ‖log(q_c ⊗ q_m⁻¹)‖·2 ∈ [0, π] (the short way round; ``attractor_quat``
None keeps q_m, θ = 0).

A hold is its latched pose with ``hold_stiffness`` [N/m] on each axis, the profile's rotational
stiffness and zero null-space stiffness. Every stiffness *increase* is rate-limited, in every case
(so leaving a hold or kinesthetic ramps up): translational per axis to ``max_stiffness_rate``
[N/m/s], rotational per axis to ``max_rotational_stiffness_rate`` [N m/rad/s], null-space to
``max_nullspace_stiffness_rate`` [N m/rad/s]. Decreases pass at once: going compliant is always the
safe direction. An impedance command's own ``rotational_stiffness`` (a learned one, ``ilosa.rotation``) is
clipped per axis to [0, ``max_rotational_stiffness``] and replaces the profile's; without one, the profile's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from ilosa.errors import ConfigError, SchemaError
from ilosa.orientation import quat_angle

from .. import schemas
from .envelope import Envelope
from .equilibrium import Equilibrium
from .hold import FORWARD, HoldReason, Verdict


@dataclass(frozen=True)
class SafetyLimits:
    """Limits applied to every command before the controller sees it.

    max_state_age: robot state older than this is stale [s] (a topic published slower than
      1/``stale_periods`` of this is judged against ``stale_periods`` of its own periods instead).
    command_timeout: a command older than this is ignored [s].
    max_attractor_offset: largest distance of the attractor from the measured TCP position [m].
    max_orientation_offset: largest angle of the attractor orientation from the measured one [rad].
    max_stiffness: translational stiffness ceiling per axis [N/m].
    max_stiffness_rate: largest translational stiffness increase per second, per axis [N/m/s].
    max_rotational_stiffness_rate: largest rotational stiffness increase per second, per axis [N m/rad/s].
    max_rotational_stiffness: ceiling of a commanded rotational stiffness, per axis [N m/rad] (a command without
      one gets the backend's constant).
    hold_stiffness: translational stiffness of a compliant hold [N/m].
    max_nullspace_stiffness: null-space stiffness ceiling [N m/rad].
    max_nullspace_stiffness_rate: largest null-space stiffness increase per second [N m/rad/s].
    max_nullspace_offset: largest distance of a null-space joint target from the measured joint angle [rad].
    stale_periods: a state topic with a known rate is stale after this many of its periods [-].
    max_clock_step: a header stamp this far [s] ahead of the estimated robot clock is refused.
    max_stale_age: a topic's age limit follows its measured rate (``stale_periods`` measured periods) up to
      this [s] (0: it does not follow it; see :mod:`services.plant.freshness`).
    """

    max_state_age: float = 0.05
    command_timeout: float = 0.25
    max_attractor_offset: float = 0.08
    max_orientation_offset: float = 0.3
    max_stiffness: float = 2000.0
    max_stiffness_rate: float = 4000.0
    max_rotational_stiffness_rate: float = 100.0
    max_rotational_stiffness: float = 60.0
    hold_stiffness: float = 50.0
    max_nullspace_stiffness: float = 20.0
    max_nullspace_stiffness_rate: float = 40.0
    max_nullspace_offset: float = 0.5
    stale_periods: float = 3.0
    max_clock_step: float = 0.05
    max_stale_age: float = 0.2

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise ConfigError(f"safety limit {f.name}={value!r} must be a finite number >= 0")
        if self.max_state_age <= 0 or self.command_timeout <= 0 or self.max_clock_step <= 0:
            raise ConfigError("max_state_age, command_timeout and max_clock_step must be > 0 s")
        if self.stale_periods < 1:
            raise ConfigError(f"stale_periods={self.stale_periods} must be >= 1 (one period of the topic)")
        if self.hold_stiffness > self.max_stiffness:
            raise ConfigError(f"hold_stiffness={self.hold_stiffness} exceeds max_stiffness={self.max_stiffness}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> "SafetyLimits":
        """Limits from a map of overrides; unknown names raise ConfigError listing the valid ones."""
        names = [f.name for f in fields(cls)]
        unknown = set(values) - set(names)
        if unknown:
            raise ConfigError(f"unknown safety limits {sorted(unknown)}; valid: {', '.join(names)}")
        return cls(**{k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                      for k, v in values.items()})

    def replace(self, **overrides: float | None) -> "SafetyLimits":
        """A copy with the given non-None overrides."""
        current = {f.name: getattr(self, f.name) for f in fields(self)}
        current.update({k: v for k, v in overrides.items() if v is not None})
        return SafetyLimits.from_mapping(current)


@dataclass(frozen=True)
class Measured:
    """The robot's measured state: TCP position (3,) [m], orientation (4,) (w, x, y, z), q (7,) [rad], age [s]."""

    pos: np.ndarray
    quat: np.ndarray
    q: np.ndarray
    age: float


@dataclass(frozen=True)
class Command:
    """The latest decoded ``impedance`` command (see ``services.schemas``) and its age [s].

    ``valid`` False marks a command that failed validation (it forces a hold until a valid one arrives).
    ``message``: the decoded wire message itself (its gripper and lockstep fields too; None when invalid), what a
    simulator is given.
    """

    mode: str
    attractor: np.ndarray
    attractor_quat: np.ndarray | None
    stiffness: np.ndarray
    nullspace_q: np.ndarray | None
    nullspace_stiffness: float
    age: float
    valid: bool = True
    detail: str = ""
    rotational_stiffness: np.ndarray | None = None
    message: Mapping[str, Any] | None = None


def decode_command(payload: bytes, dropped: Any, log: Any) -> Command:
    """The ``impedance`` message in ``payload`` as a :class:`Command` of age 0, or, when it fails validation, an
    invalid hold command carrying the reason (counted and logged once per kind through ``dropped.drop``)."""
    try:
        msg = schemas.decode("impedance", payload)
    except SchemaError as exc:
        dropped.drop("impedance", str(exc), log)
        return Command("hold", np.zeros(3), None, np.zeros(3), None, 0.0, 0.0, valid=False, detail=str(exc)[:160])
    return Command(msg["mode"], msg["attractor"], msg["attractor_quat"], msg["stiffness"], msg["nullspace_q"],
                   msg["nullspace_stiffness"], 0.0, rotational_stiffness=msg.get("rotational_stiffness"), message=msg)


@dataclass(frozen=True)
class Stiffness:
    """The stiffness a controller holds: translational (3,) [N/m], rotational (3,) [N m/rad], null-space [N m/rad]."""

    translational: np.ndarray
    rotational: np.ndarray
    nullspace: float

    @classmethod
    def zero(cls) -> "Stiffness":
        """What a controller is assumed to hold before the first command: nothing (so the first hold ramps up)."""
        return cls(np.zeros(3), np.zeros(3), 0.0)


@dataclass(frozen=True)
class Output:
    """What to send to the controller this tick.

    pose: (position (3,) [m], quaternion (4,) (w, x, y, z)), or None: send **nothing** this tick
      (the stiffness fields then repeat what the controller already holds).
    stiffness: translational (3,) [N/m]; rotational_stiffness (3,) [N m/rad]; nullspace_stiffness [N m/rad].
    hold_reason: "" when the policy's command is forwarded.
    """

    mode: str
    pose: tuple[np.ndarray, np.ndarray] | None
    stiffness: np.ndarray
    rotational_stiffness: np.ndarray
    nullspace_q: np.ndarray | None
    nullspace_stiffness: float
    hold_reason: str

    @property
    def safe_hold(self) -> bool:
        return bool(self.hold_reason)

    @property
    def applied(self) -> Stiffness:
        """The stiffness the controller holds after this tick (the ``last`` of the next :func:`decide`)."""
        return Stiffness(self.stiffness, self.rotational_stiffness, self.nullspace_stiffness)


def _finite(*arrays: Any) -> bool:
    return all(a is None or bool(np.all(np.isfinite(np.asarray(a, dtype=np.float64)))) for a in arrays)


def rate_limit(target: Any, last: Any, max_rate: float, dt: float) -> np.ndarray:
    """Per axis: ``min(target, last + max_rate*dt)``; decreases are not limited. Units of stiffness."""
    return np.minimum(np.asarray(target, dtype=np.float64), np.asarray(last, dtype=np.float64) + max_rate * dt)


def orientation_offset(quat: np.ndarray, measured_quat: np.ndarray) -> float:
    """Angle [rad] in [0, π] of the rotation taking ``measured_quat`` to ``quat`` (both (4,) wxyz, unit).

    With e = q ⊗ q_m⁻¹ (Hamilton product), θ = 2·atan2(‖e_xyz‖, |e_w|): the short way round, either sign of q.
    """
    return quat_angle(quat, measured_quat)


class _Shaper:
    """One tick's rate-limited outputs from the last applied stiffness (keeps :func:`decide` readable)."""

    def __init__(self, measured: Measured | None, limits: SafetyLimits, last: Stiffness, dt: float,
                 rotational: float, eq: Equilibrium) -> None:
        self.measured, self.limits, self.last, self.dt = measured, limits, last, dt
        self.rotational, self.eq = rotational, eq

    def output(self, mode: str, pose: tuple[np.ndarray, np.ndarray], k: Any, k_rot: float, ns_q: np.ndarray | None,
               ns_k: float, reason: str) -> Output:
        lim, last, dt = self.limits, self.last, self.dt
        return Output(mode, pose, rate_limit(k, last.translational, lim.max_stiffness_rate, dt),
                      rate_limit(np.full(3, k_rot), last.rotational, lim.max_rotational_stiffness_rate, dt),
                      ns_q, float(rate_limit(ns_k, last.nullspace, lim.max_nullspace_stiffness_rate, dt)), reason)

    def hold(self, reason: str) -> Output:
        m = self.measured
        if m is None:  # nothing measured: send nothing (never a stiffness without a pose)
            last = self.last
            return Output("hold", None, np.asarray(last.translational, dtype=float).copy(),
                          np.asarray(last.rotational, dtype=float).copy(), None, float(last.nullspace), reason)
        held = self.eq.hold(m.pos, m.quat, m.q)  # the pose measured when the hold began (latched)
        return self.output("hold", (held.pos.copy(), held.quat.copy()), np.full(3, self.limits.hold_stiffness),
                           self.rotational, None if held.q is None else held.q.copy(), 0.0, reason)


def decide(measured: Measured | None, command: Command | None, limits: SafetyLimits, last: Stiffness, dt: float,
           verdict: Verdict = FORWARD, rotational: float = 30.0, eq: Equilibrium | None = None,
           envelope: Envelope | None = None) -> Output:
    """The output for one tick of ``dt`` [s]; see the module docstring for the rules.

    last: what the controller holds now (the previous tick's ``Output.applied``; :meth:`Stiffness.zero` at
    start). rotational: the rotational stiffness of impedance and hold [N m/rad] (the profile's).
    eq: the backend's :class:`~services.plant.equilibrium.Equilibrium` (kept from tick to tick: it latches
    every hold's pose and ramps the equilibrium at the envelope's speed); None: a fresh one without a ramp
    (one tick on its own). envelope: its workspace box clips the attractor (None: no box).
    """
    if eq is None:
        eq = Equilibrium(math.inf, math.inf)
    s = _Shaper(measured, limits, last, dt, rotational, eq)
    if verdict.hold:
        return s.hold(verdict.text)
    if measured is None:  # the hold policy rules on this first; kept so that no pose is ever made up
        return s.hold(Verdict(HoldReason.NO_STATE, "no robot state").text)
    if command is None:
        return s.hold(Verdict(HoldReason.NO_COMMAND, "no valid impedance command").text)
    if not command.valid:
        return s.hold(Verdict(HoldReason.COMMAND_INVALID, command.detail).text)
    if not _finite(command.attractor, command.attractor_quat, command.stiffness, command.nullspace_q,
                   command.nullspace_stiffness, command.rotational_stiffness):
        return s.hold("command_invalid: non-finite value in the command")
    if command.mode == "hold":
        return s.hold("")
    if command.mode == "kinesthetic":
        now = eq.follow(measured.pos, measured.quat)
        return s.output("kinesthetic", (now.pos.copy(), now.quat.copy()), np.zeros(3), 0.0, measured.q.copy(), 0.0,
                        "")
    offset = float(np.linalg.norm(command.attractor - measured.pos))
    if offset > limits.max_attractor_offset:
        return s.hold(f"attractor_jump: attractor {offset:.3f} m from the measured pose "
                      f"> {limits.max_attractor_offset:.3f} m")
    quat = measured.quat if command.attractor_quat is None else np.asarray(command.attractor_quat, dtype=float)
    norm = float(np.linalg.norm(quat))
    if norm < 1e-6:
        return s.hold("command_invalid: degenerate attractor quaternion")
    quat = quat / norm
    angle = orientation_offset(quat, measured.quat)
    if angle > limits.max_orientation_offset:
        return s.hold(f"attractor_jump: attractor orientation {angle:.3f} rad from the measured one "
                      f"> {limits.max_orientation_offset:.3f} rad")
    ns_q = None
    if command.nullspace_q is not None:
        ns_q = np.clip(command.nullspace_q, measured.q - limits.max_nullspace_offset,
                       measured.q + limits.max_nullspace_offset)
    ns_k = float(np.clip(command.nullspace_stiffness, 0.0, limits.max_nullspace_stiffness))
    attractor = np.asarray(command.attractor, dtype=float)
    if envelope is not None:
        attractor = envelope.clip(attractor)
    target = eq.track(attractor, quat, measured.pos, measured.quat, dt)
    k_rot = rotational if command.rotational_stiffness is None else \
        np.clip(np.asarray(command.rotational_stiffness, dtype=float), 0.0, limits.max_rotational_stiffness)
    return s.output("impedance", (target.pos.copy(), target.quat.copy()),
                    np.clip(command.stiffness, 0.0, limits.max_stiffness), k_rot, ns_q, ns_k, "")
