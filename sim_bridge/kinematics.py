"""Franka Panda kinematics from the published modified-DH table, in plain numpy.

Each joint contributes ``T_i = RotX(alpha_i) @ TransX(a_i) @ RotZ(q_i) @ TransZ(d_i)``
(Craig's modified convention); the flange sits ``FLANGE_D`` further along the last
joint axis. This module is the oracle the MuJoCo model is checked against and the
source the MJCF generator reads; it imports nothing but numpy.

Quaternions are ``(w, x, y, z)`` throughout, unit norm (their maths is :mod:`ilosa.orientation`).
"""

from __future__ import annotations

import numpy as np

# (a [m], d [m], alpha [rad]) per joint, Franka Panda, modified DH.
DH_TABLE: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FLANGE_D = 0.107  # flange offset along joint-7 axis [m]

JOINT_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
JOINT_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # [N m]
LINK_MASSES = (4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74)  # links 1..7 [kg], Gaz et al. 2019
HAND_MASS = 0.73  # [kg]
READY_Q = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


def rot_x(angle: float) -> np.ndarray:
    """Homogeneous rotation about x by ``angle`` [rad]; (4, 4)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rot_z(angle: float) -> np.ndarray:
    """Homogeneous rotation about z by ``angle`` [rad]; (4, 4)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def trans(x: float, y: float, z: float) -> np.ndarray:
    """Homogeneous translation [m]; (4, 4)."""
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def joint_transform(a: float, d: float, alpha: float, q: float) -> np.ndarray:
    """Modified-DH link transform ``RotX(alpha) TransX(a) RotZ(q) TransZ(d)``; (4, 4)."""
    return rot_x(alpha) @ trans(a, 0.0, 0.0) @ rot_z(q) @ trans(0.0, 0.0, d)


def flange_pose(q: np.ndarray) -> np.ndarray:
    """Flange pose in the base frame for joint angles ``q`` (7,) [rad]; (4, 4)."""
    q = np.asarray(q, dtype=float).reshape(7)
    t = np.eye(4)
    for (a, d, alpha), qi in zip(DH_TABLE, q):
        t = t @ joint_transform(a, d, alpha, qi)
    return t @ trans(0.0, 0.0, FLANGE_D)
