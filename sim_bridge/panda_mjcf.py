"""MJCF text of a Franka Panda generated from the modified-DH table.

Body ``link{i}`` carries the frame of joint ``i``: relative to its parent it sits at
``TransX(a_i) RotX(alpha_i) TransZ(d_i)`` (``RotX`` and ``TransX`` commute, and so do
``RotZ(q)`` and ``TransZ(d)``), so its hinge about local z reproduces
``RotX(alpha) TransX(a) RotZ(q) TransZ(d)`` exactly. Geometry is simple capsules:
the segment along a joint axis (length ``d_i``) belongs to link ``i`` and the offset
along x (length ``a_{i+1}``) to link ``i``, too. Each link's identified mass is
spread over its capsules by volume and MuJoCo derives the centre of mass and inertia
from them (an approximation of the identified inertias, which are not reproduced).

Arm geometry is visual only (no collisions); tools held by the hand are added by the
scenes. Site ``flange`` is the DH flange frame (on ``link7``); the hand is mounted
there rotated by -pi/4 about z, as on the real robot, and the TCP site is
0.1034 m beyond the flange.
"""

from __future__ import annotations

import numpy as np

from .kinematics import (
    DH_TABLE, FLANGE_D, HAND_MASS, JOINT_LOWER, JOINT_UPPER, LINK_MASSES, TORQUE_LIMITS,
)

TCP_OFFSET = 0.1034  # TCP beyond the flange along the hand z axis [m]
HAND_YAW = -np.pi / 4  # hand mounting angle about the flange z axis [rad]
EE_SITE = "tcp"
ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
HAND_BODY = "hand"

LINK_RADII = (0.06, 0.06, 0.06, 0.06, 0.055, 0.05, 0.045)  # capsule radius per link [m]
_ARM_RGBA = "0.92 0.92 0.94 1"
_DARK_RGBA = "0.25 0.25 0.28 1"


def _fmt(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in np.atleast_1d(v))


