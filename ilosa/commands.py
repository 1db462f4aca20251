"""Small frozen values returned by the policy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PolicyCommand:
    """What the impedance controller needs for one tick.

    attractor: x + Δx (3,) [m]; attractor_distance: Δx (3,) [m], |Δx_i| ≤ Δ_lim;
    stiffness: K_s (3,) [N/m] in [0, K_max]; variance: normalised (Σ − σn²)/(Σ_max − σn²) in [0, 1];
    f_stable: stabilising force (3,) [N] (already folded into attractor and stiffness);
    nullspace_q: joint-space attractor (7,) [rad] or None; nullspace_stiffness: scalar.
    """

    attractor: np.ndarray
    attractor_distance: np.ndarray
    stiffness: np.ndarray
    variance: float
    f_stable: np.ndarray
    nullspace_q: np.ndarray | None
    nullspace_stiffness: float


@dataclass(frozen=True)
class PolicyCommandBatch:
    """The fields of PolicyCommand for m query points: (m, 3), (m,), (m, 7) or None."""

    attractor: np.ndarray
    attractor_distance: np.ndarray
    stiffness: np.ndarray
    variance: np.ndarray
    f_stable: np.ndarray
    nullspace_q: np.ndarray | None
    nullspace_stiffness: np.ndarray


@dataclass(frozen=True)
class CorrectionResult:
    """Outcome of one feedback input.

    appended: a new point was added (else the correction was spread over existing targets);
    attractor_increment: Δx_inc (3,) [m]; stiffness_increment: K_inc (3,) [N/m].
    """

    appended: bool
    attractor_increment: np.ndarray
    stiffness_increment: np.ndarray
