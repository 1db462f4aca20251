"""Orientation maths: unit quaternions ``(w, x, y, z)`` and rotation matrices, in plain numpy.

One place for the conversions every layer needs (the simulator's controller and inverse kinematics, the
Foxglove scene, the real arms' backends): rotation matrix ↔ quaternion, the Hamilton product, and the
rotation vector between two orientations, the angle between them, and the shortest rotation of one direction
onto another. Quaternions are unit norm; rotation vectors are in the base
frame [rad].
"""

from __future__ import annotations

import numpy as np


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) to unit quaternion (4,) wxyz with w >= 0 (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = np.empty(4)
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) wxyz to rotation matrix (3, 3)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q`` of quaternions (4,) wxyz."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])


def quat_error(q_desired: np.ndarray, q_current: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) [rad] in the base frame that turns ``q_current`` into ``q_desired``.

    ``log(q_d * conj(q))``, taking the short way round (|angle| <= pi).
    """
    qc = np.array([q_current[0], -q_current[1], -q_current[2], -q_current[3]])
    e = quat_mul(q_desired, qc)
    if e[0] < 0:
        e = -e
    v = e[1:]
    s = np.linalg.norm(v)
    if s < 1e-12:
        return 2.0 * v
    return (2.0 * np.arctan2(s, e[0]) / s) * v


def rotvec_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) wxyz of the rotation vector r (3,) [rad]: exp(r/2) = (cos(|r|/2), sin(|r|/2) r/|r|).

    The inverse of :func:`quat_error` taken against the identity: ``quat_error(rotvec_to_quat(r), [1, 0, 0, 0])``
    is r for |r| < pi.
    """
    r = np.asarray(r, dtype=float)
    a = float(np.linalg.norm(r))
    if a < 1e-12:
        q = np.array([1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]])
        return q / np.linalg.norm(q)
    s = np.sin(0.5 * a) / a
    return np.array([np.cos(0.5 * a), s * r[0], s * r[1], s * r[2]])


def quat_mean(quats: np.ndarray) -> np.ndarray:
    """Chordal mean (4,) wxyz of unit quaternions (m, 4): the signs aligned with the first, averaged, normalised.

    Close to the rotation-space (Karcher) mean for orientations within a few tens of degrees of each other.
    """
    Q = np.asarray(quats, dtype=float)
    Q = Q / np.linalg.norm(Q, axis=1, keepdims=True)
    Q = np.where((Q @ Q[0])[:, None] < 0, -Q, Q)
    m = Q.sum(0)
    m /= np.linalg.norm(m)
    return m if m[0] >= 0 else -m


def quat_angle(q: np.ndarray, q_ref: np.ndarray) -> float:
    """Angle [rad] in [0, π] of the rotation taking ``q_ref`` to ``q`` (both (4,) wxyz, unit).

    With e = q ⊗ q_ref⁻¹, θ = 2·atan2(‖e_xyz‖, |e_w|): the short way round, either sign of either quaternion.
    """
    qr = np.asarray(q_ref, dtype=float)
    e = quat_mul(np.asarray(q, dtype=float), np.array([qr[0], -qr[1], -qr[2], -qr[3]]))
    return float(2.0 * np.arctan2(np.linalg.norm(e[1:]), abs(e[0])))


def quat_from_to(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) wxyz of the shortest rotation turning the direction ``a`` (3,) onto that of ``v`` (3,).

    q ∝ (1 + â·v̂, â × v̂); for opposite directions half a turn about an axis perpendicular to ``a`` (the cross
    product of ``a`` with the base axis it is least aligned with); the identity when either vector is zero.
    """
    a, v = np.asarray(a, dtype=float), np.asarray(v, dtype=float)
    na, nv = float(np.linalg.norm(a)), float(np.linalg.norm(v))
    if na == 0 or nv == 0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    a, v = a / na, v / nv
    c = float(a @ v)
    if c < -1 + 1e-12:  # opposite: half a turn about a perpendicular axis
        axis = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
        return np.concatenate([[0.0], axis / np.linalg.norm(axis)])
    q = np.concatenate([[1.0 + c], np.cross(a, v)])
    return q / np.linalg.norm(q)
