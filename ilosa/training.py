"""Training: maximise the log marginal likelihood over θ = log[s², l1, l2, l3, σn²].

L-BFGS-B with the analytic gradient inside log-space bounds, started once from the
given θ0 and then from ``n_restarts`` points drawn log-uniformly in the bounds with a
seeded generator; the best converged optimum wins (like scikit-learn's ``n_restarts_optimizer``, which
also warns about runs that did not converge).
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from .errors import ConfigError, NumericalError
from .gp import GaussianProcess

log = logging.getLogger("ilosa.training")


def train(X, Y, theta0, bounds, n_restarts: int = 20, seed: int = 0,
          jitter: float = 1e-10, progress: Callable[[int, int, float], None] | None = None) -> GaussianProcess:
    """Return a GP fitted to X (n, 3), Y (n, d) with trained hyperparameters.

    theta0: starting log-hyperparameters (5,); bounds: (5, 2) bounds in *linear*
    units [[s² lo, hi], [l1 lo, hi] ... [σn² lo, hi]].
    progress: called after each optimiser run with (runs done, runs in all = n_restarts + 1, best log
    marginal likelihood so far, -inf while none is finite); it sees the numbers, it changes none.
    """
    # imported here, not at the top: scipy.optimize costs ~0.14 s of every process's start, and the plant, the
    # teacher and the logger import ilosa without ever training
    from scipy.optimize import minimize

    b = np.log(np.asarray(bounds, dtype=float))
    if b.shape != (5, 2) or np.any(b[:, 0] >= b[:, 1]):
        raise ConfigError(f"bounds must be (5, 2) with lower < upper, got {np.asarray(bounds)!r}")
    if int(n_restarts) < 0:
        raise ConfigError(f"n_restarts must be >= 0, got {n_restarts}")
    theta0 = np.clip(np.asarray(theta0, dtype=float), b[:, 0], b[:, 1])
    probe = GaussianProcess.from_theta(theta0, jitter).fit(X, Y)

    def objective(theta):
        lml, grad = probe.log_marginal_likelihood_and_gradient(theta)
        if not np.isfinite(lml):
            return np.inf, np.zeros_like(theta)
        return -lml, -grad

    rng = np.random.default_rng(seed)
    starts = [theta0] + [rng.uniform(b[:, 0], b[:, 1]) for _ in range(int(n_restarts))]
    # (converged, −lml): an optimiser run that reports success beats any that does not; among equals the
    # lower negative likelihood wins. A run that stopped without converging (iteration limit, a failed
    # line search) counts only when no start converged, and then with a warning.
    best_theta, best_key, best_message = None, (False, np.inf), ""
    for i, start in enumerate(starts):
        res = minimize(objective, start, jac=True, method="L-BFGS-B", bounds=b)
        value = float(res.fun)
        if np.isfinite(value):
            key = (bool(res.success), value)
            if best_theta is None or (key[0] and not best_key[0]) or (key[0] == best_key[0] and value < best_key[1]):
                best_theta, best_key, best_message = res.x, key, str(res.message)
        if progress is not None:
            progress(i + 1, len(starts), -best_key[1])
    if best_theta is None:
        raise NumericalError("training failed: the likelihood was not finite from any start")
    if not best_key[0]:
        log.warning("training: no optimiser run converged; keeping the best unconverged one (%s)", best_message)
    return GaussianProcess.from_theta(best_theta, jitter).fit(probe.X, probe.Y)
