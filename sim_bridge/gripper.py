"""The Franka Hand's two fingers, actuated, for the scenes that grasp (``Scene.gripper = True``).

Only a scene that asks for it gets these fingers (:func:`add_fingers`, called by :func:`sim_bridge.model.build_model`):
every other scene compiles exactly the model it did before (no finger joints, no finger actuators), so its
physics, and every experiment's metrics, are unchanged bit for bit.

The hand (limits from the Franka Hand's data as franky-sim 1.0.4 restates them: ``franky_sim/constants.py``
``FRANKA_HAND_MAX_WIDTH = 0.08``, ``FRANKA_HAND_VELOCITY_LIMIT = 0.05`` (applied per finger in
``mujoco_simulator.py``), ``FRANKA_HAND_FORCE_LIMIT = 140.0``, with 70 N as its default ``move`` force; its
``assets/fr3.xml`` gives each finger a slide joint of range 0-0.04 m):

* two fingers on slide joints along the hand's y axis, each at opening s ∈ [0, :data:`MAX_WIDTH`/2] from the
  centre, coupled (an equality constraint: one motor drives both on the real hand, so a grasp centres the object),
  so the width is w = 2s ∈ [0, 0.08] m; each finger's motor gets the same force, computed from the mean opening;
* a commanded width w* ∈ [0, 0.08] m is servoed per finger, as a motor's velocity loop does: the finger's
  velocity is commanded to v* = clip(k_s (w*/2 − s), −v_max, v_max) with v_max = :data:`MAX_FINGER_SPEED`
  (0.05 m/s), and its motor force is the PI law f = clip(c (v* − ṡ) + I, −F, F), İ = k_i (v* − ṡ) with I kept
  within ±F (no wind-up), F the grasp force, at most :data:`MAX_FORCE` (140 N; :data:`GRASP_FORCE` 40 N by
  default, under the 70 N continuous rating). A free finger tracks v*, so it moves at v_max until it is near
  its target; a finger that meets an object stalls (ṡ = 0 while v* ≠ 0), I ramps to ∓F within
  F / (k_i v_max) = 0.2 s and it presses on the object with F. A new target starts with I = 0 (a release does
  not wait for the squeeze to unwind).

Stability of the explicit loop: the finger's effective mass m (its body plus :data:`FINGER_ARMATURE` of
reflected motor inertia, m ≈ 0.5 kg) under c = 400 N s/m and k_i = 4000 N/m has the closed-loop poles of
m s² + c s + k_i, s ≈ −10 and −790 1/s; the slow one all but cancels the PI's zero at −k_i/c = −10 1/s, so a
free finger follows v* like a first-order lag of 1.3 ms (no overshoot over v_max to speak of; measured ≤ 2 %),
and explicit Euler at 1 ms steps is stable (790 · 0.001 < 2). Closing from 0.08 m to 0 then takes
≈ 0.04 m / 0.05 m/s = 0.8 s, as the real hand does.

The fingers' pads collide like a tool (``TOOL`` bits: with movable objects and the table), friction
:data:`PAD_FRICTION`, their priority over the object's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numba
import numpy as np

from ilosa.errors import ConfigError

#: the Franka Hand's largest width (stroke 0-80 mm) [m]
MAX_WIDTH = 0.08
#: the Franka Hand's finger speed limit [m/s] (per finger; the width changes at twice this)
MAX_FINGER_SPEED = 0.05
#: the Franka Hand's peak grasp force [N] (per finger, as franky-sim applies it; 70 N continuous)
MAX_FORCE = 140.0
#: the grasp force the simulated hand squeezes with unless told otherwise [N]
GRASP_FORCE = 40.0
#: reflected motor inertia per finger joint [kg]
FINGER_ARMATURE = 0.45
FINGER_MASS = 0.05  # [kg]
#: velocity gain of the finger servo [N s/m], its integral gain [N/m], and the position gain [1/s]
VELOCITY_GAIN = 400.0
INTEGRAL_GAIN = 4000.0
POSITION_GAIN = 20.0
PAD_HALF = (0.01, 0.004, 0.02)  # finger pad half sizes along hand x, y (the closing axis), z [m]
PAD_FRICTION = 1.0
#: stiffer than MuJoCo's 0.02 s: squeezed with 40 N, a pad sinks ~0.1 mm into the block, not ~1 mm
PAD_SOLREF = (0.004, 1.0)
JOINTS = ("finger_left_slide", "finger_right_slide")


@dataclass(frozen=True)
class FingerHandles:
    """Ids of the fingers after compilation: qpos / qvel addresses (2,) and actuator ids (2,)."""

    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuators: np.ndarray


def add_fingers(spec: mujoco.MjSpec, tool: mujoco.MjsBody, bits: dict) -> None:
    """Two actuated fingers on ``tool`` (a body at the TCP frame, z along the approach), pads centred on the TCP
    along z, sliding along the hand's ±y; motors with force range ±:data:`MAX_FORCE` [N]."""
    for side, sign in (("left", 1.0), ("right", -1.0)):
        body = tool.add_body(name=f"finger_{side}", pos=[0.0, 0.0, 0.0])
        j = body.add_joint(name=f"finger_{side}_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, sign, 0.0],
                           range=[0.0, MAX_WIDTH / 2], armature=FINGER_ARMATURE, damping=0.0)
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        g = body.add_geom(name=f"finger_{side}_pad", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(PAD_HALF),
                          pos=[0.0, sign * PAD_HALF[1], 0.0], rgba=[0.25, 0.25, 0.28, 1.0], mass=FINGER_MASS,
                          friction=[PAD_FRICTION, 0.005, 0.0001], priority=3, solref=list(PAD_SOLREF))
        g.contype, g.conaffinity = bits["contype"], bits["conaffinity"]
        spec.add_actuator(name=f"finger_{side}_motor", target=f"finger_{side}_slide",
                          trntype=mujoco.mjtTrn.mjTRN_JOINT, gainprm=[1.0] + [0.0] * 9,
                          ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE, ctrlrange=[-MAX_FORCE, MAX_FORCE])
    # one motor drives both fingers on the real hand: they move together, so a grasp centres the object between
    # them (franky-sim's fr3.xml couples its two finger joints the same way)
    eq = spec.add_equality(name="fingers_coupled", type=mujoco.mjtEq.mjEQ_JOINT)
    eq.name1, eq.name2 = JOINTS


