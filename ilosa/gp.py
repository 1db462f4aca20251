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
from scipy.linalg import LinAlgError, cho_solve, cholesky, solve_triangular

from .errors import ConfigError, IlosaError, NumericalError
from .kernel import covariance_row, cross_covariance

_LOG_2PI = float(np.log(2.0 * np.pi))


class Schur(NamedTuple):
    """By-products of appending one point (block Cholesky update).

    b: (K+σ²I)⁻¹ k(X, x_new) before the append, (n,).
    c: Schur complement k(x,x) + σ² − k(X,x)ᵀ b, scalar, > 0.
    """

    b: np.ndarray
    c: float


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
    return value


class GaussianProcess:
    """Exact GP with SE kernel: ``GaussianProcess(lengthscales (3,) [m], signal_variance, noise_variance)``."""

    def __init__(self, lengthscales, signal_variance: float, noise_variance: float,
                 jitter: float = 1e-10) -> None:
        ls = np.asarray(lengthscales, dtype=float).reshape(-1)
        if ls.shape != (3,) or not np.all(np.isfinite(ls)) or np.any(ls <= 0):
            raise ConfigError(f"lengthscales must be 3 finite values > 0 [m], got {lengthscales!r}")
        self.lengthscales = ls
        self.signal_variance = _positive("signal_variance", signal_variance)
        self.noise_variance = _positive("noise_variance", noise_variance)
        jitter = float(jitter)
        if not np.isfinite(jitter) or jitter < 0:
            raise ConfigError(f"jitter must be a finite number >= 0, got {jitter!r}")
        self.jitter = jitter
        self.inv_l2 = 1.0 / ls**2
        self.X = np.zeros((0, 3))
        self.Y = np.zeros((0, 0))
        self.L = np.zeros((0, 0))
        self.alpha = np.zeros((0, 0))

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
    def n(self) -> int:
        """Number of training points."""
        return self.X.shape[0]

    @property
    def max_variance(self) -> float:
        """Σ_max = s² + σ_n², the variance of the unconditioned GP."""
        return self.signal_variance + self.noise_variance

    def _check_fitted(self) -> None:
        if self.n == 0:
            raise IlosaError("GaussianProcess has no data: call fit(X, Y) first")

    # ---------------------------------------------------------------- fitting
    def fit(self, X, Y) -> "GaussianProcess":
        """Factorise K(X,X)+σ²I for inputs X (n, 3) [m] and targets Y (n, d); hyperparameters fixed."""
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
        K = cross_covariance(X, X, self.lengthscales, self.signal_variance)
        K[np.diag_indices_from(K)] += self.noise_variance + self.jitter
        try:
            L = cholesky(K, lower=True, check_finite=False)
        except LinAlgError as exc:
            raise NumericalError(
                f"Cholesky of the {X.shape[0]}×{X.shape[0]} kernel matrix failed ({exc}); "
                "increase noise_variance or jitter, or remove duplicate inputs") from exc
        # one memory layout for L whatever made it (fit, append, a model file): Fortran order, LAPACK's own
        # (a C-ordered L makes every triangular solve copy it); the last bits of a solve depend on the layout,
        # and a policy read back from its file must predict bit for bit what the one in memory did
        self.X, self.Y, self.L = X, Y, np.asfortranarray(L)
        self.alpha = cho_solve((self.L, True), Y, check_finite=False)
        return self

    def solve(self, V: np.ndarray) -> np.ndarray:
        """(K+σ²I)⁻¹ V for V (n,) or (n, k), via two triangular solves, O(n² k)."""
        self._check_fitted()
        return cho_solve((self.L, True), V, check_finite=False)

    def append(self, x, y) -> Schur:
        """Add one point x (3,) with target y (d,) by a block Cholesky update, O(n²).

            L_new = [[L, 0], [lᵀ, √c]],  l = L \\ k(X, x),  c = k(x,x) + σ² − |l|²
            α_new = [α − b r/c ; r/c],   r = y − μ(x),  b = Lᵀ \\ l
        """
        self._check_fitted()
        x = np.asarray(x, dtype=float).reshape(3)
        y = np.asarray(y, dtype=float).reshape(self.Y.shape[1])
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ConfigError("appended point and target must be finite")
        k = covariance_row(x, self.X, self.inv_l2, self.signal_variance)
        l = solve_triangular(self.L, k, lower=True, check_finite=False)
        c = self.signal_variance + self.noise_variance + self.jitter - float(l @ l)
        if not c > 0.0:
            raise NumericalError(f"block Cholesky update lost positive definiteness (c = {c:.3g})")
        b = solve_triangular(self.L, l, lower=True, trans="T", check_finite=False)
        n = self.n
        L = np.zeros((n + 1, n + 1), order="F")  # the layout fit() keeps
        L[:n, :n] = self.L
        L[n, :n] = l
        L[n, n] = np.sqrt(c)
        r = y - k @ self.alpha
        alpha = np.empty((n + 1, self.alpha.shape[1]))
        alpha[:n] = self.alpha - np.outer(b, r / c)
        alpha[n] = r / c
        self.L, self.alpha = L, alpha
        self.X = np.vstack([self.X, x])
        self.Y = np.vstack([self.Y, y])
        return Schur(b, c)

    def replace_targets(self, Y) -> None:
        """Set new targets Y (n, d) and recompute α with the existing factor, O(n² d)."""
        self._check_fitted()
        Y = np.array(Y, dtype=float)
        if Y.ndim == 1:
            Y = Y[:, None]
        if Y.shape[0] != self.n or not np.all(np.isfinite(Y)):
            raise ConfigError(f"Y must be finite with {self.n} rows, got shape {Y.shape}")
        self.Y = Y
        self.alpha = cho_solve((self.L, True), Y, check_finite=False)

    def update_targets(self, dY: np.ndarray, d_alpha: np.ndarray) -> None:
        """Add dY (n, d) to the targets and the matching d_alpha = (K+σ²I)⁻¹ dY to α."""
        self.Y = self.Y + dY
        self.alpha = self.alpha + d_alpha

    # ------------------------------------------------------------- prediction
    def predict(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Mean (m, d) and variance including noise (m,) at query points X (m, 3) [m]."""
        self._check_fitted()
        X = np.array(X, dtype=float, ndmin=2)
        Ks = cross_covariance(X, self.X, self.lengthscales, self.signal_variance)  # (m, n)
        mean = Ks @ self.alpha
        V = solve_triangular(self.L, Ks.T, lower=True, check_finite=False)  # (n, m)
        var = self.max_variance - np.einsum("nm,nm->m", V, V)
        return mean, np.maximum(var, 0.0)

    def variance_gradient(self, x) -> np.ndarray:
        """∇Σ(x) (3,) [variance unit per m]: 2 Σ_j k*_j (W k*)_j (x − x_j)/l², W = (K+σ²I)⁻¹."""
        self._check_fitted()
        x = np.asarray(x, dtype=float).reshape(3)
        k = covariance_row(x, self.X, self.inv_l2, self.signal_variance)
        w = k * self.solve(k)
        return 2.0 * (w.sum() * x - w @ self.X) * self.inv_l2

    # ------------------------------------------------------------- likelihood
    def log_marginal_likelihood(self, theta=None, eval_gradient: bool = False):
        """log p(Y | X, θ) summed over outputs (R&W eq. 2.30), and optionally its gradient in θ (5,).

        Gradient (R&W eq. 5.9): ∂/∂θ_j = ½ tr((α αᵀ − d W) ∂K/∂θ_j) with
        ∂K/∂log s² = K_se, ∂K/∂log l_i = K_se ∘ (Δ_i / l_i)², ∂K/∂log σn² = σn² I.
        Returns -inf (and a zero gradient) where the factorisation fails.
        """
        self._check_fitted()
        gp = self if theta is None else GaussianProcess.from_theta(theta, self.jitter)
        X, Y = self.X, self.Y
        n, d = Y.shape
        diff = X[:, None, :] - X[None, :, :]
        D = diff * diff * gp.inv_l2  # (n, n, 3)
        Kse = gp.signal_variance * np.exp(-0.5 * D.sum(-1))
        K = Kse.copy()
        K[np.diag_indices(n)] += gp.noise_variance + gp.jitter
        try:
            L = cholesky(K, lower=True, check_finite=False)
        except LinAlgError:
            return (-np.inf, np.zeros(5)) if eval_gradient else -np.inf
        alpha = cho_solve((L, True), Y, check_finite=False)
        lml = -0.5 * float(np.sum(Y * alpha)) - d * float(np.log(np.diag(L)).sum()) - 0.5 * d * n * _LOG_2PI
        if not eval_gradient:
            return lml
        W = cho_solve((L, True), np.eye(n), check_finite=False)
        inner = alpha @ alpha.T - d * W
        grad = np.empty(5)
        grad[0] = 0.5 * np.sum(inner * Kse)
        for i in range(3):
            grad[1 + i] = 0.5 * np.sum(inner * Kse * D[:, :, i])
        grad[4] = 0.5 * gp.noise_variance * np.trace(inner)
        return lml, grad
