"""The torque of one 1 kHz cycle on a real Franka: the simulator's Cartesian impedance law on libfranka's state.

The law itself is :class:`sim_bridge.controller.CartesianImpedance`, the very object
:class:`sim_bridge.PandaSim` runs every physics step:

    tau = J^T (K e - D v) + N^T tau_0 + b

with ``D`` critical with respect to ``Lambda = (J M^-1 J^T)^-1`` and the dynamically consistent
null-space projector ``N^T``. This module only feeds it libfranka's quantities instead of MuJoCo's:

- ``J`` (6, 7): ``Model.zero_jacobian(state)`` (column-major 42 -> (6, 7), linear rows first, base frame);
- ``M`` (7, 7): ``Model.mass(state)`` (column-major 49), ``X = J M^-1`` by one Cholesky solve;
- ``b`` (7,): ``Model.coriolis(state)`` only. The robot compensates gravity itself (libfranka's
  torque interface takes torques *without* gravity; franky-sim adds it too, ``base_simulator.py``
  ``torque_control``), so gravity must not be added twice;
- the pose error ``e`` (6,) as the simulator forms it (``sim.py _control``): position ``attractor - p``
  pulled back to ``max_attractor_distance`` [m], rotation vector of ``q_att * q^-1`` [rad] in the base frame,
  from MuJoCo's own quaternion helpers;
- ``tau_0 = k_n (q_n - q) - d_n dq``, ``d_n = max(2 sqrt(k_n), d_min)`` as in ``PandaSim._set_command``.

**Joint friction compensation** (:func:`friction_compensation`), added to the law's torque: a real arm's joints
(and franky-sim's, MuJoCo ``frictionloss``) hold back up to a Coulomb torque f_i [N m] each, which the simulator's
Panda does not have. Near the goal the policy's attractor sits a millimetre or two ahead of the TCP (at
1984 N/m, about 2 N), under the friction, so a taught reach on franky-sim stalled 28.3 mm short of its goal
(2026-12-24 evaluation). The compensation helps the *spring* against friction, joint by joint:

    tau_f,i = f_i tanh(tau_s,i / (w f_i)),    tau_s = J^T (K e)    (the spring's joint torque, (7,) [N m])

so it points where the spring pulls, is never larger than f_i, and vanishes with the spring: an arm at its
equilibrium gets none, an arm guided by hand in ``kinesthetic`` mode none at all (its orientation spring
included: the person meets the arm as it is), and damping is not touched. A spring torque of w f_i already gets 76 % of f_i, so the static error left by friction shrinks by
about three (the joint torque left is the root of x + f tanh(x / (w f)) = f, 0.37 f at w = 0.5). This is
FCI's, not every backend's: it is a torque, and only this backend computes the arm's torques (the ROS 2
controllers compute theirs, :mod:`services.plant` can only shape the equilibrium they receive).

After the law, :func:`limit_torque` clips to the joint torque limits [N m] and limits the rate of change
to ``max_rate`` [N m / s] over one 1 ms cycle (Franka's 1000 N m/s ``kMaxTorqueRate``, libfranka
``include/franka/rate_limiting.h``); libfranka's ``ActiveTorqueControl::writeOnce`` applies no rate
limit of its own (``src/active_torque_control.cpp``), so the robot would otherwise reject a jump with
``controller_torque_discontinuity``.

External wrench: libfranka's ``O_F_ext_hat_K`` is the wrench the *robot exerts on the environment*
(libfranka ``include/franka/robot_state.h``); the project's ``f_ext`` is the force the *environment
exerts on the robot*, so ``f_ext = -O_F_ext_hat_K[:3]`` (:func:`f_ext_from_franka`).

Pure: numpy, scipy and MuJoCo's math helpers; no pylibfranka, no Zenoh, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.linalg import lapack

from ilosa.errors import ConfigError, NumericalError
from sim_bridge.controller import CartesianImpedance

MODES = ("impedance", "kinesthetic", "hold")
#: franky-sim's FR3 joint friction [N m] (``franky_sim/assets/fr3.xml`` ``frictionloss``, franky-sim 1.0.4)
FR3_FRICTION = (1.137, 1.137, 1.137, 1.137, 0.763, 0.44, 0.248)
#: the most joint friction [N m] the law compensates per joint (a bound, not a measurement: twice franky-sim's)
MAX_FRICTION = 2.5


@dataclass(frozen=True)
class Gains:
    """Per-mode gains of the law, the simulator's defaults (``sim_bridge.SimConfig``).

    rotational_stiffness [N m/rad]; damping_ratio (1 = critical); nullspace_damping_min [N m s/rad];
    kinesthetic_damping [N s/m] on translation in kinesthetic mode; hold_stiffness [N/m] (600, the authors'
    K_mean, not the simulator's 200: a real arm's joint friction, about 2.5 N at the TCP on franky-sim, leaves
    a hold friction/K away from its pose, 13 mm at 200 N/m and 4 mm at 600);
    nullspace_stiffness [N m/rad] of a hold; max_attractor_distance [m];
    friction (7,) [N m]: the joint Coulomb friction the law compensates (:func:`friction_compensation`); the
    default is :data:`FR3_FRICTION`, franky-sim's FR3 model (``franky_sim/assets/fr3.xml`` ``frictionloss``),
    the only model of an FR3's friction the project has (a real arm's may differ: measure it; zeros: none);
    friction_band w [-]. (It was off by default for a while because the FCI envelope test's joint-limit push
    never reached its limit with it on: that push began at the workspace box's face, where a kinesthetic arm
    re-entered the workspace hold every few ticks; the hold now latches 1 cm inside the box,
    :mod:`services.plant.envelope`.)
    """

    rotational_stiffness: float = 30.0
    damping_ratio: float = 1.0
    nullspace_damping_min: float = 0.5
    kinesthetic_damping: float = 20.0
    hold_stiffness: float = 600.0
    nullspace_stiffness: float = 5.0
    max_attractor_distance: float = 0.2
    friction: tuple[float, ...] = FR3_FRICTION
    friction_band: float = 0.5

    def __post_init__(self) -> None:
        f = np.asarray(self.friction, dtype=float) if not isinstance(self.friction, str) else np.zeros(0)
        if f.shape != (7,) or not np.all(np.isfinite(f)) or np.any(f < 0) or np.any(f > MAX_FRICTION):
            raise ConfigError(f"friction={self.friction!r} must be 7 numbers in [0, {MAX_FRICTION}] N m")
        object.__setattr__(self, "friction", tuple(float(v) for v in f))
        if not (isinstance(self.friction_band, (int, float)) and math.isfinite(self.friction_band)
                and 0.01 <= self.friction_band <= 10.0):
            raise ConfigError(f"friction_band={self.friction_band!r} must be a number in [0.01, 10]")


@dataclass(frozen=True)
class Setpoint:
    """What the law tracks (immutable; the loop swaps whole setpoints).

    mode: one of :data:`MODES`; attractor (3,) [m]; quat (4,) wxyz; stiffness (3,) [N/m];
    nullspace_q (7,) [rad]; nullspace_stiffness [N m/rad]; rotational_stiffness (3,) [N m/rad] per base axis
    (a learned one, already clipped and rate-limited by the shaping) or None: the gains' constant.
    """

    mode: str
    attractor: np.ndarray
    quat: np.ndarray
    stiffness: np.ndarray
    nullspace_q: np.ndarray
    nullspace_stiffness: float
    rotational_stiffness: np.ndarray | None = None


def pose_from_franka(o_t_ee) -> tuple[np.ndarray, np.ndarray]:
    """TCP position (3,) [m] and quaternion (4,) wxyz (w >= 0) from libfranka's column-major ``O_T_EE`` (16,)."""
    t = np.asarray(o_t_ee, dtype=float).reshape(4, 4, order="F")
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(t[:3, :3]).ravel())
    if quat[0] < 0:
        quat = -quat
    return t[:3, 3].copy(), quat


