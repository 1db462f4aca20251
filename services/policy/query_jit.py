"""The numba-compiled arithmetic of :mod:`services.policy.query_kernel` (imported by it at the first prepare, so that
a process that never queries a policy with it, e.g. a policy server that is never told to execute, does not
pay numba's import, ~0.35 s of CPU, nor the load of the cached machine code, ~0.35 s).

Maths, accuracy and layout: see :mod:`services.policy.query_kernel`.
"""


from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}

_LN2_HI = 6.93147180369123816490e-01  # fdlibm's split of ln 2: the high part has 21 trailing zero bits
_LN2_LO = 1.90821492927058770002e-10
_LN2_64_HI, _LN2_64_LO = _LN2_HI / 64, _LN2_LO / 64  # exact (a power of two); k·hi is exact for |k| < 2²¹
_INV_LN2_64 = 64.0 / math.log(2.0)
_SHIFTER = 6755399441055744.0  # 1.5·2⁵²: adding it rounds a double of magnitude < 2⁵¹ to an integer
_SHIFTER_BITS = 0x4338000000000000  # its bit pattern; the bits of SHIFTER + k are SHIFTER_BITS + k
_EXP_MIN = -708.0  # below: exp < 3.4e-308, returned as 0 (2^⌊k/64⌋ would leave the normal range)


def _exp2_table() -> np.ndarray:
    """2^(j/64) for j = 0..63, each the double nearest the value computed to 50 digits (decimal: float() of a
    Decimal rounds correctly)."""
    with localcontext() as ctx:
        ctx.prec = 50
        return np.array([float(Decimal(2) ** (Decimal(j) / Decimal(64))) for j in range(64)])


_EXP2_TABLE = _exp2_table()  # a constant of the compiled code (numba freezes global arrays)

# offsets in the parameter vector P (prepare): scalars, then three 3-vectors, then q̄ (7,)
S2, SMAX, USE_STAB, FMAX, KMEAN, KMIN, KMAX, LIM, THETA, ATT_ONLY, KNS, HAS_NS = range(12)
ORIGIN, LS, INV_L2, GAIN, QMEAN = 12, 15, 18, 21, 24
N_PARAMS = 31
# the output vector (query): attractor, Δx, K, variance, f_stable, q_ns, k_ns
OUT = 21


@numba.njit(**_JIT)
def exp_nonpositive(e: np.ndarray) -> None:
    """e ← exp(e) in place for e (n,) ≤ 0 (module docstring); entries below −708 become 0.

    Table-driven: k = round(e · 64/ln 2) by the shifter 1.5·2⁵², whose low mantissa bits then hold k as an
    integer; r = e − k ln2/64 (ln 2/64 in two parts, k·hi exact), |r| ≤ ln2/128; then exp(e) = 2^⌊k/64⌋ ·
    t_j (1 + p(r)) with j = k mod 64, t_j = 2^(j/64) rounded to nearest, and p(r) = exp(r) − 1 by its Taylor
    polynomial of degree 6 (truncation r⁷/7! < 3e-20) in Horner's form, added as t_j + t_j p so that only t_j's
    rounding and the last addition count: relative error ≤ 2.3e-16 against libm over [−708, 0] (tests).
    Three loops of plain element-wise arithmetic, so that LLVM vectorises each; 2^⌊k/64⌋ is built from its
    bits in integer lanes (AVX2 has no double → int64 conversion).
    """
    n = e.shape[0]
    t = np.empty(n)
    for i in range(n):
        v = max(e[i], _EXP_MIN)
        ti = v * _INV_LN2_64 + _SHIFTER
        k = ti - _SHIFTER
        r = (v - k * _LN2_64_HI) - k * _LN2_64_LO
        p = 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = (p * r) * r + r
        e[i] = p if e[i] >= _EXP_MIN else -1.0  # −1: t_j (1 − 1) = 0
        t[i] = ti
    bits = t.view(np.int64)
    index = np.empty(n, dtype=np.int64)
    for i in range(n):
        k = bits[i] - _SHIFTER_BITS
        index[i] = k & 63
        bits[i] = ((k >> 6) + 1023) << 52
    scale = bits.view(np.float64)
    for i in range(n):
        tj = _EXP2_TABLE[index[i]]
        e[i] = (tj + tj * e[i]) * scale[i]


def packed_offset(j: int, r: int) -> int:
    """Index in a packed upper-triangular (r, r) array (rows j, columns j..r−1, one after the other) of (j, j)."""
    return j * r - (j * (j - 1)) // 2


packed_offset_jit = numba.njit(**_JIT)(packed_offset)


