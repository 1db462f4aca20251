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
inverse of ``Lambda^-1`` or of ``M``; every product goes into a buffer made once.
Torque limits are enforced by the motors' control range (MuJoCo clamps ``ctrl``);
:func:`clip_torque` reports the same clip. The caller supplies ``X = J M^-1`` (6, n)
(from ``mj_solveM``), so ``J M^-1 tau_0 = X tau_0`` needs no second solve.

The order of the floating-point operations is part of the behaviour: a zero
stiffness (kinesthetic mode) gives ``w^2 = 0`` computed as round-off (~1e-13 of
``|S|``), which ``sqrt`` turns into a damping of ~1e-7 that depends on the last
bit of every input, so a rearranged but equivalent formula (e.g. one ``dsygv``
for the whole generalised problem, 2x faster) moves recorded trajectories by
~1e-8 and the experiments' metrics beyond 1e-9. Speed-ups here keep the bits.

A singular or near-singular task inertia is refused by a conditioning test this module owns, not by
LAPACK's luck: for an exactly singular ``J M^-1 J^T`` dpotrf may fail or may succeed on a pivot that
rounding left positive, depending on the BLAS kernel. After the factorisation, with ``c_ii`` the diagonal
of ``C``, the law requires

    min_i c_ii >= MIN_PIVOT_RATIO * max_i c_ii,     MIN_PIVOT_RATIO = 1e-6,

i.e. it refuses any ``Lambda^-1`` whose condition number is at least ``(1 / MIN_PIVOT_RATIO)^2 = 1e12``
(``cond(A) >= (max c_ii / min c_ii)^2`` for a Cholesky factor). An exactly singular matrix leaves a pivot of
round-off size, a ratio of about ``sqrt(n eps) ~ 4e-8``, well under the bound on any kernel; the Panda in
every task scene stays at 0.09-0.14 (measured over the unplug, box, whiteboard and insert sessions).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from ilosa.errors import NumericalError

_dpotrf, _dtrtri, _dsyev = lapack.dpotrf, lapack.dtrtri, lapack.dsyev

MIN_PIVOT_RATIO = 1e-6
"""Smallest accepted ratio of the smallest to the largest diagonal entry of the Cholesky factor of
``J M^-1 J^T`` (module docstring): below it the task inertia is refused as singular."""


