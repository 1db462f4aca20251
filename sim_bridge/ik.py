"""Inverse kinematics for the start configuration of a scene (damped least squares).

Solves ``FK(q) = (p*, R*)`` for the end-effector site on a scratch ``MjData``, with
a secondary task pulling the joints toward a rest posture (the "ready" pose) in
the Jacobian's null space, and the joints clipped inside their limits.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ilosa.orientation import quat_error

from .errors import SceneError


def solve_ik(
    model: mujoco.MjModel,
    site: int,
    qpos_adr: np.ndarray,
    dof_adr: np.ndarray,
    target_pos: np.ndarray,
    target_quat: np.ndarray,
    q_rest: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    *,
    qpos0: np.ndarray | None = None,
    tol: float = 1e-10,
    max_iter: int = 500,
    damping: float = 1e-4,
    rest_gain: float = 0.1,
) -> np.ndarray:
    """Joint angles (7,) [rad] putting the site at ``target_pos`` (3,) [m] with ``target_quat`` (4,) wxyz.

    Raises :class:`SceneError` if the pose is not reached to 1e-6 m / 1e-6 rad.
    ``qpos0`` (nq,) fixes the other coordinates of the model (objects).
    """
    data = mujoco.MjData(model)
    if qpos0 is not None:
        data.qpos[:] = qpos0
    margin = 0.02
    lo, hi = q_lower + margin, q_upper - margin
    q = np.clip(np.asarray(q_rest, dtype=float).copy(), lo, hi)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    quat = np.zeros(4)
    err = np.full(6, np.inf)
    for it in range(max_iter):
        polish = it >= max_iter // 2 or np.max(np.abs(err)) < 1e-5
        data.qpos[qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err[:3] = target_pos - data.site_xpos[site]
        mujoco.mju_mat2Quat(quat, data.site_xmat[site])
        err[3:] = quat_error(target_quat, quat)
        if np.max(np.abs(err)) < tol:
            break
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        jac = np.vstack([jacp[:, dof_adr], jacr[:, dof_adr]])
        jjt = jac @ jac.T + damping * np.eye(6)
        step = jac.T @ np.linalg.solve(jjt, err)
        pinv_j = jac.T @ np.linalg.solve(jjt, jac)
        if not polish:  # posture pull only until close, then plain Gauss-Newton to converge
            step += (np.eye(7) - pinv_j) @ (rest_gain * (q_rest - q))
        q = np.clip(q + step, lo, hi)
    if np.max(np.abs(err[:3])) > 1e-6 or np.max(np.abs(err[3:])) > 1e-6:
        raise SceneError(
            f"start pose {np.round(target_pos, 4).tolist()} is out of reach (residual {np.abs(err).max():.2e}); "
            "move the scene closer to the robot")
    return q