@numba.njit(**_JIT)
def variance_factor(M: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Nᵀ packed by rows (r(r+1)/2,) for N = Uᵀ T, where M = U Uᵀ with U upper triangular.

    M (r, r) symmetric positive semi-definite, T (r, r) lower triangular, both C-ordered. Then N is lower
    triangular (a product of two lower ones) and NᵀN = Tᵀ M T, so q = ψᵀMψ = |N k_Z|² and Tᵀ M ψ = Nᵀ N k_Z:
    the variance reads one triangle (r²/2 doubles) instead of T twice and M (2r²). N is formed from the
    factors, never from Tᵀ M T, whose cancellation costs about cond(L_Z)² digits (ilosa.lowrank).

    U by the reversed Cholesky factorisation (columns r−1 down to 0, right-looking, the update of the leading
    block as axpy over its rows); a pivot ≤ 0, or under 1e-15 of M's largest diagonal entry (M semi-definite to
    round-off), leaves its column zero, which drops a direction whose share of q is at round-off. Then
    Nᵀ[j, i] = Σ_{k=j..i} T[k, j] U[k, i], as axpy over rows of U. O(r³/2) multiply-adds: 0.75 ms at r = 209,
    2.0 ms at r = 303 on this machine, once per factor (an append), not per query.
    """
    r = M.shape[0]
    A = M.copy()  # its upper triangle is updated; the strict lower one is never read
    U = np.zeros((r, r))
    col = np.empty(r)
    tiny = 0.0
    for j in range(r):
        tiny = max(tiny, M[j, j])
    tiny *= 1e-15
    for j in range(r - 1, -1, -1):
        d = A[j, j]
        if d <= tiny:
            continue
        d = math.sqrt(d)
        U[j, j] = d
        for i in range(j):
            col[i] = A[i, j] / d
            U[i, j] = col[i]
        for i in range(j):  # A[i, i:j] −= U[i, j] U[i:j, j]  (the leading block's upper triangle, row by row)
            a = col[i]
            row = A[i, i:j]
            c = col[i:j]
            for m in range(j - i):
                row[m] -= a * c[m]
    Np = np.zeros(r * (r + 1) // 2)
    for j in range(r):
        o = packed_offset_jit(j, r)
        for k in range(j, r):  # Nᵀ[j, k:] += T[k, j] U[k, k:]
            t = T[k, j]
            if t == 0.0:
                continue
            row = U[k, k:]
            out = Np[o + (k - j):o + (r - j)]
            for i in range(r - k):
                out[i] += t * row[i]
    return Np


@numba.njit(**_JIT, fastmath={"reassoc"})
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """Σ a_i b_i over (m,) arrays, the sum reassociated into vector lanes (the one fast-math flag, ``reassoc``:
    no contraction into FMA, no change to NaN or infinity rules). Its order is then the vectoriser's: the same
    on every run of one machine's compiled code, and the last bits may differ on a CPU of another vector
    width. Kept in this small function, so that the flag never reaches the exponential's exact steps (numba
    compiles a callee with its own flags, and they stay on its instructions when it is inlined)."""
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@numba.njit(**_JIT, fastmath={"reassoc"})
def _dot4(a0: np.ndarray, a1: np.ndarray, a2: np.ndarray, a3: np.ndarray, b: np.ndarray) -> tuple:
    """(a0 · b, a1 · b, a2 · b, a3 · b) over (m,) arrays in one pass over b, each sum as in :func:`_dot`."""
    s0 = s1 = s2 = s3 = 0.0
    for i in range(b.shape[0]):
        bi = b[i]
        s0 += a0[i] * bi
        s1 += a1[i] * bi
        s2 += a2[i] * bi
        s3 += a3[i] * bi
    return s0, s1, s2, s3


@numba.njit(**_JIT)
def _lower_times(Np: np.ndarray, kz: np.ndarray, v: np.ndarray) -> None:
    """v ← N k_Z for the packed Nᵀ (rows of Nᵀ are columns of N): v[j:] += Nᵀ[j, j:] k_Z,j, four columns a pass
    (each v_i summed in index order j, no reassociation; one load and store of v per four columns)."""
    r = kz.shape[0]
    for i in range(r):
        v[i] = 0.0
    j = 0
    while j + 3 < r:
        a0, a1, a2, a3 = kz[j], kz[j + 1], kz[j + 2], kz[j + 3]
        o0, o1 = packed_offset_jit(j, r), packed_offset_jit(j + 1, r)
        o2, o3 = packed_offset_jit(j + 2, r), packed_offset_jit(j + 3, r)
        v[j] += Np[o0] * a0
        v[j + 1] += Np[o0 + 1] * a0 + Np[o1] * a1
        v[j + 2] += (Np[o0 + 2] * a0 + Np[o1 + 1] * a1) + Np[o2] * a2
        m = r - j - 3
        r0, r1 = Np[o0 + 3:o0 + 3 + m], Np[o1 + 2:o1 + 2 + m]
        r2, r3 = Np[o2 + 1:o2 + 1 + m], Np[o3:o3 + m]
        vs = v[j + 3:]
        for i in range(m):
            vs[i] += (r0[i] * a0 + r1[i] * a1) + (r2[i] * a2 + r3[i] * a3)
        j += 4
    while j < r:
        a, o = kz[j], packed_offset_jit(j, r)
        row, vs = Np[o:o + r - j], v[j:]
        for i in range(r - j):
            vs[i] += row[i] * a
        j += 1


@numba.njit(**_JIT)
def _upper_times(Np: np.ndarray, v: np.ndarray, u: np.ndarray) -> None:
    """u ← Nᵀ v for the packed Nᵀ: u_j = Nᵀ[j, j:] · v[j:], four rows a pass over v (:func:`_dot4`).

    The rows are taken from the last to the first: :func:`_lower_times` has just read the triangle from its first
    row to its last, so its end is in the innermost cache (the L1 holds the last ~40 KB of the 171 KB at r = 209).
    Each u_j is the same sum in the same order whichever row comes first: the bits do not depend on it."""
    r = v.shape[0]
    j = r - r % 4  # the rows past the last block of four, one at a time, as before
    while j < r:
        o = packed_offset_jit(j, r)
        u[j] = _dot(Np[o:o + r - j], v[j:])
        j += 1
    j = r - r % 4 - 4
    while j >= 0:
        o0, o1 = packed_offset_jit(j, r), packed_offset_jit(j + 1, r)
        o2, o3 = packed_offset_jit(j + 2, r), packed_offset_jit(j + 3, r)
        m = r - j - 3
        s0, s1, s2, s3 = _dot4(Np[o0 + 3:o0 + 3 + m], Np[o1 + 2:o1 + 2 + m], Np[o2 + 1:o2 + 1 + m], Np[o3:o3 + m],
                               v[j + 3:])
        u[j] = s0 + ((Np[o0] * v[j] + Np[o0 + 1] * v[j + 1]) + Np[o0 + 2] * v[j + 2])
        u[j + 1] = s1 + (Np[o1] * v[j + 1] + Np[o1 + 1] * v[j + 2])
        u[j + 2] = s2 + Np[o2] * v[j + 2]
        u[j + 3] = s3
        j -= 4


@numba.njit(**_JIT)
def query(x: np.ndarray, P: np.ndarray, R: np.ndarray, pivots: np.ndarray, Np: np.ndarray, Z: np.ndarray,
          out: np.ndarray) -> None:
    """The query at x (3,) into ``out`` (OUT,): attractor, Δx, K, variance, f_stable, q_ns, k_ns.

    P: parameters (prepare); R (4 + d, n) rows: the scaled inputs Xsᵀ (3 rows), Xs_h, then αᵀ (d rows);
    pivots (r,), Np the packed Nᵀ of :func:`variance_factor` (r(r+1)/2,), Z (r, 3) [m]; every array C-ordered.
    The caller passes a new ``out`` each call (numba boxing a returned array costs more than numpy making one,
    ~0.4 µs a call). Every inner loop runs over
    contiguous memory: the kernel row and v = N k_Z element-wise or as axpy (no reduction, vectorised without
    reassociating anything), the mean μ_c = αᵀ[c] · k and u_j = Nᵀ[j, j:] · v[j:] as :func:`_dot`.
    """
    n, d, r = R.shape[1], R.shape[0] - 4, pivots.shape[0]
    s2 = P[S2]
    xs0 = (x[0] - P[ORIGIN]) / P[LS]
    xs1 = (x[1] - P[ORIGIN + 1]) / P[LS + 1]
    xs2 = (x[2] - P[ORIGIN + 2]) / P[LS + 2]
    h = -0.5 * (xs0 * xs0 + xs1 * xs1 + xs2 * xs2)
    k = np.empty(n)
    X0, X1, X2, Xs_h = R[0], R[1], R[2], R[3]
    for j in range(n):
        k[j] = min(Xs_h[j] + h + (X0[j] * xs0 + X1[j] * xs1 + X2[j] * xs2), 0.0)
    exp_nonpositive(k)
    for j in range(n):
        k[j] *= s2
    mean = np.empty(d)
    for c in range(d):
        mean[c] = _dot(R[4 + c], k)
    # low-rank variance: v = N k_Z, q = |v|², u = Nᵀ v (= Tᵀ M ψ), w = k_Z ∘ u
    kz = np.empty(r)
    for j in range(r):
        kz[j] = k[pivots[j]]
    v = np.empty(r)
    _lower_times(Np, kz, v)
    q = 0.0
    for i in range(r):
        q += v[i] * v[i]
    u = np.empty(r)
    _upper_times(Np, v, u)
    ws = wz0 = wz1 = wz2 = 0.0
    for j in range(r):
        w = kz[j] * u[j]
        ws += w
        wz0 += w * Z[j, 0]
        wz1 += w * Z[j, 1]
        wz2 += w * Z[j, 2]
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
