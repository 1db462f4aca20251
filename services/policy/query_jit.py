"""The numba-compiled arithmetic of :mod:`services.policy.query_kernel` (imported by it at the first prepare, so that
a process that never queries a policy with it, e.g. a policy server that is never told to execute, does not
pay numba's import, ~0.35 s of CPU, nor the load of the cached machine code, ~0.35 s).

Maths, accuracy and layout: see :mod:`services.policy.query_kernel`.
"""


from __future__ import annotations

import math

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}

_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # fdlibm's split of ln 2: the high part has 21 trailing zero bits
_LN2_LO = 1.90821492927058770002e-10
_SHIFTER = 6755399441055744.0  # 1.5·2⁵²: adding it rounds a double of magnitude < 2⁵¹ to an integer
_SHIFTER_BITS = 0x4338000000000000  # its bit pattern; the bits of SHIFTER + k are SHIFTER_BITS + k
_EXP_MIN = -708.0  # below: exp < 3.4e-308, returned as 0 (2^k would leave the normal range)

# offsets in the parameter vector P (prepare): scalars, then three 3-vectors, then q̄ (7,)
S2, SMAX, USE_STAB, FMAX, KMEAN, KMIN, KMAX, LIM, THETA, ATT_ONLY, KNS, HAS_NS = range(12)
ORIGIN, LS, INV_L2, GAIN, QMEAN = 12, 15, 18, 21, 24
N_PARAMS = 31
# the output vector (_query): attractor, Δx, K, variance, f_stable, q_ns, k_ns
_OUT = 21


@numba.njit(**_JIT)
def exp_nonpositive(e: np.ndarray) -> None:
    """e ← exp(e) in place for e (n,) ≤ 0 (module docstring); entries below −708 become 0.

    Three loops of plain element-wise arithmetic, so that LLVM vectorises each: k = round(e log₂e) by the
    shifter 1.5·2⁵², whose low mantissa bits then hold k as an integer; then 2^k = (k + 1023) << 52 in
    integer lanes (AVX2 has no double → int64 conversion).
    """
    n = e.shape[0]
    t = np.empty(n)
    for i in range(n):
        v = max(e[i], _EXP_MIN)
        ti = v * _LOG2E + _SHIFTER
        k = ti - _SHIFTER
        r = (v - k * _LN2_HI) - k * _LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        e[i] = p if e[i] >= _EXP_MIN else 0.0
        t[i] = ti
    bits = t.view(np.int64)
    for i in range(n):
        bits[i] = (bits[i] - _SHIFTER_BITS + 1023) << 52
    scale = bits.view(np.float64)
    for i in range(n):
        e[i] *= scale[i]


