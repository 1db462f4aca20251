"""The command the controller holds between policy updates, and its sanitiser.

A command is refused (``None`` returned, the previous command stays in force) when
it is malformed: wrong shape, non-finite, a zero quaternion or an unknown mode.
Values that are merely out of range are made safe instead: stiffness is clamped
to ``[0, max_stiffness]``, the attractor is pulled back to at most
``max_attractor_distance`` from the current TCP, the null-space target is clipped
to the joint limits and its stiffness to ``[0, max_nullspace_stiffness]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

MODES = ("impedance", "kinesthetic", "hold")


@dataclass(frozen=True)
class Command:
    """A safe command held by the controller (zero-order hold).

    attractor: (3,) attractor position [m], base frame.
    stiffness: (3,) translational stiffness [N/m] per base axis.
    attractor_quat: (4,) attractor orientation, wxyz.
    nullspace_q: (7,) null-space joint attractor [rad].
    nullspace_stiffness: null-space stiffness [N m/rad].
    mode: one of ``MODES``.
    rotational_stiffness: (3,) rotational stiffness [N m/rad] per base axis, or None: the configured constant.
    """

    attractor: np.ndarray
    stiffness: np.ndarray
    attractor_quat: np.ndarray
    nullspace_q: np.ndarray
    nullspace_stiffness: float
    mode: str
    rotational_stiffness: np.ndarray | None = None


def _vector(value: Any, n: int) -> np.ndarray | None:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        return None
    return arr.copy()


def sanitize(
    attractor: Any,
    stiffness: Any,
    attractor_quat: Any,
    nullspace_q: Any,
    nullspace_stiffness: Any,
    mode: Any,
    *,
    tcp_pos: np.ndarray,
    previous: Command,
    default_nullspace_q: np.ndarray,
    default_nullspace_stiffness: float,
    max_stiffness: float,
    max_distance: float,
    max_nullspace_stiffness: float,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    rotational_stiffness: Any = None,
    max_rotational_stiffness: float = np.inf,
) -> Command | None:
    """A safe :class:`Command` from raw values, or ``None`` if they are malformed.

    ``attractor_quat=None`` keeps the previous orientation target;
    ``nullspace_q=None`` uses ``default_nullspace_q`` at ``default_nullspace_stiffness``;
    ``rotational_stiffness`` (3,) [N m/rad] is clamped to ``[0, max_rotational_stiffness]`` (None: the constant).
    """
    if not isinstance(mode, str) or mode not in MODES:
        return None
    pos = _vector(attractor, 3)
    k = _vector(stiffness, 3)
    if pos is None or k is None:
        return None
    if attractor_quat is None:
        quat = previous.attractor_quat
    else:
        quat = _vector(attractor_quat, 4)
        if quat is None:
            return None
        norm = float(np.linalg.norm(quat))
        if norm < 1e-6:
            return None
        quat = quat / norm
    if nullspace_q is None:
        qn = default_nullspace_q
        kn = default_nullspace_stiffness
    else:
        qn = _vector(nullspace_q, 7)
        if qn is None:
            return None
        qn = np.clip(qn, q_lower, q_upper)
        try:
            kn = float(nullspace_stiffness)
        except (TypeError, ValueError):
            return None
        if not np.isfinite(kn):
            return None
        kn = min(max(kn, 0.0), max_nullspace_stiffness)
    kr = None
    if rotational_stiffness is not None:
        kr = _vector(rotational_stiffness, 3)
        if kr is None:
            return None
        np.clip(kr, 0.0, max_rotational_stiffness, out=kr)
    np.clip(k, 0.0, max_stiffness, out=k)
    delta = pos - tcp_pos
    dist = float(np.linalg.norm(delta))
    if dist > max_distance:
        pos = tcp_pos + delta * (max_distance / dist)
    return Command(pos, k, quat, qn, kn, mode, kr)
