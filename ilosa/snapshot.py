"""What a learned policy is made of, as plain data: :class:`PolicySnapshot`.

:meth:`ilosa.Policy.to_snapshot` takes one (copies, O(n)); :meth:`ilosa.Policy.from_snapshot` rebuilds the
policy from one bit for bit (module docstring of :mod:`ilosa.model_file`: why a refit plus the appends in
order gives the same factor). The file format (:mod:`ilosa.model_file`) writes and reads snapshots and
never sees a policy, so neither module reaches into the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from .config import PolicyConfig
from .gripper import GripperModel


@dataclass(frozen=True)
class RotationSnapshot:
    """A rotation model as plain data: X (n, 3) [m] in the order the points entered, Y and alpha (n, 6),
    n_fit (the first n_fit fitted at once, the rest appended in order), reference q_ref (4,) or None (the held
    orientation), counters n_corrections and n_appended."""

    X: np.ndarray
    Y: np.ndarray
    alpha: np.ndarray
    n_fit: int
    reference: np.ndarray | None
    n_corrections: int = 0
    n_appended: int = 0


@dataclass(frozen=True)
class PolicySnapshot:
    """A policy at one moment (SI units; n points, d outputs).

    config: its :class:`PolicyConfig`; X (n, 3) inputs [m] in the order they entered the GP; Y (n, d)
    targets (Δx [m], K − K_mean [N/m], q − q̄ [rad]); alpha (n, d) = (K+σ²I)⁻¹Y as the policy held it;
    kernel (5,) = [s², l_x, l_y, l_z, σn²] ([m] for the lengthscales); n_fit: the first n_fit points were
    fitted at once, the rest appended one by one in order; nullspace_mean (7,) q̄ [rad] or None;
    alpha_stable: the stabilising gain α (one, or three per axis); hyperparameters: the kernel values by
    name (:attr:`ilosa.Policy.hyperparameters`); n_corrections, n_appended: the feedback counters;
    blas_threads: the BLAS thread counts the factor was built under (:func:`ilosa.lapack.blas_threads`);
    gripper: the learned gripper (:class:`ilosa.gripper.GripperModel`, immutable) or None without one.
    rotation: the learned orientation (:class:`~ilosa.rotation.RotationSnapshot`, ``orientation="learned"``) or None.
    """

    config: PolicyConfig
    X: np.ndarray
    Y: np.ndarray
    alpha: np.ndarray
    kernel: np.ndarray
    n_fit: int
    nullspace_mean: np.ndarray | None = None
    alpha_stable: float | tuple[float, float, float] = 0.0
    hyperparameters: Mapping[str, float] = field(default_factory=dict)
    n_corrections: int = 0
    n_appended: int = 0
    blas_threads: Mapping[str, int] = field(default_factory=dict)
    gripper: GripperModel | None = None
    rotation: RotationSnapshot | None = None

    @property
    def n(self) -> int:
        """Points held."""
        return int(self.X.shape[0])