class CartesianImpedance:
    """Impedance law with preallocated buffers (call :meth:`torque` every step).

    Parameters
    ----------
    damping_ratio: modal damping ratio (1 = critical).
    """

    def __init__(self, damping_ratio: float = 1.0) -> None:
        self.zeta2 = 2.0 * float(damping_ratio)
        self._lam_inv = np.empty((6, 6))
        self._ctk = np.empty((6, 6))
        self._s = np.empty((6, 6))
        self._p = np.empty((6, 6))
        self._rhs = np.empty((2, 6))
        self._twist, self._xtau0 = self._rhs
        self._a = np.empty((2, 6))
        self._pv, self._pxtau0 = self._a
        self._wrench = np.empty(6)
        self._pg = np.empty(6)
        self._buffers = (self._lam_inv, self._ctk, self._s, self._p, self._rhs, self._twist, self._xtau0, self._a,
                         self._pv, self._pxtau0, self._wrench, self._pg)

    @property
    def twist_buffer(self) -> np.ndarray:
        """(6,) where a caller may compute the twist it then passes, saving one copy a step."""
        return self._twist

    def torque(
        self,
        jac: np.ndarray,
        x: np.ndarray,
        bias: np.ndarray,
        err: np.ndarray,
        twist: np.ndarray,
        k6: np.ndarray,
        d_extra: np.ndarray | None,
        tau0: np.ndarray,
    ) -> np.ndarray:
        """Joint torques (n,) [N m] for one control step, before torque limits.

        Parameters
        ----------
        jac: (6, n) TCP Jacobian, linear rows then angular rows, base frame.
        x: (6, n) ``J M^-1``.
        bias: (n,) gravity + Coriolis torques [N m].
        err: (6,) attractor minus TCP pose: position [m] then rotation vector [rad].
        twist: (6,) TCP velocity [m/s, rad/s].
        k6: (6,) diagonal stiffness [N/m x3, N m/rad x3].
        d_extra: (6,) extra diagonal damping [N s/m x3, N m s/rad x3] added to the
            modal one, or None.
        tau0: (n,) posture torque to project into the null space [N m].

        ``tau = J^T F + tau0 + bias`` with ``F`` from :meth:`wrench`.
        """
        tau = jac.T @ self.wrench(jac, x, err, twist, k6, d_extra, tau0)
        tau += tau0
        tau += bias
        return tau

    def wrench(
        self,
        jac: np.ndarray,
        x: np.ndarray,
        err: np.ndarray,
        twist: np.ndarray,
        k6: np.ndarray,
        d_extra: np.ndarray | None,
        tau0: np.ndarray,
    ) -> np.ndarray:
        """The task wrench ``F`` (6,) [N, N m] of ``tau = J^T F + tau0 + bias`` (arguments as :meth:`torque`).

        With ``P = C^-T V`` (so ``Lambda = P P^T`` and ``D = 2 zeta P W^1/2 P^T``) the
        damping and the null-space terms share one product with ``P^T``:
        ``F = K e - P (2 zeta W^1/2 P^T v + P^T J M^-1 tau0) - D_extra v``.
        The result is a buffer of this object, overwritten by the next call.
        """
        lam_inv_buf, ctk, s_buf, p_buf, rhs, twist_buf, xtau0, a, pv, pxtau0, wrench_buf, pg = self._buffers
        lam_inv = np.dot(x, jac.T, out=lam_inv_buf)
        c, info = _dpotrf(lam_inv, lower=1, clean=1)
        if info != 0:
            raise NumericalError(
                f"J M^-1 J^T is not positive definite (dpotrf info {info}): the arm is at a singularity")
        pivots = c.diagonal()
        lo, hi = pivots.min(), pivots.max()
        if not lo >= MIN_PIVOT_RATIO * hi:
            raise NumericalError(
                f"J M^-1 J^T is ill-conditioned: Cholesky pivot ratio {lo / hi:.3g} is under {MIN_PIVOT_RATIO:g} "
                f"(condition number over 1e12): the arm is at a singularity")
        cinv, _ = _dtrtri(c, lower=1)
        w2, vecs, info = _dsyev(np.dot(np.multiply(c.T, k6, out=ctk), c, out=s_buf))
        if info != 0:
            raise NumericalError(f"eigendecomposition of C^T K C failed (dsyev info {info})")
        p = np.dot(cinv.T, vecs, out=p_buf)
        if twist is not twist_buf:
            twist_buf[:] = twist
        np.dot(x, tau0, out=xtau0)
        np.dot(rhs, p, out=a)  # rows: P^T v, P^T J M^-1 tau0
        np.abs(w2, out=w2)  # eigenvalues of a PSD matrix; clears -0 and round-off
        np.sqrt(w2, out=w2)
        w2 *= self.zeta2
        w2 *= pv
        w2 += pxtau0
        wrench = np.multiply(k6, err, out=wrench_buf)
        wrench -= np.dot(p, w2, out=pg)
        if d_extra is not None:
            wrench -= d_extra * twist
        return wrench


def clip_torque(tau: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Copy of ``tau`` (n,) clipped to the symmetric ``limits`` (n,) [N m]."""
    return np.clip(tau, -limits, limits)


def critical_damping(lam: np.ndarray, k6: np.ndarray, zeta: float = 1.0) -> np.ndarray:
    """Reference (slow, explicit) critical damping matrix (6, 6).

    ``D = 2 zeta Lambda^1/2 (Lambda^-1/2 K Lambda^-1/2)^1/2 Lambda^1/2``, from ``Lambda`` (6, 6) and
    the diagonal stiffness ``k6`` (6,).

    Used by the tests as an independent check of the fast path.
    """
    w, v = np.linalg.eigh(lam)
    lam_half = (v * np.sqrt(w)) @ v.T
    lam_mhalf = (v / np.sqrt(w)) @ v.T
    m = lam_mhalf @ np.diag(k6) @ lam_mhalf
    w2, v2 = np.linalg.eigh(m)
    return 2 * zeta * lam_half @ ((v2 * np.sqrt(np.maximum(w2, 0))) @ v2.T) @ lam_half
