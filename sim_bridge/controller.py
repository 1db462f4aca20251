"""Cartesian impedance control law of a torque-controlled arm, in plain numpy.

    tau = J^T (K e - D v) + N^T tau_0 + b

with ``e`` (6,) the pose error (position [m], then rotation vector [rad]) of the
attractor relative to the TCP, ``v`` (6,) the TCP twist (v_d = 0 for a set-point
attractor), ``K = diag(k)`` (6,), ``b`` gravity plus Coriolis, and the
dynamically consistent null-space projector ``N^T = I - J^T Lambda J M^-1``
(Khatib 1987) applied to a joint-space posture torque ``tau_0``.

Damping is critical with respect to the task-space inertia
``Lambda = (J M^-1 J^T)^-1`` by modal decomposition (the "double
diagonalisation" of Albu-Schaeffer et al., ICRA 2003): with the Cholesky factor
``Lambda^-1 = C C^T`` (so ``Lambda = C^-T C^-1``) the generalised eigenproblem
``K phi = w^2 Lambda phi`` becomes the ordinary one of ``S = C^T K C``, and

    D = 2 zeta C^-T S^(1/2) C^-1,    S^(1/2) = V diag(sqrt(w^2)) V^T,

which decouples ``Lambda a + D v + K e = 0`` into critically damped modes
(zeta = 1). One 6x6 Cholesky, one triangular inverse and one 6x6 symmetric
eigendecomposition per step, called straight through LAPACK, with no explicit
inverse of ``Lambda^-1`` or of ``M``. The caller supplies ``X = J M^-1`` (6, n)
(from ``mj_solveM``), so ``J M^-1 tau_0 = X tau_0`` needs no second solve.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from ilosa.errors import NumericalError


class CartesianImpedance:
    """Impedance law with preallocated buffers for ``n`` joints (call :meth:`torque` every step).

    Parameters
    ----------
    torque_limits: (n_arm,) symmetric limits [N m] applied to the arm torques.
    damping_ratio: modal damping ratio (1 = critical).
    """

    def __init__(self, torque_limits: np.ndarray, damping_ratio: float = 1.0) -> None:
        self.limits = np.asarray(torque_limits, dtype=float).copy()
        self.neg_limits = -self.limits
        self.zeta2 = 2.0 * float(damping_ratio)
        self.lam_inv = np.empty((6, 6))
        self.saturated = False

    def torque(
        self,
        jac: np.ndarray,
        x: np.ndarray,
        bias: np.ndarray,
        err: np.ndarray,
        twist: np.ndarray,
        k6: np.ndarray,
        d_extra: np.ndarray,
        tau0: np.ndarray,
    ) -> np.ndarray:
        """Joint torques (n,) [N m] for one control step.

        Parameters
        ----------
        jac: (6, n) TCP Jacobian, linear rows then angular rows, base frame.
        x: (6, n) ``J M^-1``.
        bias: (n,) gravity + Coriolis torques [N m].
        err: (6,) attractor minus TCP pose: position [m] then rotation vector [rad].
        twist: (6,) TCP velocity [m/s, rad/s].
        k6: (6,) diagonal stiffness [N/m x3, N m/rad x3].
        d_extra: (6,) extra diagonal damping [N s/m x3, N m s/rad x3] added to the critical one.
        tau0: (n,) posture torque to project into the null space [N m].

        Returns the torques before the per-joint limits are applied; use :meth:`clip`.
        """
        lam_inv = np.dot(x, jac.T, out=self.lam_inv)
        c, info = lapack.dpotrf(lam_inv, lower=1, clean=1)
        if info != 0:
            raise NumericalError(
                f"J M^-1 J^T is not positive definite (dpotrf info {info}): the arm is at a singularity")
        cinv, info = lapack.dtrtri(c, lower=1)
        if info != 0:
            raise NumericalError(f"triangular inverse failed (dtrtri info {info})")
        s = (c.T * k6) @ c
        w2, vecs, info = lapack.dsyev(s)
        if info != 0:
            raise NumericalError(f"eigendecomposition of C^T K C failed (dsyev info {info})")
        np.maximum(w2, 0.0, out=w2)
        # D v = 2 zeta C^-T V sqrt(w2) V^T C^-1 v
        u = vecs.T @ (cinv @ twist)
        u *= np.sqrt(w2)
        damp = self.zeta2 * (cinv.T @ (vecs @ u))
        wrench = k6 * err - damp - d_extra * twist
        # null space: tau0 - J^T Lambda J M^-1 tau0, Lambda = C^-T C^-1
        ln = cinv.T @ (cinv @ (x @ tau0))
        return jac.T @ (wrench - ln) + tau0 + bias

    def clip(self, tau: np.ndarray) -> np.ndarray:
        """Apply the torque limits in place; sets :attr:`saturated`; returns ``tau``."""
        np.minimum(tau, self.limits, out=tau)
        np.maximum(tau, self.neg_limits, out=tau)
        self.saturated = bool(np.any(np.abs(tau) >= self.limits))
        return tau


def critical_damping(lam: np.ndarray, k6: np.ndarray, zeta: float = 1.0) -> np.ndarray:
    """Reference (slow, explicit) critical damping matrix (6, 6): ``2 zeta Lambda^1/2 (Lambda^-1/2 K Lambda^-1/2)^1/2 Lambda^1/2``.

    Used by the tests as an independent check of the fast path.
    """
    w, v = np.linalg.eigh(lam)
    lam_half = (v * np.sqrt(w)) @ v.T
    lam_mhalf = (v / np.sqrt(w)) @ v.T
    m = lam_mhalf @ np.diag(k6) @ lam_mhalf
    w2, v2 = np.linalg.eigh(m)
    return 2 * zeta * lam_half @ ((v2 * np.sqrt(np.maximum(w2, 0))) @ v2.T) @ lam_half