def bind_fingers(model: mujoco.MjModel) -> FingerHandles:
    jids = [model.joint(n).id for n in JOINTS]
    return FingerHandles(np.array([model.jnt_qposadr[j] for j in jids]),
                         np.array([model.jnt_dofadr[j] for j in jids]),
                         np.array([model.actuator(f"finger_{s}_motor").id for s in ("left", "right")]))


def finger_force(target_width: float, opening: float, speed: float, v_max: float, force: float,
                 integral: float, dt: float) -> tuple[float, float]:
    """The motor force [N] of one finger at ``opening`` s [m] moving at ``speed`` ṡ [m/s] toward the width
    ``target_width`` [m], under the speed limit ``v_max`` [m/s] and the force limit ``force`` [N], and the
    integral term after a step of ``dt`` [s] (module docstring): (clip(c e + I', ±F), I') with
    e = clip(k_s (w*/2 − s), ±v_max) − ṡ and I' = clip(I + k_i e dt, ±F)."""
    e = min(max(POSITION_GAIN * (0.5 * target_width - opening), -v_max), v_max) - speed
    integral = min(max(integral + INTEGRAL_GAIN * e * dt, -force), force)
    return min(max(VELOCITY_GAIN * e + integral, -force), force), integral


@numba.njit(cache=True, nogil=True, error_model="numpy")
def finger_control(qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray, adr: np.ndarray, st: np.ndarray) -> None:
    """One step of both fingers' servo, compiled: :func:`finger_force` at the fingers' mean opening and speed, the
    same force into both motors' ``ctrl``, the integral term kept in ``st``. adr (6,) int64: both fingers' qpos
    addresses, dof addresses, actuator ids; st (5,): target width [m], v_max [m/s], force limit [N], dt [s], the
    integral [N]. The arithmetic of :func:`finger_force` in its order (it is called here, compiled)."""
    opening = 0.5 * (qpos[adr[0]] + qpos[adr[1]])
    speed = 0.5 * (qvel[adr[2]] + qvel[adr[3]])
    f, st[4] = _finger_force(st[0], opening, speed, st[1], st[2], st[4], st[3])
    ctrl[adr[4]] = f
    ctrl[adr[5]] = f


_finger_force = numba.njit(cache=True, nogil=True, error_model="numpy")(finger_force)


class Fingers:
    """The hand's servo on a compiled model: :meth:`set_target` once per command, :meth:`control` every step.

    Its state (target, speed, force, dt, the PI law's integral) is one vector :func:`finger_control` reads."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.h = bind_fingers(model)
        self.adr = np.concatenate([self.h.qpos_adr, self.h.dof_adr, self.h.actuators]).astype(np.int64)
        self.st = np.array([MAX_WIDTH, MAX_FINGER_SPEED, GRASP_FORCE, float(model.opt.timestep), 0.0])

    target = property(lambda self: float(self.st[0]), doc="the commanded width [m]")
    speed = property(lambda self: float(self.st[1]), doc="the finger speed limit [m/s]")
    force = property(lambda self: float(self.st[2]), doc="the grasp force [N]")
    dt = property(lambda self: float(self.st[3]), doc="the physics step [s]")

    def set_target(self, width: float, speed: float | None = None, force: float | None = None) -> None:
        """Command the width [m] (clipped into [0, 0.08]), optionally the finger speed [m/s] (≤ 0.05) and grasp
        force [N] (≤ 140); ConfigError for a non-finite or negative value."""
        vals = [width] + [v for v in (speed, force) if v is not None]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
                   for v in vals):
            raise ConfigError(f"gripper width, speed and force must be finite and >= 0, got {vals!r}")
        target = min(float(width), MAX_WIDTH)
        if target != self.target:  # a new motion starts afresh, as the hand's move and grasp commands do: a
            self.st[4] = 0.0  # squeeze wound up on the last object does not delay the release
        self.st[0] = target
        if speed is not None:
            self.st[1] = min(float(speed), MAX_FINGER_SPEED)
        if force is not None:
            self.st[2] = min(float(force), MAX_FORCE)

    def reset(self, data: mujoco.MjData) -> None:
        """Open, at rest."""
        data.qpos[self.h.qpos_adr] = MAX_WIDTH / 2
        data.qvel[self.h.dof_adr] = 0.0
        self.st[[0, 1, 2, 4]] = MAX_WIDTH, MAX_FINGER_SPEED, GRASP_FORCE, 0.0

    def control(self, data: mujoco.MjData) -> None:
        """Write both fingers' motor forces for this step."""
        finger_control(data.qpos, data.qvel, data.ctrl, self.adr, self.st)  # the coupled fingers' common opening

    def width(self, data: mujoco.MjData) -> float:
        """The hand's width now [m]: the sum of both fingers' openings, within the stroke [0, 0.08] m (a joint
        limit is soft: a finger may pass it by a few µm)."""
        return min(max(float(data.qpos[self.h.qpos_adr].sum()), 0.0), MAX_WIDTH)
