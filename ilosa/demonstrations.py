"""Turn kinesthetic demonstrations into GP training data (paper Alg. 1 a)."""

from __future__ import annotations

import numpy as np

from .errors import InputError


def attractor_targets(demo: np.ndarray, lookahead: int) -> np.ndarray:
    """Δx^d(x_t) = x_{min(t+h, T−1)} − x_t for one demonstration (T, 3) [m] → (T, 3) [m].

    The last h samples have no sample h steps ahead; they point to the final sample
    instead, and the final sample gets Δx = 0. The end of a demonstration therefore becomes
    a point where the motion stops, and no recorded sample is discarded.
    """
    T = demo.shape[0]
    ahead = np.minimum(np.arange(T) + lookahead, T - 1)
    return demo[ahead] - demo


def check_demonstrations(demos, joints) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
    """Validate lists of (T_i, 3) positions [m] and optional matching (T_i, 7) joint angles [rad]."""
    if isinstance(demos, np.ndarray) and demos.ndim == 2:
        demos = [demos]
    if not isinstance(demos, (list, tuple)) or len(demos) == 0:
        raise InputError("demonstrations must be a non-empty list of (T, 3) arrays")
    out = []
    for i, d in enumerate(demos):
        a = np.asarray(d, dtype=float)
        if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1 or not np.all(np.isfinite(a)):
            raise InputError(f"demonstration {i} must be a finite (T, 3) array with T >= 1, got shape {a.shape}")
        out.append(a)
    if joints is None:
        return out, None
    if isinstance(joints, np.ndarray) and joints.ndim == 2:
        joints = [joints]
    if len(joints) != len(out):
        raise InputError(f"got {len(joints)} joint arrays for {len(out)} demonstrations")
    qs = []
    for i, (q, d) in enumerate(zip(joints, out)):
        a = np.asarray(q, dtype=float)
        if a.shape != (d.shape[0], 7) or not np.all(np.isfinite(a)):
            raise InputError(f"joint array {i} must be finite with shape ({d.shape[0]}, 7), got {a.shape}")
        qs.append(a)
    return out, qs
