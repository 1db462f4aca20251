"""Cartesian impedance control law of a torque-controlled arm, one compiled kernel a step.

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
(zeta = 1). With ``P = C^-T V`` (so ``Lambda = P P^T``) the damping and the null-space
terms share one product with ``P^T``:

    F = K e - P (2 zeta W^1/2 P^T v + P^T J M^-1 tau_0) - D_extra v.

The caller supplies ``X = J M^-1`` (6, n) (from ``mj_solveM``), so ``J M^-1 tau_0 = X tau_0``
needs no second solve. Torque limits are enforced by the motors' control range (MuJoCo clamps
``ctrl``); :func:`clip_torque` reports the same clip.

All the arithmetic of a step runs in one function compiled by numba (``cache=True``: compiled
once per machine into ``__pycache__``, loaded from there by every later process): the 6x6
Cholesky factor, its triangular inverse and a cyclic Jacobi eigendecomposition of ``S``
(:func:`_jacobi`) are written out as loops over fixed-size arrays, instead of ~20 numpy and
LAPACK calls of about a microsecond of Python overhead each (``python -m sim_bridge.bench``).
Jacobi converges quadratically and is accurate to round-off of ``|S|`` in every eigenvalue; an
eigenvalue under ``36 eps max|w^2|`` (dsyev's backward-error bound, ``p(n) = 36`` for n = 6) is a
zero stiffness seen through round-off and is set to zero, so a zero stiffness (kinesthetic mode)
gets exactly no modal damping in that direction instead of a ~1e-7 N s/m that depended on the
last bit of every input.

A singular or near-singular task inertia is refused by a conditioning test this module owns. The
factorisation refuses a pivot that is not positive; after it, with ``c_ii`` the diagonal of ``C``,
the law requires

    min_i c_ii >= MIN_PIVOT_RATIO * max_i c_ii,     MIN_PIVOT_RATIO = 1e-6,

i.e. it refuses any ``Lambda^-1`` whose condition number is at least ``(1 / MIN_PIVOT_RATIO)^2 = 1e12``
(``cond(A) >= (max c_ii / min c_ii)^2`` for a Cholesky factor). An exactly singular matrix leaves a pivot of
round-off size, a ratio of about ``sqrt(n eps) ~ 4e-8``, well under the bound; the Panda in
every task scene stays at 0.09-0.14 (measured over the unplug, box, whiteboard and insert sessions).
"""

from __future__ import annotations

import numba
import numpy as np

from ilosa.errors import NumericalError

WARM_STEPS = 1000.0
"""Calls after which the eigendecomposition starts again from the identity (warm starts in between)."""

MIN_PIVOT_RATIO = 1e-6
"""Smallest accepted ratio of the smallest to the largest diagonal entry of the Cholesky factor of
``J M^-1 J^T`` (module docstring): below it the task inertia is refused as singular."""

JACOBI_SWEEPS = 30
"""Most cyclic Jacobi sweeps of the 6x6 eigenproblem (it converges in 4-6 from any start)."""

_EPS = float(np.finfo(float).eps)
_ZERO_MODE = 36.0 * _EPS
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}

# status a kernel returns: 0 fine; -(j + 1): pivot j of the factor not positive; 2: Jacobi did not converge;
# in (0, MIN_PIVOT_RATIO): the pivot ratio that was refused
_NOT_CONVERGED = 2.0