def f_ext_from_franka(o_f_ext_hat_k) -> np.ndarray:
    """Our ``f_ext`` (3,) [N], environment on robot, from libfranka's robot-on-environment ``O_F_ext_hat_K`` (6,)."""
    return -np.asarray(o_f_ext_hat_k, dtype=float)[:3]


def limit_torque(tau: np.ndarray, last: np.ndarray, limits: np.ndarray, max_rate: float,
                 dt: float = 1e-3) -> tuple[np.ndarray, bool, bool]:
    """``tau`` (7,) [N m] clipped to ``+-limits`` and to ``last +- max_rate dt``; returns (tau, saturated, rate_limited).

    The rate limit is applied last, so the torque sent never jumps more than ``max_rate dt`` per cycle,
    even when the clip moves (``limits`` and ``max_rate`` > 0).
    """
    clipped = np.clip(tau, -limits, limits)
    saturated = bool(np.any(clipped != tau))
    step = max_rate * dt
    out = np.clip(clipped, last - step, last + step)
    return out, saturated, bool(np.any(out != clipped))


def friction_compensation(spring: np.ndarray, friction: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Joint torques (7,) [N m] helping the spring against Coulomb friction: f_i tanh(tau_s,i / w_i) (module docstring).

    spring: the spring's joint torque tau_s = J^T (K e) (7,) [N m]; friction: f (7,) [N m]; width: w f (7,) [N m]
    (any positive value where f_i = 0). |result_i| <= f_i; sign that of tau_s,i; 0 where tau_s,i = 0.
    """
    return friction * np.tanh(spring / width)


class FrankaLaw:
    """The impedance law on libfranka arrays, with the buffers of one arm (call :meth:`torque` every cycle)."""

    def __init__(self, gains: Gains = Gains()) -> None:
        self.gains = gains
        self._law = CartesianImpedance(gains.damping_ratio)
        self._err = np.zeros(6)
        self._dquat = np.zeros(3)
        self._k6 = np.zeros(6)
        self._d_extra: np.ndarray | None = None
        self._kn = 0.0
        self._dn = gains.nullspace_damping_min
        self._set: Setpoint | None = None
        self._friction = np.asarray(gains.friction, dtype=float)
        self._friction_on = bool(np.any(self._friction > 0))
        self._friction_width = np.where(self._friction > 0, gains.friction_band * self._friction, 1.0)
        self.friction_torque = np.zeros(7)  # the compensation of the last cycle [N m] (for tests and stats)

    def install(self, sp: Setpoint) -> None:
        """Precompute the per-setpoint gains (as ``PandaSim._set_command`` does)."""
        g = self.gains
        k6 = np.empty(6)
        k6[3:] = g.rotational_stiffness if sp.rotational_stiffness is None else sp.rotational_stiffness
        if sp.mode == "kinesthetic":
            k6[:3] = 0.0
            self._d_extra = np.array([g.kinesthetic_damping] * 3 + [0.0] * 3)
        else:
            k6[:3] = sp.stiffness
            self._d_extra = None
        self._k6 = k6
        self._kn = float(sp.nullspace_stiffness)
        self._dn = max(2.0 * math.sqrt(self._kn), g.nullspace_damping_min)
        self._set = sp

    @property
    def setpoint(self) -> Setpoint | None:
        return self._set

    def torque(self, q: np.ndarray, dq: np.ndarray, pos: np.ndarray, quat: np.ndarray, jac: np.ndarray,
               mass: np.ndarray, coriolis: np.ndarray) -> np.ndarray:
        """Joint torques (7,) [N m] without gravity, before limits.

        q, dq (7,) [rad, rad/s]; pos (3,) [m]; quat (4,) wxyz; jac (6, 7); mass (7, 7) [kg m^2];
        coriolis (7,) [N m].
        """
        sp = self._set
        c, info = lapack.dpotrf(mass, lower=1, clean=1)
        if info != 0:
            raise NumericalError(f"mass matrix is not positive definite (dpotrf info {info})")
        x, info = lapack.dpotrs(c, jac.T, lower=1)  # M^-1 J^T (7, 6); X = J M^-1 is its transpose
        if info != 0:
            raise NumericalError(f"mass matrix solve failed (dpotrs info {info})")
        err = self._err
        np.subtract(sp.attractor, pos, out=err[:3])
        dist = mujoco.mju_norm3(err[:3])
        if dist > self.gains.max_attractor_distance:
            err[:3] *= self.gains.max_attractor_distance / dist
        mujoco.mju_subQuat(self._dquat, sp.quat, quat)
        mujoco.mju_rotVecQuat(err[3:], self._dquat, quat)
        twist = jac @ dq
        tau0 = self._kn * (sp.nullspace_q - q) - self._dn * dq
        tau = self._law.torque(jac, np.ascontiguousarray(x.T), coriolis, err, twist, self._k6, self._d_extra, tau0)
        if not self._friction_on or sp.mode == "kinesthetic":  # guided by hand: the person meets the arm as it is
            return tau
        self.friction_torque = friction_compensation(jac.T @ (self._k6 * err), self._friction, self._friction_width)
        return tau + self.friction_torque
