"""Configuration of the simulated plant: one frozen dataclass, validated on construction.

Defaults follow the paper and the authors' controller (rotational stiffness
30 N m/rad, translational stiffness clamped to [0, 4000] N/m, 1 kHz control) and
the scene parameters of issue 3 (unplug release 25 N, 1 kg box with mu 0.5,
1 mm insertion clearance). Positions are in the robot base frame [m], z up, the
table top at z = 0.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from ilosa.errors import ConfigError

from .kinematics import TORQUE_LIMITS
from .panda_mjcf import ARM_JOINTS, EE_SITE

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SimConfig:
    """Everything the plant needs; never mutated after construction.

    Controller
    ----------
    timestep: physics and control period [s] (the controller runs every step).
    rotational_stiffness: Cartesian rotational stiffness [N m/rad], all three axes (a command without its own).
    max_rotational_stiffness: clamp of a commanded rotational stiffness [N m/rad], per axis.
    max_stiffness: translational stiffness clamp [N/m]; commands are clamped to [0, max].
    max_attractor_distance: largest attractor distance from the current TCP [m];
        farther attractors are pulled back onto this sphere.
    damping_ratio: modal damping ratio w.r.t. the task-space inertia (1 = critical).
    nullspace_stiffness: posture stiffness [N m/rad] toward the scene's start
        configuration, used when a command gives no null-space target.
    max_nullspace_stiffness: clamp for commanded null-space stiffness [N m/rad].
    nullspace_damping_min: floor of the null-space joint damping [N m s/rad].
    hold_stiffness: translational stiffness of the safe hold [N/m] (compliant).
    kinesthetic_damping: translational damping in kinesthetic mode [N s/m], standing
        in for the joint friction that stops a real arm once the hand lets go.
    joint_armature: reflected rotor inertia per arm joint [kg m^2] (DH model only).
    torque_limits: per-joint torque limits [N m], enforced on every command.
    hand_stiffness, hand_damping: default spring [N/m] and damper [N s/m] of the
        virtual hand used for kinesthetic guidance.
    max_hand_force: the virtual hand's force is scaled back onto this norm [N] (a spring
        stretched far, e.g. to a target inside an obstacle, pushes no harder).
    hand_damping_ratio_min: a hand with stiffness k must have damping
        c >= 2 * ratio * sqrt(k * 1 kg) (the ratio of critical damping of a 1 kg mass,
        the order of the Panda's apparent mass at the TCP); a less damped hand is refused.

    Scenes
    ------
    scene_jitter: half-width [m] of a uniform xy offset of the scene's object
        (socket, box), drawn from the reset seed; 0 = identical every reset.
    unplug_socket: centre of the socket face (unplug) [m]; the socket axis is +z.
    unplug_release_force: pull along the socket axis that frees the plug [N].
    unplug_goal_offset: goal minus start TCP position (unplug) [m].
    box_pos: start centre of the box footprint (x, y) [m]; box_goal: goal (x, y) [m].
    box_mass [kg], box_size (edge length) [m], box_friction: Coulomb coefficient
        with the table (and the paddle).
    board_center: centre of the whiteboard surface [m]; the board faces -x.
    board_size: (width along y, height along z) [m]; board_cell: wiped-cell edge [m].
    wipe_force: averaged normal force [N] above which a cell counts as wiped.
    force_window: averaging window of the board normal force [s].
    insert_socket: centre of the socket's hole at the table (x, y) [m].
    insert_clearance: hole width minus peg width [m].
    insert_depth: hole depth [m]; insert_success_depth: depth that counts as inserted [m].
    insert_start_offset: start TCP minus inserted-goal TCP position [m].
    insert_tilt: tilt of the socket's axis about the base y axis [rad] (0: upright, the paper's task; the
        ``insert_tilt`` experiment uses 15°, a hole a peg held upright cannot enter).

    User model
    ----------
    model_path: an MJCF file to use instead of the DH Panda (None = generated model).
    ee_site: name of the end-effector site; arm_joints: the 7 arm hinge names.
    """

    timestep: float = 0.001
    rotational_stiffness: float = 30.0
    max_rotational_stiffness: float = 60.0
    max_stiffness: float = 4000.0
    max_attractor_distance: float = 0.2
    damping_ratio: float = 1.0
    nullspace_stiffness: float = 5.0
    max_nullspace_stiffness: float = 50.0
    nullspace_damping_min: float = 0.5
    hold_stiffness: float = 200.0
    kinesthetic_damping: float = 20.0
    joint_armature: float = 0.1
    torque_limits: tuple[float, ...] = tuple(float(x) for x in TORQUE_LIMITS)
    hand_stiffness: float = 1000.0
    hand_damping: float = 100.0
    max_hand_force: float = 150.0
    hand_damping_ratio_min: float = 0.5

    scene_jitter: float = 0.0
    unplug_socket: Vec3 = (0.45, -0.15, 0.08)
    unplug_release_force: float = 25.0
    unplug_goal_offset: Vec3 = (0.0, 0.20, 0.12)
    box_pos: tuple[float, float] = (0.50, -0.10)
    box_goal: tuple[float, float] = (0.50, 0.15)
    box_mass: float = 1.0
    box_size: float = 0.08
    box_friction: float = 0.5
    board_center: Vec3 = (0.62, 0.0, 0.40)
    board_size: tuple[float, float] = (0.40, 0.30)
    board_cell: float = 0.02
    wipe_force: float = 2.0
    force_window: float = 0.01
    insert_socket: tuple[float, float] = (0.50, 0.15)
    insert_clearance: float = 0.001
    insert_depth: float = 0.03
    insert_success_depth: float = 0.025
    insert_start_offset: Vec3 = (-0.05, -0.10, 0.14)
    insert_tilt: float = 0.0

    model_path: str | None = None
    ee_site: str = EE_SITE
    arm_joints: tuple[str, ...] = field(default=ARM_JOINTS)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            rule = _RULES.get(f.name)
            if rule is not None:
                object.__setattr__(self, f.name, rule(f.name, value))
        if self.hold_stiffness > self.max_stiffness:
            raise ConfigError(
                f"SimConfig.hold_stiffness ({self.hold_stiffness}) must not exceed "
                f"max_stiffness ({self.max_stiffness})")
        if self.insert_tilt > 0.5:
            raise ConfigError(f"SimConfig.insert_tilt must be in [0, 0.5] rad, got {self.insert_tilt}")
        if self.insert_success_depth > self.insert_depth:
            raise ConfigError(
                f"SimConfig.insert_success_depth ({self.insert_success_depth}) must not exceed "
                f"insert_depth ({self.insert_depth})")
        if self.nullspace_stiffness > self.max_nullspace_stiffness:
            raise ConfigError(
                f"SimConfig.nullspace_stiffness ({self.nullspace_stiffness}) must not exceed "
                f"max_nullspace_stiffness ({self.max_nullspace_stiffness})")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "SimConfig":
        """Build from a plain mapping; unknown keys are refused with the valid ones listed."""
        if not isinstance(values, dict):
            raise ConfigError(f"SimConfig.from_dict needs a dict, got {type(values).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"unknown SimConfig keys {unknown}; valid keys: {sorted(names)}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able mapping (tuples become lists); ``from_dict`` inverts it."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"SimConfig.{name} must be a finite number, got {value!r}")
    return float(value)


def _positive(name: str, value: Any) -> float:
    v = _number(name, value)
    if v <= 0:
        raise ConfigError(f"SimConfig.{name} must be > 0, got {v}")
    return v


def _nonneg(name: str, value: Any) -> float:
    v = _number(name, value)
    if v < 0:
        raise ConfigError(f"SimConfig.{name} must be >= 0, got {v}")
    return v


def _vec(n: int, positive: bool = False):
    def check(name: str, value: Any) -> tuple[float, ...]:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != n:
            raise ConfigError(f"SimConfig.{name} must be a sequence of {n} numbers, got {value!r}")
        out = tuple(_number(name, x) for x in value)
        if positive and min(out) <= 0:
            raise ConfigError(f"SimConfig.{name} must be all > 0, got {out}")
        return out
    return check


def _timestep(name: str, value: Any) -> float:
    v = _positive(name, value)
    if v > 0.005:
        raise ConfigError(f"SimConfig.{name} must be <= 0.005 s for a stable 1 kHz-class controller, got {v}")
    return v


def _ratio(name: str, value: Any) -> float:
    v = _positive(name, value)
    if v > 3.0:
        raise ConfigError(f"SimConfig.{name} must be in (0, 3], got {v}")
    return v


def _opt_path(name: str, value: Any) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise ConfigError(f"SimConfig.{name} must be a file path or None, got {value!r}")
    return value


def _name(name: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"SimConfig.{name} must be a non-empty string, got {value!r}")
    return value


def _joint_names(name: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 7:
        raise ConfigError(f"SimConfig.{name} must name exactly 7 joints, got {value!r}")
    names = tuple(_name(name, v) for v in value)
    if len(set(names)) != 7:
        raise ConfigError(f"SimConfig.{name} has repeated joint names: {names}")
    return names


_RULES = {
    "timestep": _timestep,
    "rotational_stiffness": _nonneg,
    "max_rotational_stiffness": _nonneg,
    "max_stiffness": _positive,
    "max_attractor_distance": _positive,
    "damping_ratio": _ratio,
    "nullspace_stiffness": _nonneg,
    "max_nullspace_stiffness": _nonneg,
    "nullspace_damping_min": _nonneg,
    "hold_stiffness": _nonneg,
    "kinesthetic_damping": _nonneg,
    "joint_armature": _nonneg,
    "torque_limits": _vec(7, positive=True),
    "hand_stiffness": _nonneg,
    "hand_damping": _nonneg,
    "max_hand_force": _positive,
    "hand_damping_ratio_min": _nonneg,
    "scene_jitter": _nonneg,
    "unplug_socket": _vec(3),
    "unplug_release_force": _positive,
    "unplug_goal_offset": _vec(3),
    "box_pos": _vec(2),
    "box_goal": _vec(2),
    "box_mass": _positive,
    "box_size": _positive,
    "box_friction": _nonneg,
    "board_center": _vec(3),
    "board_size": _vec(2, positive=True),
    "board_cell": _positive,
    "wipe_force": _nonneg,
    "force_window": _positive,
    "insert_socket": _vec(2),
    "insert_clearance": _positive,
    "insert_depth": _positive,
    "insert_success_depth": _positive,
    "insert_start_offset": _vec(3),
    "insert_tilt": _nonneg,
    "model_path": _opt_path,
    "ee_site": _name,
    "arm_joints": _joint_names,
}
