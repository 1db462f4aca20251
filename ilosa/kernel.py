"""Squared-exponential (RBF) kernel with per-axis lengthscales.

    k(x, x') = s² · exp(−½ Σ_i (x_i − x'_i)² / l_i²)

with s² the signal variance [m²] (or the squared unit of the target) and l_i the
lengthscale along axis i [m]. White noise σ_n² is added by the GP on the
training diagonal only (Rasmussen & Williams eq. 2.20); the unconditioned
predictive variance is therefore Σ_max = s² + σ_n².
"""

from __future__ import annotations

import numpy as np


def scaled_sqdist(A: np.ndarray, B: np.ndarray, lengthscales: np.ndarray) -> np.ndarray:
    """Squared distances in lengthscale units, (m, 3) × (n, 3) → (m, n)."""
    a = A / lengthscales
    b = B / lengthscales
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    np.maximum(d, 0.0, out=d)
    return d


def cross_covariance(A: np.ndarray, B: np.ndarray, lengthscales: np.ndarray,
                     signal_variance: float) -> np.ndarray:
    """Kernel matrix k(A, B), (m, 3) × (n, 3) → (m, n).

    Uses the explicit difference form (no expansion of the square), so values are
    accurate to rounding even for nearby points.
    """
    diff = (A[:, None, :] - B[None, :, :]) / lengthscales
    return signal_variance * np.exp(-0.5 * np.einsum("mnk,mnk->mn", diff, diff))


def covariance_row(x: np.ndarray, B: np.ndarray, inv_l2: np.ndarray,
                   signal_variance: float) -> np.ndarray:
    """Kernel vector k(x, B) for one point, (3,) × (n, 3) → (n,); inv_l2 = 1/l² (3,)."""
    d = B - x
    return signal_variance * np.exp(-0.5 * ((d * d) @ inv_l2))
