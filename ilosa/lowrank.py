"""A low-rank cache that makes the predictive variance and its gradient cost O(r²), not O(n²).

Idea. The SE kernel on demonstration data has a small numerical rank r (the data lie on
curves a few lengthscales long). A pivoted Cholesky factorisation of the noise-free kernel
matrix picks pivot inputs Z ⊂ X and features Φ (n, r) with

    K_se(X, X) = Φ Φᵀ + R,   Φ[Z] = L_Z lower triangular,   0 ≤ R_jj ≤ tol·s²  for all j.

Projecting a query's covariance onto the pivots, k(X, x) ≈ Φ L_Z⁻¹ k(Z, x), gives

    ψ(x) = L_Z⁻¹ k(Z, x)                                   (r,)  features of the query
    q(x) = k*ᵀ (K+σ²I)⁻¹ k*  ≈  ψᵀ M ψ,      M = Φᵀ (K+σ²I)⁻¹ Φ           (r, r)
    Σ(x) = s² + σn² − q(x),    ∇Σ(x) = 2 Σ_j w_j (x − z_j) / l²,   w = k_Z ∘ (L_Z⁻ᵀ M ψ).

A query costs three matrix-vector products of size r (no n² term): ψ = T k_Z with the
explicit lower-triangular inverse T = L_Z⁻¹ (kept up to date, since a triangular solve runs
at half the speed of a product on this hardware), M ψ, and Tᵀ(M ψ) for the gradient. Plain
matrix products (gemv) are used on purpose: OpenBLAS's dtrmv/dtrsv stalled for ~16 ms a
call on this shared 2-core machine (threading), which a 1 kHz loop cannot afford.
The folded form k_Zᵀ (L_Z⁻ᵀ M L_Z⁻¹) k_Z would be one product cheaper but loses about
cond(L_Z)² digits to cancellation, so it is not used.
The *exact* (K+σ²I)⁻¹ of the GP is used in M; only the query covariance is projected. The
error of the projection is bounded entrywise by |e_j| ≤ √(R(x,x) R_jj) (Cauchy-Schwarz on the
PSD residual kernel). Measured on demonstration-like curves (l = 0.1 m), the normalised
variance differs from the exact one by at most ~2e-5 and the gradient by ~6e-5·s²/l with the
default tol = 1e-8 (6e-6 and 2e-5 with 1e-9; 1e-6 and 2e-6 with 1e-10; tested against
GaussianProcess.predict). On the benchmark curves at n = 1000 the rank is 311 with 1e-8 and
368 with 1e-9. The default trades the last
digits for query speed (cost ∝ r²).
That is far below anything the controller can see; decisions that compare the variance with
a threshold in ``Policy.correct`` use the exact variance.
Much smaller tolerances are not better: K_ZZ then has a condition number near 1/tol and
the features of newly appended points lose digits (measured: 1e-10 already drifts after 100
appends, 1e-9 and 1e-8 do not). If an append finds |φ_p|² > s² + tol·s² (lost digits), the cache is
rebuilt from the exact factorisation instead of being updated.

Appending a point keeps everything exact in O(n² + n r + r²): a rank-one update of B from
the block inverse, plus a new pivot (new column of Φ, new row/column of M) whenever the new
point's residual exceeds the tolerance. Old points' residuals can only shrink, so the
pivoted-Cholesky guarantee R_jj ≤ tol·s² holds for the whole database after every append.
Replacing targets does not change M.

For corrections at large n the cache also keeps G = (K+σ²I)⁻¹Φ (n, r) and S = ΦᵀΦ (r, r), both
updated exactly on append (G ← [G; 0] + [b; −1] uᵀ/c with the same u, plus the column (K+σ²I)⁻¹φ_new
of a new pivot). With them, for any query, k* = Φψ + δ (δ computed, O(nr)) bounds the exact
q = k*ᵀ(K+σ²I)⁻¹k* from both sides without touching the factor:

    (k* + δ)ᵀ G ψ  ≤  q  ≤  (k* + δ)ᵀ G ψ + |δ|²/(σ² + jitter)                 (δᵀWδ ∈ [0, |δ|²/λ_min])

and a spread can move the targets along v = Φa, whose dual weights (K+σ²I)⁻¹v = G a are exact,
with a = (σ²I + S)⁻¹ψ: v = (ΦΦᵀ + σ²I)⁻¹Φψ, the direction of eq. 3 computed with the low-rank
kernel ΦΦᵀ in place of K (Woodbury's push-through identity). See ``Policy.correct``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

from .errors import IlosaError
from .gp import GaussianProcess, Schur, Solved
from .kernel import covariance_row

#: rows per block of an in-place rank-one update of G (a block's temporary stays in cache)
_ROWS = 512
#: spare pivot columns Φ's and G's buffers keep beyond r (at least this many, else r/4): spare columns
#: are resident memory (rows are contiguous), spare rows are not (np.zeros pages untouched until used)
_SPARE_COLUMNS = 16


def _cholesky_add_outer(L: np.ndarray, x: np.ndarray) -> None:
    """L ← the lower Cholesky factor of L Lᵀ + x xᵀ in place: L (r, r) Fortran-ordered, x (r,) overwritten.

    A rank-one update by rotations (Golub & Van Loan, *Matrix Computations*, 4th ed., §6.5.4), O(r²), on
    numpy's element-wise operations only; adding a PSD term is stable (no cancellation in ρ). For k = 0..r−1:

        ρ = √(L_kk² + x_k²),   c = ρ / L_kk,   s = x_k / L_kk,   L_kk ← ρ,
        L_{k+1:,k} ← (L_{k+1:,k} + s x_{k+1:}) / c,   x_{k+1:} ← c x_{k+1:} − s L_{k+1:,k}.

    Why not refactorise: OpenBLAS runs dpotrf on two threads from r ≈ 100 on, and on this 2-core machine
    that call stalled up to 0.1 s and slowed the passes over the factor after it (measured at n = 5000:
    append p50 56 ms with it, 30 ms with the same dpotrf on one thread).
    """
    r = x.shape[0]
    for k in range(r):
        lkk = L[k, k]
        rho = math.hypot(lkk, x[k])
        c, s = rho / lkk, x[k] / lkk
        L[k, k] = rho
        if k + 1 < r:
            col, rest = L[k + 1:, k], x[k + 1:]
            col += s * rest
            col /= c
            rest *= c
            rest -= s * col


def _capacity(n: int, r: int) -> tuple[int, int]:
    """Rows and columns of Φ's and G's buffers for n points and r pivots: 2n rows, r + r/4 (≥ 16 more) columns."""
    return max(2 * n, 16), r + max(_SPARE_COLUMNS, r // 4)


def _buffer(rows: int, cols: int, used: np.ndarray | None = None) -> np.ndarray:
    """A zeroed C-ordered (rows, cols) buffer holding ``used`` (n, r) in its top-left corner."""
    buf = np.zeros((rows, cols))
    if used is not None:
        buf[: used.shape[0], : used.shape[1]] = used
    return buf


class LowRankVariance:
    """Variance cache for a fitted GaussianProcess: ``LowRankVariance(gp, tolerance=1e-8)`` (the default)."""

    def __init__(self, gp: GaussianProcess, tolerance: float = 1e-8) -> None:
        self.tolerance = float(tolerance)
        self.s2 = gp.signal_variance
        self.inv_l2 = gp.inv_l2
        self._inv_l2_floats = tuple(gp.inv_l2.tolist())
        self._tol_abs = self.tolerance * self.s2
        self._build(gp)

    @classmethod
    def from_arrays(cls, gp: GaussianProcess, tolerance: float, pivots, phi, M, T) -> "LowRankVariance":
        """Restore a cache from saved arrays (used by the model file)."""
        self = cls.__new__(cls)
        self.tolerance = float(tolerance)
        self.s2 = gp.signal_variance
        self.inv_l2 = gp.inv_l2
        self._inv_l2_floats = tuple(gp.inv_l2.tolist())
        self._tol_abs = self.tolerance * self.s2
        self.pivots = np.asarray(pivots, dtype=np.int64)
        self.phi = np.asarray(phi, dtype=float)
        self.M = np.asarray(M, dtype=float)
        self.T = np.asfortranarray(T, dtype=float)
        self.Z = gp.X[self.pivots]
        self.LZ = np.asfortranarray(self.phi[self.pivots])
        self._spread_state(gp, gp.solve(self.phi))
        return self

    def _spread_state(self, gp: GaussianProcess, G: np.ndarray) -> None:
        """Keep G = (K+σ²I)⁻¹Φ and S = ΦᵀΦ for :meth:`variance_bounds`; Φ and G go into buffers."""
        n, r = self.phi.shape
        rows, cols = _capacity(n, r)
        self._phi_buf, self._G_buf = _buffer(rows, cols, self.phi), _buffer(rows, cols, G)
        self._views(n, r)
        self.S = self.phi.T @ self.phi
        self._noise = gp.noise_variance + gp.jitter
        self._spread_factor = None  # (C, True), C Cᵀ = σ²I + S: made when a spread needs it, then updated
        self._version = gp._version

    def _views(self, n: int, r: int) -> None:
        """Φ (n, r) and G (n, r) as views of their buffers (BLAS reads a view with its row stride: same bits)."""
        self.phi, self.G = self._phi_buf[:n, :r], self._G_buf[:n, :r]

    def _reserve(self, n: int, r: int) -> None:
        """Make room for n rows and r columns in Φ's and G's buffers: rows double, columns grow by a quarter."""
        rows, cols = self._phi_buf.shape
        if n <= rows and r <= cols:
            return
        want_rows, want_cols = _capacity(n, r)
        rows, cols = (want_rows if n > rows else rows), (want_cols if r > cols else cols)
        self._phi_buf, self._G_buf = _buffer(rows, cols, self.phi), _buffer(rows, cols, self.G)
        self._views(*self.phi.shape)

    def restart_spread_factor(self) -> None:
        """Drop the factor of σ²I + S; the next spread remakes it from S (dpotrf), as a fresh cache does.

        A snapshot for a model file calls this, so that the writer goes on exactly as a reader of the
        file (whose cache has no factor yet): a factor updated by appends and one made afresh differ in
        their last bits, and so would the spreads.
        """
        self._spread_factor = None

    @property
    def rank(self) -> int:
        """Number of pivots r."""
        return self.pivots.shape[0]

    def _build(self, gp: GaussianProcess) -> None:
        X = gp.X
        n = X.shape[0]
        d = np.full(n, self.s2)
        F = np.zeros((n, min(n, 128)))
        pivots: list[int] = []
        for r in range(n):
            i = int(np.argmax(d))
            if d[i] <= self._tol_abs:
                break
            if r == F.shape[1]:
                F = np.hstack([F, np.zeros((n, min(n - r, r)))])
            col = covariance_row(X[i], X, self.inv_l2, self.s2) - F[:, :r] @ F[i, :r]
            col /= np.sqrt(d[i])
            F[:, r] = col
            d -= col * col
            d[i] = 0.0
            pivots.append(i)
        self.pivots = np.asarray(pivots, dtype=np.int64)
        self.phi = np.ascontiguousarray(F[:, : len(pivots)])
        self.LZ = np.asfortranarray(self.phi[self.pivots])
        self.Z = X[self.pivots]
        G = gp.solve(self.phi)
        M = self.phi.T @ G
        self.M = 0.5 * (M + M.T)
        self.T = np.asfortranarray(solve_triangular(self.LZ, np.eye(len(pivots)), lower=True, check_finite=False))
        self._spread_state(gp, G)

    def append(self, gp: GaussianProcess, k_new: np.ndarray, schur: Schur, solve_pivot: bool = True) -> None:
        """Update after ``schur = gp.append(x, y)``; k_new = k(X_old, x) (n_old,).

        Block inverse: M ← M + u uᵀ / c with u = Φᵀ b − φ_p. A new pivot adds the column
        φ_new = (k(X, p) − Φ φ_p)/ρ, ρ² = s² − |φ_p|², to Φ and the row/column Φᵀ W φ_new to M,
        with W φ_new = (K'+σ²I)⁻¹ φ_new of the grown system. ``solve_pivot``: by two triangular passes
        over the factor, O(n²); else from the block inverse of the grown system, O(n r):

            (K'+σ²I)⁻¹ [f; ρ] = [W f + b (bᵀf − ρ)/c ; (ρ − bᵀf)/c],   W f = (b − G φ_p)/ρ

        (f = φ_new[:n]; W k_new = b and W Φ = G before this append), which equals the solve up to the
        rounding of f at the pivots (zero exactly, 1e-16·s² computed) times |W| ≤ 1/σ².
        """
        x_idx = gp.n - 1
        kz = k_new[self.pivots]
        phi_p = solve_triangular(self.LZ, kz, lower=True, check_finite=False)
        rho2 = self.s2 - float(phi_p @ phi_p)
        g_phi = None if solve_pivot or not rho2 > self._tol_abs else self.G @ phi_p  # G before this append
        u = self.phi.T @ schur.b - phi_p
        self.M = self.M + np.outer(u, u) / schur.c
        uc = u / schur.c
        b, n, r = schur.b, schur.b.shape[0], self.rank
        # in place in the buffers, no (n, r) copy: G ← [G + b ucᵀ; −ucᵀ] ((K+σ²I)⁻¹ of the grown system
        # times the grown Φ, block inverse), by row blocks (no (n, r) temporary), and Φ ← [Φ; φ_pᵀ]
        self._reserve(n + 1, r)
        G, phi = self._G_buf, self._phi_buf
        G[n, :r] = -uc
        for a in range(0, n, _ROWS):
            e = min(a + _ROWS, n)
            G[a:e, :r] += np.outer(b[a:e], uc)
        phi[n, :r] = phi_p
        self._views(n + 1, r)
        self.S, self._version = self.S + np.outer(phi_p, phi_p), gp._version
        if self._spread_factor is not None:  # σ²I + S gained φ_p φ_pᵀ
            _cholesky_add_outer(self._spread_factor[0], phi_p.copy())
        if rho2 < -self._tol_abs:
            self._build(gp)
            return
        if rho2 <= self._tol_abs:
            return
        rho = np.sqrt(rho2)
        col = (np.append(k_new, self.s2) - self.phi @ phi_p) / rho
        col[self.pivots] = 0.0  # exactly: kz = LZ φ_p, so that Φ[pivots] is LZ bit for bit (as a loaded cache)
        col[x_idx] = rho
        if g_phi is None:
            w = gp.solve(col)
        else:
            bf = float(b @ col[:-1])
            w = np.empty(col.shape[0])
            w[:-1] = (b - g_phi) / rho + b * ((bf - rho) / schur.c)
            w[-1] = (rho - bf) / schur.c
        M = np.empty((r + 1, r + 1))
        M[:r, :r] = self.M
        M[:r, r] = M[r, :r] = self.phi.T @ w
        M[r, r] = float(col @ w)
        LZ = np.zeros((r + 1, r + 1), order="F")
        LZ[:r, :r] = self.LZ
        LZ[r, :r] = phi_p
        LZ[r, r] = rho
        T = np.zeros((r + 1, r + 1), order="F")
        T[:r, :r] = self.T
        T[r, :r] = -(phi_p @ self.T) / rho
        T[r, r] = 1.0 / rho
        self.M, self.LZ, self.T = M, LZ, T
        S = np.empty((r + 1, r + 1))
        S[:r, :r] = self.S
        S[:r, r] = S[r, :r] = self.phi.T @ col
        S[r, r] = float(col @ col)
        self.S = S
        if self._spread_factor is not None:
            # bordered: [[C, 0], [lᵀ, d]] with C l = S[:r, r] and d² = S_rr + σ² − |l|²
            C = self._spread_factor[0]
            l = solve_triangular(C, S[:r, r], lower=True, check_finite=False)
            d2 = S[r, r] + self._noise - float(l @ l)
            if d2 > 0.0:
                C2 = np.zeros((r + 1, r + 1), order="F")
                C2[:r, :r] = C
                C2[r, :r] = l
                C2[r, r] = np.sqrt(d2)
                self._spread_factor = (C2, True)
            else:  # lost digits: refactorise at the next spread
                self._spread_factor = None
        self._reserve(n + 1, r + 1)
        self._G_buf[: n + 1, r] = w
        self._phi_buf[: n + 1, r] = col
        self._views(n + 1, r + 1)
        self.pivots = np.append(self.pivots, x_idx)
        self.Z = gp.X[self.pivots]

    def variance_bounds(self, gp: GaussianProcess, k: np.ndarray) -> tuple[float, float, Solved]:
        """Bounds q_lo ≤ k*ᵀ(K+σ²I)⁻¹k* ≤ q_hi for k = k(X, x*) (n,), and the spread direction; O(n r).

        The direction (for ``gp.shift_targets``) is v = Φa with a = (σ²I + S)⁻¹ψ, ψ = L_Z⁻¹ k_Z, and
        (K+σ²I)⁻¹v = G a; ψ and a go through Φ and G together, one read of each (n, r) array. The
        bounds are exact (module docstring) up to the rounding of G's updates; no pass over the factor.
        The factor of σ²I + S (r³/3) is made at the first call and then kept up to date by every append
        (a rank-one update, O(r²), and a bordering row for a new pivot).
        """
        if gp._version != self._version or gp.n != self.phi.shape[0]:
            raise IlosaError("the low-rank cache is not up to date with its GaussianProcess (append through Policy)")
        if self._spread_factor is None:
            A = self.S.copy()
            A[np.diag_indices_from(A)] += self._noise
            C, _ = cho_factor(A, lower=True, check_finite=False)
            self._spread_factor = (np.asfortranarray(np.tril(C)), True)  # updated in place by appends
        psi = self.T @ k[self.pivots]
        P = np.empty((psi.shape[0], 2))
        P[:, 0] = psi
        P[:, 1] = cho_solve(self._spread_factor, psi, check_finite=False)
        FP, GP = self.phi @ P, self.G @ P  # (n, 2) each
        delta = k - FP[:, 0]
        q_lo = float((k + delta) @ GP[:, 0])
        return q_lo, q_lo + float(delta @ delta) / self._noise, Solved(FP[:, 1].copy(), GP[:, 1].copy(), gp,
                                                                       gp._version)

    def quadratic(self, kz: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray]:
        """q(x) = k*ᵀ(K+σ²I)⁻¹k* and ∇Σ(x) (3,) for one query x (3,) given kz = k(Z, x) (r,)."""
        q, grad = self.quadratic_floats(kz, x.tolist())
        return q, np.array(grad)

    def quadratic_floats(self, kz: np.ndarray, x: list) -> tuple[float, tuple[float, float, float]]:
        """:meth:`quadratic` with x and ∇Σ as three Python floats (the 1 kHz path: no small-array operations).

        The three-vector arithmetic is done per entry in the order the array form does it, so the
        results are the same bits.
        """
        psi = self.T @ kz
        Mpsi = self.M @ psi
        q = float(psi @ Mpsi)
        w = kz * (Mpsi @ self.T)
        ws = float(w.sum())
        (zx, zy, zz), (lx, ly, lz) = (w @ self.Z).tolist(), self._inv_l2_floats
        return q, (2.0 * (ws * x[0] - zx) * lx, 2.0 * (ws * x[1] - zy) * ly, 2.0 * (ws * x[2] - zz) * lz)

    def quadratic_batch(self, Kz: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q (m,) and ∇Σ (m, 3) for queries X (m, 3) given Kz = k(X, Z) (m, r)."""
        Psi = solve_triangular(self.LZ, Kz.T, lower=True, check_finite=False)  # (r, m)
        MPsi = self.M @ Psi
        q = np.einsum("rm,rm->m", Psi, MPsi)
        W = Kz * solve_triangular(self.LZ, MPsi, lower=True, trans="T", check_finite=False).T
        grad = 2.0 * (W.sum(1)[:, None] * X - W @ self.Z) * self.inv_l2
        return q, grad
