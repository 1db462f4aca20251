"""Exact Gaussian process regression with a squared-exponential kernel.

Implements Rasmussen & Williams (2006), Algorithm 2.1, for multi-output targets
that share one kernel and one Cholesky factorisation:

    L Lᵀ = K(X, X) + (σ_n² + jitter) I                       (n, n)
    α    = Lᵀ \\ (L \\ Y)                                      (n, d)
    μ(x) = k*ᵀ α                                              (d,)
    Σ(x) = s² + σ_n² − |L \\ k*|²                             scalar, shared by all outputs

The variance *includes* the noise term, exactly like scikit-learn's
``GaussianProcessRegressor(ConstantKernel*RBF + WhiteKernel, alpha=jitter)``.
``jitter`` plays the role of scikit-learn's ``alpha`` (default 1e-10 there and here).

Hyperparameters in log space are ordered like scikit-learn's ``kernel.theta``:
``θ = log[s², l_1, l_2, l_3, σ_n²]``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg import LinAlgError, cho_solve, cholesky

from .errors import ConfigError, IlosaError, NumericalError
from .kernel import covariance_row, cross_covariance
from .lapack import cholesky_inplace, solve_lower, solve_lower_trtrs, zeros_buffer

_LOG_2PI = float(np.log(2.0 * np.pi))


class Schur(NamedTuple):
    """By-products of appending one point (block Cholesky update).

    b: (K+σ²I)⁻¹ k(X, x_new) before the append, (n,).
    c: Schur complement k(x,x) + σ² − k(X,x)ᵀ b, scalar, > 0.
    """

    b: np.ndarray
    c: float


class Solved:
    """A vector v (n,) and W v = (K+σ²I)⁻¹ v (n,) for one state of one GaussianProcess.

    Made only by :meth:`GaussianProcess.solved`; :meth:`GaussianProcess.shift_targets` accepts it only
    for the GP and the factor it was computed with, so α and the targets cannot drift apart.
    """

    __slots__ = ("v", "Wv", "_owner", "_version")

    def __init__(self, v: np.ndarray, Wv: np.ndarray, owner: "GaussianProcess", version: int) -> None:
        self.v, self.Wv, self._owner, self._version = v, Wv, owner, version


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def _read_only(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


_FILL_COLUMNS = 64  # kernel columns computed per block in fit(): bounds the (n, 64, 3) temporaries


class GaussianProcess:
    """Exact GP with SE kernel: ``GaussianProcess(lengthscales (3,) [m], signal_variance, noise_variance)``.

    The fitted state (X, Y, α, L) is read-only from outside; it changes only through fit, append,
    replace_targets and shift_targets. The factor L lives in the leading (n, n) block of a (cap, cap)
    Fortran-ordered buffer that grows by doubling, so append writes one row in place instead of
    copying L (only the lower triangle is ever written, so the untouched upper half of the buffer
    costs address space, not resident memory).
    """

    def __init__(self, lengthscales, signal_variance: float, noise_variance: float,
                 jitter: float = 1e-10) -> None:
        ls = np.asarray(lengthscales, dtype=float).reshape(-1)
        if ls.shape != (3,) or not np.all(np.isfinite(ls)) or np.any(ls <= 0):
            raise ConfigError(f"lengthscales must be 3 finite values > 0 [m], got {lengthscales!r}")
        self._lengthscales = _read_only(ls.copy())
        self.signal_variance = _positive("signal_variance", signal_variance)
        self.noise_variance = _positive("noise_variance", noise_variance)
        jitter = float(jitter)
        if not np.isfinite(jitter) or jitter < 0:
            raise ConfigError(f"jitter must be a finite number >= 0, got {jitter!r}")
        self.jitter = jitter
        self._inv_l2 = _read_only(1.0 / ls**2)
        self._X = np.zeros((0, 3))
        self._Y = np.zeros((0, 0))
        self._alpha = np.zeros((0, 0))
        self._Lbuf = np.zeros((0, 0), order="F")
        self._n_fit = 0
        self._version = 0  # bumped whenever the factor changes (fit, append)

    def __setattr__(self, name: str, value) -> None:
        # hyperparameters are set once, in __init__; a changed one would not match the factor
        if name in ("signal_variance", "noise_variance", "jitter") and name in self.__dict__:
            raise AttributeError(f"GaussianProcess.{name} is fixed after construction; build a new GaussianProcess")
        object.__setattr__(self, name, value)

    # ----------------------------------------------------------------- properties
    @classmethod
    def from_theta(cls, theta, jitter: float = 1e-10) -> "GaussianProcess":
        """Build from log-space hyperparameters θ = log[s², l1, l2, l3, σn²] (5,)."""
        e = np.exp(np.asarray(theta, dtype=float))
        return cls(e[1:4], e[0], e[4], jitter)

    @property
    def theta(self) -> np.ndarray:
        """Log-space hyperparameters log[s², l1, l2, l3, σn²], (5,)."""
        return np.log(np.r_[self.signal_variance, self.lengthscales, self.noise_variance])

    @property
    def lengthscales(self) -> np.ndarray:
        """Per-axis lengthscales l (3,) [m], read-only."""
        return self._lengthscales

    @property
    def inv_l2(self) -> np.ndarray:
        """1/l² (3,) [1/m²], read-only."""
        return self._inv_l2

    @property
    def X(self) -> np.ndarray:
        """Training inputs (n, 3) [m], read-only."""
        return _read_only(self._X)

    @property
    def Y(self) -> np.ndarray:
        """Targets (n, d), read-only."""
        return _read_only(self._Y)

    @property
    def alpha(self) -> np.ndarray:
        """Dual weights α = (K+σ²I)⁻¹ Y (n, d), read-only."""
        return _read_only(self._alpha)

    @property
    def L(self) -> np.ndarray:
        """A copy of the lower Cholesky factor (n, n) of K+σ²I (O(n²); for tests and inspection)."""
        n = self.n
        return np.tril(self._Lbuf[:n, :n])

    @property
    def capacity(self) -> int:
        """Points the factor's buffer holds before it is reallocated (doubling)."""
        return self._Lbuf.shape[0]

    @property
    def n(self) -> int:
        """Number of training points."""
        return self._X.shape[0]

    @property
    def n_fit(self) -> int:
        """Points factorised by the last fit(); the rest, X[n_fit:], were appended in order."""
        return self._n_fit

    @property
    def max_variance(self) -> float:
        """Σ_max = s² + σ_n², the variance of the unconditioned GP."""
        return self.signal_variance + self.noise_variance

    def _check_fitted(self) -> None:
        if self.n == 0:
            raise IlosaError("GaussianProcess has no data: call fit(X, Y) first")

    # ---------------------------------------------------------------- fitting
    def fit(self, X, Y) -> "GaussianProcess":
        """Factorise K(X,X)+σ²I for inputs X (n, 3) [m] and targets Y (n, d); hyperparameters fixed.

        The kernel matrix is computed in blocks of columns straight into the factor's buffer
        (lower triangle only) and factorised there by LAPACK dpotrf: peak memory n²/2 doubles
        resident, not the n² × 3 temporary of a one-shot kernel matrix.
        """
        X = np.array(X, dtype=float, ndmin=2)
        Y = np.array(Y, dtype=float)
        if Y.ndim == 1:
            Y = Y[:, None]
        if X.ndim != 2 or X.shape[1] != 3 or X.shape[0] == 0:
            raise ConfigError(f"X must have shape (n, 3) with n >= 1, got {X.shape}")
        if Y.ndim != 2 or Y.shape[0] != X.shape[0]:
            raise ConfigError(f"Y must have shape ({X.shape[0]}, d), got {Y.shape}")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
            raise ConfigError("X and Y must be finite")
        n = X.shape[0]
        # Fortran order, LAPACK's own (a C-ordered L made every triangular solve copy it); the last bits
        # of a solve depend on the layout, and a policy read back from its file must predict bit for bit
        # what the one in memory did
        buf = zeros_buffer(max(2 * n, 16))
        for a in range(0, n, _FILL_COLUMNS):
            b = min(a + _FILL_COLUMNS, n)
            buf[a:n, a:b] = cross_covariance(X[a:], X[a:b], self.lengthscales, self.signal_variance)
        idx = np.arange(n)
        buf[idx, idx] += self.noise_variance + self.jitter
        try:
            cholesky_inplace(buf, n)
        except NumericalError as exc:
            raise NumericalError(
                f"Cholesky of the {n}×{n} kernel matrix failed ({exc}); "
                "increase noise_variance or jitter, or remove duplicate inputs") from exc
        self._X, self._Y, self._Lbuf, self._n_fit = X, Y, buf, n
        self._version += 1
        self._alpha = self._cho_solve(Y)
        return self

    def _cho_solve(self, V: np.ndarray) -> np.ndarray:
        """(K+σ²I)⁻¹ V, bit for bit scipy's cho_solve (dpotrs: two dtrsm) on the buffer; returns a new array."""
        n = self.n
        B = np.array(V, dtype=float, order="F")
        solve_lower(self._Lbuf, n, B)
        return solve_lower(self._Lbuf, n, B, transpose=True)

    def solve(self, V: np.ndarray) -> np.ndarray:
        """(K+σ²I)⁻¹ V for V (n,) or (n, k), via two triangular solves, O(n² k)."""
        self._check_fitted()
        return self._cho_solve(V)

    def forward(self, v: np.ndarray) -> np.ndarray:
        """L⁻¹ v (n,) by dtrsm, the first half of :meth:`solve` (same bits as its intermediate); one pass."""
        return solve_lower(self._Lbuf, self.n, self._vector(v).copy())

    def _vector(self, v) -> np.ndarray:
        self._check_fitted()
        v = np.asarray(v, dtype=float)
        if v.shape != (self.n,):
            raise ConfigError(f"v must have shape ({self.n},), got {v.shape}")
        return v

    def solved(self, v: np.ndarray, forward: np.ndarray | None = None) -> Solved:
        """v (n,) together with (K+σ²I)⁻¹ v, for :meth:`shift_targets`; O(n²), two passes over the factor.

        forward: :meth:`forward` (v) if the caller has it; then one pass, and the same bits as without.
        """
        v = self._vector(v)
        if forward is None:
            return Solved(v, self.solve(v), self, self._version)
        f = np.array(forward, dtype=float)
        if f.shape != (self.n,):
            raise ConfigError(f"forward must have shape ({self.n},), got {f.shape}")
        return Solved(v, solve_lower(self._Lbuf, self.n, f, transpose=True), self, self._version)

    def _grow(self) -> None:
        """Double the factor's buffer, copying the lower triangle of the used block by column blocks."""
        n, cap = self.n, 2 * self.capacity
        buf = zeros_buffer(cap)
        for a in range(0, n, _FILL_COLUMNS):
            b = min(a + _FILL_COLUMNS, n)
            buf[a:n, a:b] = self._Lbuf[a:n, a:b]
        self._Lbuf = buf

    def append(self, x, y) -> Schur:
        """Add one point x (3,) with target y (d,) by a block Cholesky update, O(n²), in place.

            L_new = [[L, 0], [lᵀ, √c]],  l = L \\ k(X, x),  c = k(x,x) + σ² − |l|²
            α_new = [α − b r/c ; r/c],   r = y − μ(x),  b = Lᵀ \\ l

        """
        self._check_fitted()
        x = np.asarray(x, dtype=float).reshape(3)
        y = np.asarray(y, dtype=float).reshape(self._Y.shape[1])
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ConfigError("appended point and target must be finite")
        n = self.n
        k = covariance_row(x, self._X, self.inv_l2, self.signal_variance)
        l = solve_lower_trtrs(self._Lbuf, n, k.copy())  # bit for bit solve_triangular(L, k, lower=True)
        c = self.signal_variance + self.noise_variance + self.jitter - float(l @ l)
        if not c > 0.0:
            raise NumericalError(f"block Cholesky update lost positive definiteness (c = {c:.3g})")
        b = solve_lower_trtrs(self._Lbuf, n, l.copy(), transpose=True)
        if n == self.capacity:
            self._grow()
        self._Lbuf[n, :n] = l
        self._Lbuf[n, n] = np.sqrt(c)
        r = y - k @ self._alpha
        alpha = np.empty((n + 1, self._alpha.shape[1]))
        alpha[:n] = self._alpha - np.outer(b, r / c)
        alpha[n] = r / c
        self._alpha = alpha
        self._X = np.vstack([self._X, x])
        self._Y = np.vstack([self._Y, y])
        self._version += 1
        return Schur(b, c)

    def replace_targets(self, Y) -> None:
        """Set new targets Y (n, d) and recompute α with the existing factor, O(n² d)."""
        self._check_fitted()
        Y = np.array(Y, dtype=float)
        if Y.ndim == 1:
            Y = Y[:, None]
        if Y.shape[0] != self.n or not np.all(np.isfinite(Y)):
            raise ConfigError(f"Y must be finite with {self.n} rows, got shape {Y.shape}")
        self._Y = Y
        self._alpha = self._cho_solve(Y)

    def shift_targets(self, s: Solved, e, divisor: float) -> None:
        """Rank-one target change Y ← Y + v eᵀ/divisor and α ← α + (W v) eᵀ/divisor, O(n d).

        s = :meth:`solved` (v) of this GP's current factor; e (d,); divisor a finite non-zero scalar.
        """
        if not isinstance(s, Solved) or s._owner is not self or s._version != self._version:
            raise IlosaError("shift_targets needs solved(v) of this GaussianProcess's current factor")
        e = np.asarray(e, dtype=float)
        divisor = float(divisor)
        if e.shape != (self._Y.shape[1],) or not np.all(np.isfinite(e)) or not np.isfinite(divisor) or divisor == 0:
            raise ConfigError(f"e must be finite with shape ({self._Y.shape[1]},) and divisor finite non-zero, "
                              f"got {e.shape} and {divisor!r}")
        self._Y = self._Y + np.outer(s.v / divisor, e)
        self._alpha = self._alpha + np.outer(s.Wv / divisor, e)

    def restore_targets(self, Y: np.ndarray, alpha: np.ndarray) -> None:
        """Install targets Y (n, d) and dual weights α (n, d) saved with this very factor (ilosa.model_file).

        The model file's checksum vouches that α was (K+σ²I)⁻¹Y for this factor in the process that wrote it.
        """
        self._check_fitted()
        Y, alpha = np.asarray(Y, dtype=float), np.asarray(alpha, dtype=float)
        if Y.ndim != 2 or Y.shape[0] != self.n or alpha.shape != Y.shape:
            raise ConfigError(f"Y and alpha must both have shape ({self.n}, d), got {Y.shape} and {alpha.shape}")
        if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(alpha))):
            raise ConfigError("Y and alpha must be finite")
        self._Y, self._alpha = Y, alpha

    # ------------------------------------------------------------- prediction
    def predict(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Mean (m, d) and variance including noise (m,) at query points X (m, 3) [m]."""
        self._check_fitted()
        X = np.array(X, dtype=float, ndmin=2)
        Ks = cross_covariance(X, self._X, self.lengthscales, self.signal_variance)  # (m, n)
        mean = Ks @ self._alpha
        V = solve_lower_trtrs(self._Lbuf, self.n, np.asfortranarray(Ks.T))  # (n, m)
        var = self.max_variance - np.einsum("nm,nm->m", V, V)
        return mean, np.maximum(var, 0.0)

    def variance_gradient(self, x) -> np.ndarray:
        """∇Σ(x) (3,) [variance unit per m]: 2 Σ_j k*_j (W k*)_j (x − x_j)/l², W = (K+σ²I)⁻¹."""
        self._check_fitted()
        x = np.asarray(x, dtype=float).reshape(3)
        k = covariance_row(x, self._X, self.inv_l2, self.signal_variance)
        w = k * self.solve(k)
        return 2.0 * (w.sum() * x - w @ self._X) * self.inv_l2

    # ------------------------------------------------------------- likelihood
    def log_marginal_likelihood(self, theta=None) -> float:
        """log p(Y | X, θ) summed over outputs (R&W eq. 2.30) at θ = log [s², l_x, l_y, l_z, σn²] (this GP's own
        when None); -inf where the factorisation fails."""
        return self._lml(theta, False)[0]

    def log_marginal_likelihood_and_gradient(self, theta=None) -> tuple[float, np.ndarray]:
        """:meth:`log_marginal_likelihood` and its gradient in θ (5,).

        Gradient (R&W eq. 5.9): ∂/∂θ_j = ½ tr((α αᵀ − d W) ∂K/∂θ_j) with
        ∂K/∂log s² = K_se, ∂K/∂log l_i = K_se ∘ (Δ_i / l_i)², ∂K/∂log σn² = σn² I.
        (-inf, zeros) where the factorisation fails.
        """
        lml, grad = self._lml(theta, True)
        return lml, grad

    def _lml(self, theta, eval_gradient: bool) -> tuple[float, np.ndarray | None]:
        self._check_fitted()
        gp = self if theta is None else GaussianProcess.from_theta(theta, self.jitter)
        X, Y = self._X, self._Y
        n, d = Y.shape
        diff = X[:, None, :] - X[None, :, :]
        D = diff * diff * gp.inv_l2  # (n, n, 3)
        Kse = gp.signal_variance * np.exp(-0.5 * D.sum(-1))
        K = Kse.copy()
        K[np.diag_indices(n)] += gp.noise_variance + gp.jitter
        try:
            L = cholesky(K, lower=True, check_finite=False)
        except LinAlgError:
            return -np.inf, (np.zeros(5) if eval_gradient else None)
        alpha = cho_solve((L, True), Y, check_finite=False)
        lml = -0.5 * float(np.sum(Y * alpha)) - d * float(np.log(np.diag(L)).sum()) - 0.5 * d * n * _LOG_2PI
        if not eval_gradient:
            return lml, None
        W = cho_solve((L, True), np.eye(n), check_finite=False)
        inner = alpha @ alpha.T - d * W
        grad = np.empty(5)
        grad[0] = 0.5 * np.sum(inner * Kse)
        for i in range(3):
            grad[1 + i] = 0.5 * np.sum(inner * Kse * D[:, :, i])
        grad[4] = 0.5 * gp.noise_variance * np.trace(inner)
        return lml, grad