@numba.njit(**_JIT)
def _jacobi(a: np.ndarray, w: np.ndarray, v: np.ndarray, warm: bool) -> bool:
    """Cyclic Jacobi: ``a`` (6, 6) symmetric = ``v diag(w) v^T``; False if not converged.

    Rotations update the upper triangle of ``a`` only (overwritten; the lower one is not read) and the
    columns of ``v``: ``a <- J^T a J``, ``v <- v J`` with ``J`` the plane rotation that zeroes ``a_pq``,
    ``t = tan phi`` the smaller root of ``t^2 + 2 theta t - 1 = 0``, ``theta = (a_qq - a_pp) / (2 a_pq)``.
    Stops when the off-diagonal part's squared Frobenius norm is at most ``eps^2`` of the diagonal's.
    """
    if not warm:  # else v holds the rotation a was already turned by
        for i in range(6):
            for j in range(6):
                v[i, j] = 0.0
            v[i, i] = 1.0
    for _ in range(JACOBI_SWEEPS):
        off = 0.0
        diag = 0.0
        for i in range(6):
            diag += a[i, i] * a[i, i]
            for j in range(i + 1, 6):
                off += a[i, j] * a[i, j]
        if off <= _EPS * _EPS * diag:
            for i in range(6):
                w[i] = a[i, i]
            return True
        for p in range(5):
            for q in range(p + 1, 6):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                tau = s / (1.0 + c)
                a[p, p] -= t * apq
                a[q, q] += t * apq
                a[p, q] = 0.0
                for k in range(p):  # a[k, p], a[k, q]
                    g, h = a[k, p], a[k, q]
                    a[k, p] = g - s * (h + g * tau)
                    a[k, q] = h + s * (g - h * tau)
                for k in range(p + 1, q):  # a[p, k], a[k, q]
                    g, h = a[p, k], a[k, q]
                    a[p, k] = g - s * (h + g * tau)
                    a[k, q] = h + s * (g - h * tau)
                for k in range(q + 1, 6):  # a[p, k], a[q, k]
                    g, h = a[p, k], a[q, k]
                    a[p, k] = g - s * (h + g * tau)
                    a[q, k] = h + s * (g - h * tau)
                for k in range(6):
                    g, h = v[k, p], v[k, q]
                    v[k, p] = g - s * (h + g * tau)
                    v[k, q] = h + s * (g - h * tau)
    return False


WORKSPACE = 5 * 36 + 3 * 6 + 36 + 1
"""Length of the scratch vector of :func:`_wrench` (its 6x6 and 6-vector intermediates, made once by the caller
instead of eight heap allocations a step)."""