@numba.njit(**_JIT)
def query(x: np.ndarray, P: np.ndarray, XsT: np.ndarray, Xs_h: np.ndarray, A: np.ndarray, pivots: np.ndarray,
           Tt: np.ndarray, Tc: np.ndarray, M: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """The query at x (3,) as one vector (_OUT,): attractor, Δx, K, variance, f_stable, q_ns, k_ns.

    P: parameters (prepare); XsT (3, n) scaled inputs, Xs_h (n,), A = α (n, d), pivots (r,), Tt = Tᵀ and Tc = T
    (r, r), M (r, r) symmetric, Z (r, 3) [m]; every array C-ordered. Every inner loop runs from index 0 over
    contiguous memory with no reduction (axpy form), so that LLVM vectorises it without reassociating a sum.
    """
    n, d, r = XsT.shape[1], A.shape[1], pivots.shape[0]
    s2 = P[S2]
    xs0 = (x[0] - P[ORIGIN]) / P[LS]
    xs1 = (x[1] - P[ORIGIN + 1]) / P[LS + 1]
    xs2 = (x[2] - P[ORIGIN + 2]) / P[LS + 2]
    h = -0.5 * (xs0 * xs0 + xs1 * xs1 + xs2 * xs2)
    k = np.empty(n)
    X0, X1, X2 = XsT[0], XsT[1], XsT[2]
    for j in range(n):
        k[j] = min(Xs_h[j] + h + (X0[j] * xs0 + X1[j] * xs1 + X2[j] * xs2), 0.0)
    exp_nonpositive(k)
    for j in range(n):
        k[j] *= s2
    mean = np.zeros(d)
    for j in range(n):
        kj = k[j]
        Aj = A[j]
        for c in range(d):
            mean[c] += kj * Aj[c]
    # low-rank variance: ψ = T k_Z, Mψ, q = ψᵀMψ, u = Tᵀ Mψ, w = k_Z ∘ u
    kz = np.empty(r)
    for j in range(r):
        kz[j] = k[pivots[j]]
    psi = np.zeros(r)
    for j in range(r):  # ψ[j:] += T[j:, j] k_Z,j  (row j of Tᵀ)
        a = kz[j]
        row = Tt[j, j:]
        ps = psi[j:]
        for i in range(r - j):
            ps[i] += row[i] * a
    mpsi = np.zeros(r)
    for j in range(r):  # Mψ += M[j, :] ψ_j  (M symmetric)
        a = psi[j]
        row = M[j]
        for i in range(r):
            mpsi[i] += row[i] * a
    q = 0.0
    for i in range(r):
        q += psi[i] * mpsi[i]
    u = np.zeros(r)
    for j in range(r):  # u[:j+1] += T[j, :j+1] (Mψ)_j
        a = mpsi[j]
        row = Tc[j, :j + 1]
        for i in range(j + 1):
            u[i] += row[i] * a
    ws = wz0 = wz1 = wz2 = 0.0
    for j in range(r):
        w = kz[j] * u[j]
        ws += w
        wz0 += w * Z[j, 0]
        wz1 += w * Z[j, 1]
        wz2 += w * Z[j, 2]
    out = np.empty(_OUT)
    variance = min(max(1.0 - q / s2, 0.0), 1.0)
    ratio = (P[SMAX] - q) / P[SMAX]
    g = (2.0 * (ws * x[0] - wz0) * P[INV_L2], 2.0 * (ws * x[1] - wz1) * P[INV_L2 + 1],
         2.0 * (ws * x[2] - wz2) * P[INV_L2 + 2])
    f0 = f1 = f2 = 0.0
    if P[USE_STAB] != 0.0:  # ilosa.modulation.stabilising_force_floats
        f0, f1, f2 = -P[GAIN] * g[0], -P[GAIN + 1] * g[1], -P[GAIN + 2] * g[2]
        norm = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        fmax = P[FMAX]
        if norm > fmax:
            s = fmax / norm
            f0, f1, f2 = f0 * s, f1 * s, f2 * s
    out[10], out[11], out[12] = f0, f1, f2
    # ilosa.modulation.modulate_floats
    k_min, k_max, lim, k_mean = P[KMIN], P[KMAX], P[LIM], P[KMEAN]
    rr = min(max(ratio, 0.0), 1.0)
    factor = (1.0 - rr) / (1.0 - P[THETA]) if rr > P[THETA] else 1.0
    attractor_only = P[ATT_ONLY] != 0.0
    cap = k_max * lim / k_mean if attractor_only and k_mean > 0 else 0.0
    for i in range(3):
        dd = mean[i]
        kk = k_mean + mean[3 + i]
        fs = out[10 + i]
        if attractor_only:
            kk = k_mean
            if kk > 0:
                dd = min(max(dd + fs / kk, -cap), cap)
        else:
            kk = min(max(kk, k_min), k_max)
            f = kk * dd + fs
            if kk > 0 and abs(f) <= kk * lim:
                dd = f / kk
            else:
                dd = math.copysign(lim, f) if f != 0 else 0.0
                kk = min(abs(f) / lim, k_max)
        out[i] = x[i] + dd
        out[3 + i] = dd
        out[6 + i] = kk * factor
    out[9] = variance
    if P[HAS_NS] != 0.0:
        for i in range(7):
            out[13 + i] = P[QMEAN + i] + mean[6 + i]
    else:
        for i in range(7):
            out[13 + i] = 0.0
    out[20] = P[KNS] * (1.0 - variance)
    return out
