"""What reaches a real arm's controller: the policy's command, shaped to the limits, or a compliant hold.

Pure: :func:`decide` takes the measured robot state, the latest command, the limits, the stiffness
sent last tick and the tick's :class:`services.plant.hold.Verdict` (the shared hold policy already
ruled on missing or stale state, the start-up latch, the policy's liveliness and command age), and
returns the :class:`Output` to send. It imports neither Zenoh nor ROS; the bridge calls it once per
tick. Hold reasons are the shared :class:`services.plant.hold.HoldReason` codes.

Rules, in order (the first that fires gives the hold reason):

1. the hold policy holds               -> its reason; without a pose (stiffness only) for ``no_state``
                                          and ``state_stale`` (the last pose cannot be trusted)
2. a non-finite or malformed command   -> hold at the measured pose, ``command_invalid``
3. the command asks for ``hold``       -> the compliant hold at the measured pose, forwarded (the
                                          policy's choice, not a safe hold: no hold reason)
4. ``kinesthetic``                     -> equilibrium at the measured pose, zero stiffness
5. attractor farther than ``max_attractor_offset`` from the measured position
                                       -> hold at the measured pose, ``attractor_jump``
6. ``impedance``                       -> the command, stiffness clipped to ``[0, max_stiffness]``

A hold is the measured pose with ``hold_stiffness`` [N/m] on each axis.
Stiffness *increases* are rate-limited to ``max_stiffness_rate`` [N/m/s] in
every case (so leaving a hold ramps up); decreases pass at once, because going
compliant is always the safe direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from ilosa.errors import ConfigError, SchemaError

from .. import schemas

from ..plant.hold import FORWARD, HoldReason, Verdict

#: reasons after which the measured pose is not sent (only the stiffness drops)
_NO_POSE = (HoldReason.NO_STATE, HoldReason.STATE_STALE)


@dataclass(frozen=True)
class SafetyLimits:
    """Limits applied to every command before the controller sees it.

    max_state_age: robot state older than this is stale [s].
    command_timeout: a command older than this is ignored [s].
    max_attractor_offset: largest distance of the attractor from the measured TCP position [m].
    max_stiffness: translational stiffness ceiling per axis [N/m].
    max_stiffness_rate: largest stiffness increase per second, per axis [N/m/s].
    hold_stiffness: translational stiffness of a compliant hold [N/m].
    max_nullspace_stiffness: null-space stiffness ceiling [N m/rad].
    max_nullspace_offset: largest distance of a null-space joint target from the measured joint angle [rad].
    """

    max_state_age: float = 0.05
    command_timeout: float = 0.25
    max_attractor_offset: float = 0.08
    max_stiffness: float = 2000.0
    max_stiffness_rate: float = 4000.0
    hold_stiffness: float = 50.0
    max_nullspace_stiffness: float = 20.0
    max_nullspace_offset: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise ConfigError(f"safety limit {f.name}={value!r} must be a finite number >= 0")
        if self.max_state_age <= 0 or self.command_timeout <= 0:
            raise ConfigError("max_state_age and command_timeout must be > 0 s")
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


def decode_command(payload: bytes, dropped: Any, log: Any) -> Command:
    """The ``impedance`` message in ``payload`` as a :class:`Command` of age 0, or, when it fails validation, an
    invalid hold command carrying the reason (counted and logged once per kind through ``dropped.drop``)."""
    try:
        msg = schemas.decode("impedance", payload)
    except SchemaError as exc:
        dropped.drop("impedance", str(exc), log)
        return Command("hold", np.zeros(3), None, np.zeros(3), None, 0.0, 0.0, valid=False, detail=str(exc)[:160])
    return Command(msg["mode"], msg["attractor"], msg["attractor_quat"], msg["stiffness"], msg["nullspace_q"],
                   msg["nullspace_stiffness"], 0.0)


@dataclass(frozen=True)
class Output:
    """What to send to the controller this tick.

    pose: (position (3,) [m], quaternion (4,) (w, x, y, z)) or None (send no pose).
    stiffness: translational stiffness (3,) [N/m]; also the ``last_stiffness`` of the next tick.
    rotational: False in kinesthetic mode (rotational stiffness zero too).
    hold_reason: "" when the policy's command is forwarded.
    """

    mode: str
    pose: tuple[np.ndarray, np.ndarray] | None
    stiffness: np.ndarray
    rotational: bool
    nullspace_q: np.ndarray | None
    nullspace_stiffness: float
    hold_reason: str

    @property
    def safe_hold(self) -> bool:
        return bool(self.hold_reason)


def _finite(*arrays: Any) -> bool:
    return all(a is None or bool(np.all(np.isfinite(np.asarray(a, dtype=np.float64)))) for a in arrays)


def rate_limit(target: np.ndarray, last: np.ndarray, max_rate: float, dt: float) -> np.ndarray:
    """Per axis: ``min(target, last + max_rate*dt)``; decreases are not limited. Units of stiffness."""
    return np.minimum(np.asarray(target, dtype=np.float64), np.asarray(last, dtype=np.float64) + max_rate * dt)


def _hold(measured: Measured | None, limits: SafetyLimits, last: np.ndarray, dt: float, reason: str,
          with_pose: bool = True) -> Output:
    stiffness = rate_limit(np.full(3, limits.hold_stiffness), last, limits.max_stiffness_rate, dt)
    pose = (measured.pos.copy(), measured.quat.copy()) if (with_pose and measured is not None) else None
    q = measured.q.copy() if (with_pose and measured is not None) else None
    return Output("hold", pose, stiffness, True, q, 0.0, reason)


def decide(measured: Measured | None, command: Command | None, limits: SafetyLimits,
           last_stiffness: np.ndarray, dt: float, verdict: Verdict = FORWARD) -> Output:
    """The output for one tick of ``dt`` [s]; see the module docstring for the rules."""
    last = np.asarray(last_stiffness, dtype=np.float64)
    if verdict.hold:
        return _hold(measured, limits, last, dt, verdict.text, with_pose=verdict.reason not in _NO_POSE)
    if measured is None:  # the hold policy rules on this first; kept so that no pose is ever made up
        return _hold(None, limits, last, dt, Verdict(HoldReason.NO_STATE, "no robot state").text, with_pose=False)
    if command is None:
        return _hold(measured, limits, last, dt, Verdict(HoldReason.NO_COMMAND, "no valid impedance command").text)
    if not command.valid:
        return _hold(measured, limits, last, dt, Verdict(HoldReason.COMMAND_INVALID, command.detail).text)
    if not _finite(command.attractor, command.attractor_quat, command.stiffness, command.nullspace_q,
                   command.nullspace_stiffness):
        return _hold(measured, limits, last, dt, "command_invalid: non-finite value in the command")
    if command.mode == "hold":
        return _hold(measured, limits, last, dt, "")
    if command.mode == "kinesthetic":
        return Output("kinesthetic", (measured.pos.copy(), measured.quat.copy()), np.zeros(3), False,
                      measured.q.copy(), 0.0, "")
    offset = float(np.linalg.norm(command.attractor - measured.pos))
    if offset > limits.max_attractor_offset:
        return _hold(measured, limits, last, dt, f"attractor_jump: attractor {offset:.3f} m from the measured "
                     f"pose > {limits.max_attractor_offset:.3f} m")
    quat = measured.quat if command.attractor_quat is None else np.asarray(command.attractor_quat, dtype=float)
    norm = float(np.linalg.norm(quat))
    if norm < 1e-6:
        return _hold(measured, limits, last, dt, "command_invalid: degenerate attractor quaternion")
    target = np.clip(command.stiffness, 0.0, limits.max_stiffness)
    stiffness = rate_limit(target, last, limits.max_stiffness_rate, dt)
    ns_q = None
    if command.nullspace_q is not None:
        ns_q = np.clip(command.nullspace_q, measured.q - limits.max_nullspace_offset,
                       measured.q + limits.max_nullspace_offset)
    ns_k = float(np.clip(command.nullspace_stiffness, 0.0, limits.max_nullspace_stiffness))
    return Output("impedance", (np.asarray(command.attractor, dtype=float).copy(), quat / norm), stiffness, True,
                  ns_q, ns_k, "")