@numba.njit(**_JIT)
def _wrench(jac, x, err, twist, k6, d_extra, has_extra, tau0, zeta2, out, ws):
    """The task wrench ``F`` (6,) into ``out`` (module docstring); returns the status (0: fine).

    jac, x (6, n); err, twist, k6, d_extra (6,); has_extra: subtract ``d_extra * twist``; tau0 (n,);
    zeta2 = 2 zeta; ws (:data:`WORKSPACE`,) scratch, overwritten.
    """
    n = jac.shape[1]
    for i in range(72):
        ws[i] = 0.0
    c = ws[0:36].reshape(6, 6)
    for j in range(6):  # Cholesky factor C of X J^T (lower triangle: rows of X against rows of J)
        s = 0.0
        for k in range(n):
            s += x[j, k] * jac[j, k]
        for k in range(j):
            s -= c[j, k] * c[j, k]
        if not s > 0.0:
            return -(j + 1.0)
        cjj = np.sqrt(s)
        c[j, j] = cjj
        for i in range(j + 1, 6):
            s = 0.0
            for k in range(n):
                s += x[i, k] * jac[j, k]
            for k in range(j):
                s -= c[i, k] * c[j, k]
            c[i, j] = s / cjj
    lo = c[0, 0]
    hi = c[0, 0]
    for i in range(1, 6):
        lo = min(lo, c[i, i])
        hi = max(hi, c[i, i])
    if not lo >= MIN_PIVOT_RATIO * hi:
        return lo / hi
    ci = ws[36:72].reshape(6, 6)  # C^-1, lower
    for j in range(6):
        ci[j, j] = 1.0 / c[j, j]
        for i in range(j + 1, 6):
            s = 0.0
            for k in range(j, i):
                s += c[i, k] * ci[k, j]
            ci[i, j] = -s / c[i, i]
    sm = ws[72:108].reshape(6, 6)  # S = C^T K C
    for i in range(6):
        for j in range(i + 1):
            s = 0.0
            for k in range(i, 6):
                s += c[k, i] * k6[k] * c[k, j]
            sm[i, j] = s
            sm[j, i] = s
    w = ws[180:186]
    v = ws[108:144].reshape(6, 6)
    vp = ws[198:234].reshape(6, 6)
    age = ws[234]
    warm = 0.0 < age < WARM_STEPS
    if warm:  # S turned by the last step's eigenvectors: nearly diagonal, so Jacobi needs 2-3 sweeps, not 5-6
        t = ws[144:180].reshape(6, 6)
        for i in range(6):
            for j in range(6):
                s = 0.0
                for k in range(6):
                    s += sm[i, k] * vp[k, j]
                t[i, j] = s
        for i in range(6):
            for j in range(i, 6):
                s = 0.0
                for k in range(6):
                    s += vp[k, i] * t[k, j]
                sm[i, j] = s
                v[i, j] = vp[i, j]
                v[j, i] = vp[j, i]
    if not _jacobi(sm, w, v, warm):
        return _NOT_CONVERGED
    for i in range(6):
        for j in range(6):
            vp[i, j] = v[i, j]
    ws[234] = age + 1.0 if warm else 1.0
    wmax = 0.0
    for j in range(6):
        w[j] = abs(w[j])  # eigenvalues of a PSD matrix; clears -0 and round-off
        wmax = max(wmax, w[j])
    p = ws[144:180].reshape(6, 6)  # P = C^-T V
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(i, 6):
                s += ci[k, i] * v[k, j]
            p[i, j] = s
    xt = ws[186:192]  # X tau0
    for i in range(6):
        s = 0.0
        for k in range(n):
            s += x[i, k] * tau0[k]
        xt[i] = s
    g = ws[192:198]  # 2 zeta W^1/2 P^T v + P^T X tau0
    for j in range(6):
        pv = 0.0
        pt = 0.0
        for i in range(6):
            pv += p[i, j] * twist[i]
            pt += p[i, j] * xt[i]
        wj = w[j] if w[j] > _ZERO_MODE * wmax else 0.0
        g[j] = zeta2 * np.sqrt(wj) * pv + pt
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += p[i, j] * g[j]
        f = k6[i] * err[i] - s
        if has_extra:
            f -= d_extra[i] * twist[i]
        out[i] = f
    return 0.0


def raise_for(status: float) -> None:
    """Raise the :class:`NumericalError` a kernel's non-zero ``status`` stands for."""
    if status < 0:
        raise NumericalError(f"J M^-1 J^T is not positive definite (Cholesky pivot {int(-status)} of 6 is not "
                             "positive): the arm is at a singularity")
    if status == _NOT_CONVERGED:
        raise NumericalError(f"eigendecomposition of C^T K C did not converge in {JACOBI_SWEEPS} Jacobi sweeps")
    raise NumericalError(f"J M^-1 J^T is ill-conditioned: Cholesky pivot ratio {status:.3g} is under "
                         f"{MIN_PIVOT_RATIO:g} (condition number over 1e12): the arm is at a singularity")


