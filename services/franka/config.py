"""Settings of the Franka (FCI) backend: one frozen, validated config, printable with ``--print-config``.

Robot profiles give the joint limits that clip a null-space target [rad]: ``fr3`` from the FR3 URDF
that franky-sim ships (``franky_sim/assets/fr3_clean.urdf``, franky-sim c24ae82), ``panda`` from the
Panda datasheet values in :mod:`sim_bridge.kinematics`. A real robot also reports its own URDF over FCI
(libfranka ``Robot::Impl`` ``GetRobotModel``); the profile is what this backend clips to.

Collision thresholds default to libfranka's own Cartesian impedance example
(``examples/cartesian_impedance_control.cpp``, libfranka 6474466b: 100 N m per joint, 100 N / N m per
Cartesian axis), high enough that a person guiding the arm does not trip a reflex; they are always sent
explicitly with ``set_collision_behavior`` before torque control starts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from ilosa.errors import ConfigError
from sim_bridge.kinematics import TORQUE_LIMITS

from ..plant.envelope import ENVELOPES, Envelope
from ..plant.shaping import SafetyLimits
from .law import Gains

#: joint limits [rad] per robot profile: (lower (7,), upper (7,)), the robots' envelopes' (sources there)
PROFILES: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    name: (env.joint_lower, env.joint_upper) for name, env in ENVELOPES.items()}
#: libfranka's kMaxTorqueRate is 1000 - 1e-3 N m/s (include/franka/rate_limiting.h); we stay 1 % below
MAX_TORQUE_RATE = 990.0


def _vec(name: str, value: Any, n: int, positive: bool = True) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0)):
        raise ConfigError(f"{name} must be {n} finite{' positive' if positive else ''} numbers, got {value!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class FrankaConfig:
    """How the backend drives the arm.

    robot_ip: the robot's FCI address (or a simulator's loopback address).
    realtime: enforce a real-time kernel (libfranka ``RealtimeConfig.kEnforce``); False only for a simulator.
    rate_hz: state messages (and hold-policy decisions) per second [Hz]; status_hz: ``plant_status`` [Hz].
    cmd_timeout_s: hold when the newest valid command is older than this, in robot time [s].
    hold_only / dry_run: never forward a policy command / send zero torques (see the README).
    profile: ``fr3`` or ``panda`` (joint limits of the null-space target).
    torque_limits (7,) [N m]; max_torque_rate [N m/s] per cycle of 1 ms.
    collision_torque (7,) [N m] and collision_force (6,) [N, N m]: lower = upper thresholds sent to the robot.
    late_cycle_s: a cycle whose robot-time period exceeds this is late [s].
    gains: the law's gains (the simulator's defaults); limits: the hold policy's limits.
    envelope: the motion envelope (:mod:`services.plant.envelope`; None: the profile's robot's default).
    """

    robot_ip: str = "172.16.0.2"
    realtime: bool = True
    rate_hz: float = 100.0
    status_hz: float = 10.0
    cmd_timeout_s: float = 0.05
    hold_only: bool = False
    dry_run: bool = False
    profile: str = "fr3"
    torque_limits: tuple[float, ...] = tuple(float(v) for v in TORQUE_LIMITS)
    max_torque_rate: float = MAX_TORQUE_RATE
    collision_torque: tuple[float, ...] = (100.0,) * 7
    collision_force: tuple[float, ...] = (100.0,) * 6
    late_cycle_s: float = 0.0015
    gains: Gains = field(default_factory=Gains)
    limits: SafetyLimits = field(default_factory=lambda: SafetyLimits(hold_stiffness=Gains().hold_stiffness))
    envelope: Envelope | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.robot_ip, str) or not self.robot_ip or len(self.robot_ip) > 253:
            raise ConfigError(f"robot_ip {self.robot_ip!r} must be a host name or address")
        if self.profile not in PROFILES:
            raise ConfigError(f"profile {self.profile!r} unknown; valid: {', '.join(PROFILES)}")
        if self.envelope is None:
            object.__setattr__(self, "envelope", ENVELOPES[self.profile])
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise ConfigError(f"rate_hz={self.rate_hz} outside [1, 1000]")
        if not 0.1 <= self.status_hz <= self.rate_hz:
            raise ConfigError(f"status_hz={self.status_hz} outside [0.1, rate_hz]")
        if not 0.002 <= self.cmd_timeout_s <= 10.0:
            raise ConfigError(f"cmd_timeout_s={self.cmd_timeout_s} outside [0.002, 10] s")
        object.__setattr__(self, "torque_limits", _vec("torque_limits", self.torque_limits, 7))
        object.__setattr__(self, "collision_torque", _vec("collision_torque", self.collision_torque, 7))
        object.__setattr__(self, "collision_force", _vec("collision_force", self.collision_force, 6))
        if not (math.isfinite(self.max_torque_rate) and 0 < self.max_torque_rate <= 1000.0):
            raise ConfigError(f"max_torque_rate={self.max_torque_rate} outside (0, 1000] N m/s (Franka's limit)")
        if not 0.001 < self.late_cycle_s <= 0.1:
            raise ConfigError(f"late_cycle_s={self.late_cycle_s} outside (0.001, 0.1] s")

    @property
    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = PROFILES[self.profile]
        return np.array(lo), np.array(hi)

    def as_dict(self) -> dict[str, Any]:
        """Every field, JSON-able (``--print-config``)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("gains", "limits", "envelope")}
        out["gains"] = asdict(self.gains)
        out["limits"] = asdict(self.limits)
        out["envelope"] = self.envelope.as_dict()
        out["joint_limits"] = {"lower": list(PROFILES[self.profile][0]), "upper": list(PROFILES[self.profile][1])}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}