def link_segments(i: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Capsule end points (from, to) in the frame of link ``i`` (0-based joint index)."""
    a, d, _ = DH_TABLE[i]
    segs = []
    if d > 0:
        segs.append((np.array([0, 0, -d + LINK_RADII[i]]), np.zeros(3)))
    # offset to the next joint along x, or the flange for the last link
    if i + 1 < len(DH_TABLE):
        a_next = DH_TABLE[i + 1][0]
        if abs(a_next) > 0:
            segs.append((np.zeros(3), np.array([a_next, 0, 0])))
    else:
        segs.append((np.zeros(3), np.array([0, 0, FLANGE_D - 0.01])))
    # a hub around the joint axis
    segs.append((np.array([0, 0, -0.06]), np.array([0, 0, 0.06])))
    return segs


def _link_geoms(i: int) -> str:
    r = LINK_RADII[i]
    segs = link_segments(i)
    vols = [np.pi * r * r * np.linalg.norm(b - a) + 4 / 3 * np.pi * r**3 for a, b in segs]
    masses = np.array(vols) / sum(vols) * LINK_MASSES[i]
    lines = []
    for k, ((p0, p1), mk) in enumerate(zip(segs, masses)):
        rgba = _DARK_RGBA if k == len(segs) - 1 else _ARM_RGBA
        lines.append(
            f'<geom name="link{i + 1}_g{k}" type="capsule" fromto="{_fmt(np.r_[p0, p1])}" '
            f'size="{r:.4g}" mass="{mk:.6g}" rgba="{rgba}" contype="0" conaffinity="0" group="1"/>'
        )
    return "\n".join(lines)


def _body_placement(i: int) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and quaternion (4,) of body ``link{i+1}`` in its parent."""
    a, d, alpha = DH_TABLE[i]
    ca, sa = np.cos(alpha), np.sin(alpha)
    pos = np.array([a, -sa * d, ca * d])
    quat = np.array([np.cos(alpha / 2), np.sin(alpha / 2), 0.0, 0.0])
    return pos, quat


def _hand_xml() -> str:
    q = np.array([np.cos(HAND_YAW / 2), 0, 0, np.sin(HAND_YAW / 2)])
    tip = TCP_OFFSET - 0.015  # fingertips stop short of the TCP; tools reach it
    return f"""
<body name="{HAND_BODY}" pos="0 0 {FLANGE_D}" quat="{_fmt(q)}">
  <geom name="hand_palm" type="box" pos="0 0 0.03" size="0.025 0.1 0.03" mass="{HAND_MASS * 0.8:.4g}"
        rgba="{_ARM_RGBA}" contype="0" conaffinity="0" group="1"/>
  <geom name="finger_left" type="box" pos="0 0.025 {(0.06 + tip) / 2:.5g}" size="0.008 0.006 {(tip - 0.06) / 2:.5g}"
        mass="{HAND_MASS * 0.1:.4g}" rgba="{_DARK_RGBA}" contype="0" conaffinity="0" group="1"/>
  <geom name="finger_right" type="box" pos="0 -0.025 {(0.06 + tip) / 2:.5g}" size="0.008 0.006 {(tip - 0.06) / 2:.5g}"
        mass="{HAND_MASS * 0.1:.4g}" rgba="{_DARK_RGBA}" contype="0" conaffinity="0" group="1"/>
  <site name="{EE_SITE}" pos="0 0 {TCP_OFFSET}" size="0.005" rgba="1 0.2 0.2 1"/>
</body>"""


def panda_mjcf(armature: float = 0.1, timestep: float = 0.001, torque_limits=TORQUE_LIMITS) -> str:
    """MJCF text of the Panda on a table (the floor plane at z = 0).

    Parameters
    ----------
    armature: reflected rotor inertia added to every arm joint [kg m^2].
    timestep: physics step [s].
    torque_limits: (7,) motor limits [N m] (the motors' control range).
    """
    limits = np.asarray(torque_limits, dtype=float)
    body = _hand_xml()
    for i in reversed(range(7)):
        pos, quat = _body_placement(i)
        flange = f'<site name="flange" pos="0 0 {FLANGE_D}" size="0.004" rgba="0.2 0.2 1 1"/>' if i == 6 else ""
        body = f"""
<body name="link{i + 1}" pos="{_fmt(pos)}" quat="{_fmt(quat)}">
  {flange}
  <joint name="{ARM_JOINTS[i]}" type="hinge" axis="0 0 1" range="{JOINT_LOWER[i]:.6g} {JOINT_UPPER[i]:.6g}"
         limited="true" armature="{armature:.6g}"/>
  {_link_geoms(i)}
  {body}
</body>"""
    motors = "\n".join(
        f'<motor name="motor{i + 1}" joint="{ARM_JOINTS[i]}" ctrllimited="true" '
        f'ctrlrange="{-limits[i]:.12g} {limits[i]:.12g}"/>'
        for i in range(7)
    )
    return f"""<mujoco model="panda_dh">
<compiler angle="radian" inertiafromgeom="true"/>
<option timestep="{timestep:.6g}" integrator="Euler" jacobian="dense"/>
<visual><global offwidth="1280" offheight="960"/><quality shadowsize="2048"/></visual>
<asset>
  <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.5 0.4 0.3" width="256" height="256"/>
  <material name="table" texture="grid" texrepeat="8 8" reflectance="0.05"/>
</asset>
<worldbody>
  <light name="top" pos="0.4 0 2" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
  <geom name="table" type="plane" size="2 2 0.05" material="table" friction="0.5 0.005 0.0001"
        contype="1" conaffinity="3"/>
  <camera name="front" pos="1.6 0 0.8" xyaxes="0 1 0 -0.4 0 0.9"/>
  <camera name="side" pos="0.5 -1.4 0.7" xyaxes="1 0 0 0 0.45 0.9"/>
  <body name="link0">
    <geom name="link0_g0" type="cylinder" pos="0 0 0.05" size="0.09 0.05" rgba="{_DARK_RGBA}"
          contype="0" conaffinity="0" group="1"/>
    {body}
  </body>
</worldbody>
<actuator>
{motors}
</actuator>
</mujoco>
"""