class CartesianImpedance:
    """Impedance law with a preallocated result (call :meth:`torque` every step).

    Parameters
    ----------
    damping_ratio: modal damping ratio (1 = critical).
    """

    def __init__(self, damping_ratio: float = 1.0) -> None:
        self.zeta2 = 2.0 * float(damping_ratio)
        self._wrench = np.empty(6)
        self._no_extra = np.zeros(6)
        self._ws = np.empty(WORKSPACE)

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

        The result is a buffer of this object, overwritten by the next call.
        """
        f64 = np.float64
        extra = d_extra is not None
        self._ws[234] = 0.0  # always a cold start (no warm start across calls of this object)
        status = _wrench(np.ascontiguousarray(jac, f64), np.ascontiguousarray(x, f64),
                         np.ascontiguousarray(err, f64), np.ascontiguousarray(twist, f64),
                         np.ascontiguousarray(k6, f64),
                         np.ascontiguousarray(d_extra, f64) if extra else self._no_extra, extra,
                         np.ascontiguousarray(tau0, f64), self.zeta2, self._wrench, self._ws)
        if status:
            raise_for(status)
        return self._wrench


GAINS = 28
"""Length of the per-command gains vector of :func:`control_step` (see :func:`pack_gains`)."""


def pack_gains(attractor, nullspace_q, k6, d_extra, kn: float, dn: float, max_dist: float,
               zeta2: float) -> np.ndarray:
    """The per-command constants of :func:`control_step` in one (28,) vector.

    attractor (3,) [m]; nullspace_q (7,) [rad]; k6 (6,); d_extra (6,) or None; kn [N m/rad], dn [N m s/rad]
    posture stiffness and damping; max_dist [m] the clamp of the position error; zeta2 = 2 zeta.
    """
    g = np.zeros(GAINS)
    g[0:3] = attractor
    g[3:10] = nullspace_q
    g[10:16] = k6
    if d_extra is not None:
        g[16:22] = d_extra
        g[22] = 1.0
    g[23], g[24], g[25], g[26] = kn, dn, max_dist, zeta2
    return g


@numba.njit(**_JIT)
def control_step(jac, x, err, twist, wrench, tau0, tau, jtf, gains, idx, qpos, qvel, bias, ctrl, pos, ws):
    """One step of the law for the 7 arm joints of a MuJoCo model; returns the status (0: fine).

    Reads jac, x (6, nv) (``mj_jacSite``, ``mj_solveM``), ``err[3:]`` (the rotation error, written by the
    caller with ``mju_subQuat``/``mju_rotVecQuat``), qpos, qvel, bias (``qfrc_bias``) and the TCP position
    pos (3,) [m]; ``gains`` from :func:`pack_gains`; ``idx`` (3, 7) int64: the arm's qpos, dof and actuator
    addresses. Writes ``err[:3] = attractor - pos`` clamped to ``max_dist`` in norm, ``twist = J qvel``,
    the posture torque ``tau0 = K_n (q_n - q) - D_n dq`` (nv,) on the arm's dofs, the ``wrench`` (6,),
    ``jtf = J^T F`` (nv,), and ``tau = J^T F + tau0 + bias`` on the arm (7,), also into ``ctrl``; ws
    (:data:`WORKSPACE`,) the law's scratch.
    """
    nv = jac.shape[1]
    for i in range(6):
        s = 0.0
        for k in range(nv):
            s += jac[i, k] * qvel[k]
        twist[i] = s
    for i in range(3):
        err[i] = gains[i] - pos[i]
    dist = np.sqrt(err[0] * err[0] + err[1] * err[1] + err[2] * err[2])
    max_dist = gains[25]
    if dist > max_dist:
        r = max_dist / dist
        for i in range(3):
            err[i] *= r
    kn = gains[23]
    dn = gains[24]
    for j in range(7):
        d = idx[1, j]
        tau0[d] = (gains[3 + j] - qpos[idx[0, j]]) * kn - qvel[d] * dn
    status = _wrench(jac, x, err, twist, gains[10:16], gains[16:22], gains[22] != 0.0, tau0, gains[26], wrench,
                     ws)
    if status != 0.0:
        return status
    for k in range(nv):
        s = 0.0
        for i in range(6):
            s += jac[i, k] * wrench[i]
        jtf[k] = s
    for j in range(7):
        d = idx[1, j]
        t = jtf[d] + tau0[d] + bias[d]
        tau[j] = t
        ctrl[idx[2, j]] = t
    return 0.0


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
