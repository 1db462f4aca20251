"""Directional feedback interpretation (paper §III-B), per axis.

The teleoperated increment ε [m] is first read as an attractor increment. When the
resulting attractor d = Δx + ε would reach the limit (|d| ≥ Δ_lim) or the stiffness is
already above its prior mean (K > K_mean), the stiffness carries the change instead, from

    (K + K_inc) · Δ_lim = K · |Δx + ε|                    (paper, axis-wise)

saturated to [K_min, K_max]. Both directions are treated alike (only |d| and sign(d) enter).

Two points the paper leaves open, decided here so that the commanded force K·Δx after the
correction equals the force K·(Δx + ε) the user asked for (up to saturation):
  * in the stiffness branch the attractor is set to sign(d)·Δ_lim, where the equation above
    assumes it to be;
  * reverse feedback on a stiffened axis (K > K_mean, |d| small) softens the axis, but not
    below K_mean: once the equation would give less than K_mean, the stiffness stops at
    K_mean and the attractor moves to K·d/K_mean (then |Δx| < Δ_lim), so further feedback
    moves the attractor again as in the unstiffened case.
In the "attractor_only" ablation the increment always goes to the attractor, unbounded (the command
is bounded by the modulation: the same force ceiling K_max·Δ_lim as ILoSA, ilosa.modulation).
"""

from __future__ import annotations

import numpy as np

from .config import PolicyConfig


def interpret_feedback(feedback: np.ndarray, delta_x: np.ndarray, stiffness: np.ndarray,
                       config: PolicyConfig) -> tuple[np.ndarray, np.ndarray]:
    """Return (attractor increment Δx_inc (3,) [m], stiffness increment K_inc (3,) [N/m]).

    feedback: ε (3,) [m]; delta_x: current GP attractor distance Δx (3,) [m];
    stiffness: current GP stiffness K (3,) [N/m] (clipped to [K_min, K_max] here).
    """
    if config.feedback_mode == "attractor_only":
        eps = np.asarray(feedback, dtype=float)
        return eps.copy(), np.zeros_like(eps)
    return interpret_increment(feedback, delta_x, stiffness, config.delta_lim, config.k_mean, config.k_min,
                               config.k_max)


def interpret_increment(feedback: np.ndarray, delta: np.ndarray, stiffness: np.ndarray, lim: float,
                        k_mean: float, k_min: float, k_max: float) -> tuple[np.ndarray, np.ndarray]:
    """The directional rule of :func:`interpret_feedback` ("ilosa" mode) on plain bounds, any units.

    feedback ε (3,), delta the current attractor offset d (3,) and lim Δ_lim in one unit ([m] for the
    translational attractor, [rad] per axis of a rotation vector for the orientation attractor,
    :mod:`ilosa.rotation`); stiffness K (3,) and k_mean, k_min, k_max in another ([N/m] or [N m/rad]).
    Returns (offset increment (3,), stiffness increment (3,)).
    """
    eps = np.asarray(feedback, dtype=float)
    dx = np.asarray(delta, dtype=float)
    K = np.clip(np.asarray(stiffness, dtype=float), k_min, k_max)
    d = dx + eps
    stiff_branch = (np.abs(d) >= lim) | (K > k_mean)
    k_eq = K * np.abs(d) / lim
    soften_to_mean = stiff_branch & (K > k_mean) & (k_eq < k_mean)
    k_new = np.where(soften_to_mean, k_mean, np.clip(k_eq, k_min, k_max))
    dx_new = np.where(soften_to_mean, K * d / k_mean, np.sign(d) * lim)
    dx_inc = np.where(stiff_branch, dx_new - dx, eps)
    k_inc = np.where(stiff_branch, k_new - K, 0.0)
    return dx_inc, k_inc
