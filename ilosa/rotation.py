"""The orientation attractor and the rotational stiffness learned over position (beyond the paper).

``PolicyConfig(orientation="learned")``. A second exact GP (:class:`~ilosa.gp.GaussianProcess`, the same
kernel values as the translational one, its own points) maps the TCP position x (3,) [m] to six outputs:

    columns 0:3  r(x)            rotation vector [rad], base frame: the attractor orientation
                                 q*(x) = exp(r(x)) ⊗ q_ref
    columns 3:6  K_r(x) − K_r,mean  rotational stiffness offsets [N m/rad] per base axis (prior mean K_r,mean)

q_ref (4,) wxyz is the chordal mean of the demonstrations' orientations, and the initial targets are the
demonstrated orientations relative to it, r_i = log(q_i ⊗ q_ref⁻¹): before any correction, q*(x) is the
demonstrated orientation smoothed over position (not the nearest point's, which jumps). Without recorded
orientations q_ref is the orientation held when execution starts, and r = 0 everywhere.

Query at x with the TCP orientation q (4,): d = log(q*(x) ⊗ q⁻¹) (3,) [rad] is the attractor's offset, and
per axis, as :func:`ilosa.modulation.modulate` with f_stable = 0 and Δ_lim = ``rotation_lim``: where
|d_i| > lim, d_i ← sign(d_i)·lim and K_i ← min(K_i |d_i|/lim, K_r,max), so the torque K_i d_i is kept up to
saturation; then where the normalised variance ratio Σ/Σ_max > θ, K ← K (1 − ratio)/(1 − θ). The command is
q_c = exp(d) ⊗ q, within √3·lim of q.

Correction at x with the teleoperated rotation ω (3,) [rad] (eq. 3 applied to rotations): the directional
rule of :func:`ilosa.feedback.interpret_increment` on (ω, d, K_r) with Δ_lim = ``rotation_lim`` gives an
offset increment δ (3,) [rad] (bounded: |d + δ|_i ≤ lim) and a stiffness increment; the new attractor is
q' = exp(d + δ) ⊗ q, i.e. r' = log(q' ⊗ q_ref⁻¹), an increment e_r = r' − r(x) of the rotation vector. Where
the normalised variance of this GP at x exceeds ``append_threshold`` the point (x, [r', K_r + K_inc − K_r,mean])
is appended; otherwise the targets move by y ← y + A⁺e with A = k*ᵀ(K+σ²I)⁻¹, so that μ(x) moves by exactly
e = [e_r, K_inc] and q*(x) becomes q' exactly (up to rounding). Hyperparameters stay fixed.

Rotation vectors compose additively only to first order: r' − r = δ + O(|r||δ|) (Baker-Campbell-Hausdorff);
the exact composition above is what the tests check against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import PolicyConfig
from .errors import InputError
from .feedback import interpret_increment
from .gp import GaussianProcess
from .kernel import covariance_row
from .orientation import quat_error, quat_mean, quat_mul, rotvec_to_quat
from .snapshot import RotationSnapshot

#: the GP's output columns: rotation vector offset [rad], rotational stiffness offset [N m/rad]
ROTATION = slice(0, 3)
ROT_STIFFNESS = slice(3, 6)
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _quat(q, name: str) -> np.ndarray:
    a = np.asarray(q, dtype=float)
    if a.shape != (4,) or not np.isfinite(a).all() or not np.linalg.norm(a) > 1e-6:
        raise InputError(f"{name} must be a finite non-zero (4,) quaternion (w, x, y, z), got {q!r}")
    return a / np.linalg.norm(a)


def _vec(v, name: str, unit: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise InputError(f"{name} must be a finite (3,) vector [{unit}], got {v!r}")
    return a


@dataclass(frozen=True)
class RotationCommand:
    """The orientation half of one command.

    quat: commanded attractor orientation (4,) wxyz; offset: its rotation vector from the TCP orientation
    (3,) [rad], |offset_i| ≤ rotation_lim; learned: the unbounded q*(x) (4,); stiffness: K_r (3,) [N m/rad] in
    [0, K_r,max]; variance: normalised variance of the rotation GP at x, in [0, 1].
    """

    quat: np.ndarray
    offset: np.ndarray
    learned: np.ndarray
    stiffness: np.ndarray
    variance: float


@dataclass(frozen=True)
class RotationCorrection:
    """Outcome of one rotation input: appended (else spread), offset increment δ (3,) [rad] of the attractor
    relative to the TCP, rotation-vector increment e_r (3,) [rad] of r(x), stiffness increment (3,) [N m/rad]."""

    appended: bool
    offset_increment: np.ndarray
    rotation_increment: np.ndarray
    stiffness_increment: np.ndarray


class RotationModel:
    """The learned orientation attractor and rotational stiffness (module docstring). Build with :meth:`fit`."""

    def __init__(self, gp: GaussianProcess, config: PolicyConfig, reference: np.ndarray | None,
                 n_corrections: int = 0, n_appended: int = 0) -> None:
        self._gp, self._config = gp, config
        self._ref = None if reference is None else _quat(reference, "reference")
        self.n_corrections, self.n_appended = int(n_corrections), int(n_appended)

    @classmethod
    def fit(cls, X, quats, kernel: GaussianProcess, config: PolicyConfig) -> "RotationModel":
        """From the demonstrated positions X (n, 3) [m] and orientations quats (n, 4) wxyz (or None), with the
        kernel values (lengthscales, signal and noise variance, jitter) of ``kernel``."""
        X = np.asarray(X, dtype=float)
        gp = GaussianProcess(kernel.lengthscales, kernel.signal_variance, kernel.noise_variance, kernel.jitter)
        Y = np.zeros((X.shape[0], 6))
        ref = None
        if quats is not None:
            Q = np.asarray(quats, dtype=float)
            if Q.shape != (X.shape[0], 4) or not np.isfinite(Q).all():
                raise InputError(f"orientations must be a finite ({X.shape[0]}, 4) array, got shape {Q.shape}")
            ref = quat_mean(Q)
            Y[:, ROTATION] = [quat_error(q / np.linalg.norm(q), ref) for q in Q]
        gp.fit(X, Y)
        return cls(gp, config, ref)

    @property
    def gp(self) -> GaussianProcess:
        """The rotation GP (read it, do not modify it)."""
        return self._gp

    @property
    def reference(self) -> np.ndarray | None:
        """q_ref (4,) wxyz (a copy), or None: the orientation held at the start of execution."""
        return None if self._ref is None else self._ref.copy()

    @property
    def size(self) -> int:
        return self._gp.n

    def _at(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self._gp
        k = covariance_row(x, g.X, g.inv_l2, g.signal_variance)
        return k, k @ g.alpha

    def _reference(self, held) -> np.ndarray:
        if self._ref is not None:
            return self._ref
        return _IDENTITY if held is None else _quat(held, "held orientation")

    def learned(self, x, held=None) -> np.ndarray:
        """q*(x) = exp(r(x)) ⊗ q_ref (4,) at x (3,) [m]; ``held`` is q_ref when the model has none."""
        _, mean = self._at(_vec(x, "x", "m"))
        return quat_mul(rotvec_to_quat(mean[ROTATION]), self._reference(held))

    def query(self, x, quat, held=None) -> RotationCommand:
        """The orientation command at position x (3,) [m] with the TCP orientation ``quat`` (4,) (module
        docstring); ``held``: the orientation held at the start of execution (q_ref of a model without one)."""
        x, q = _vec(x, "x", "m"), _quat(quat, "quat")
        c, g = self._config, self._gp
        k, mean = self._at(x)
        target = quat_mul(rotvec_to_quat(mean[ROTATION]), self._reference(held))
        d = quat_error(target, q)
        K = np.clip(c.kr_mean + mean[ROT_STIFFNESS], c.kr_min, c.kr_max)
        lim = c.rotation_lim
        out = np.abs(d) > lim
        K = np.where(out & (K > 0), np.minimum(K * np.abs(d) / lim, c.kr_max), K)
        d = np.where(out, np.sign(d) * lim, d)
        l = g.forward(k)
        quad = float(l @ l)
        ratio = min(max((g.max_variance - quad) / g.max_variance, 0.0), 1.0)
        if ratio > c.theta:
            K = K * (1.0 - ratio) / (1.0 - c.theta)
        variance = min(max(1.0 - quad / g.signal_variance, 0.0), 1.0)
        return RotationCommand(quat_mul(rotvec_to_quat(d), q), d, target, K, variance)

    def correct(self, x, rotation, quat, held=None) -> RotationCorrection:
        """Apply the teleoperated rotation ω (3,) [rad] at x (3,) [m] with the TCP orientation ``quat`` (4,).

        Zero ω changes nothing and is not counted. Otherwise appended where the normalised variance exceeds
        ``append_threshold``, else spread by eq. 3 (module docstring); O(n²).
        """
        x, omega, q = _vec(x, "x", "m"), _vec(rotation, "rotation", "rad"), _quat(quat, "quat")
        zeros = np.zeros(3)
        if not np.any(omega):
            return RotationCorrection(False, zeros, zeros.copy(), zeros.copy())
        c, g = self._config, self._gp
        k, mean = self._at(x)
        ref = self._reference(held)
        target = quat_mul(rotvec_to_quat(mean[ROTATION]), ref)
        d = quat_error(target, q)
        K = np.clip(c.kr_mean + mean[ROT_STIFFNESS], c.kr_min, c.kr_max)
        d_inc, k_inc = interpret_increment(omega, d, K, c.rotation_lim, c.kr_mean, c.kr_min, c.kr_max)
        r_new = quat_error(quat_mul(rotvec_to_quat(d + d_inc), q), ref)
        e_r = r_new - mean[ROTATION]
        l = g.forward(k)
        appended = min(max(1.0 - float(l @ l) / g.signal_variance, 0.0), 1.0) > c.append_threshold
        if appended:
            g.append(x, np.r_[r_new, K + k_inc - c.kr_mean])
        else:  # eq. 3: y ← y + A⁺e, A = k*ᵀ(K+σ²I)⁻¹, A⁺ = Aᵀ/|A|²
            s = g.solved(k, forward=l)
            w = s.Wv
            g.shift_targets(g.solved(w), np.r_[e_r, k_inc], float(w @ w))
        self.n_corrections += 1
        self.n_appended += int(appended)
        return RotationCorrection(bool(appended), d_inc, e_r, k_inc)

    # ----------------------------------------------------------------------------------------- snapshots
    def to_snapshot(self) -> RotationSnapshot:
        g = self._gp
        return RotationSnapshot(np.array(g.X), np.array(g.Y), np.array(g.alpha), g.n_fit, self.reference,
                                self.n_corrections, self.n_appended)

    @classmethod
    def from_snapshot(cls, snap: RotationSnapshot, kernel: GaussianProcess, config: PolicyConfig) -> "RotationModel":
        """The model of a snapshot, bit for bit: one fit of X[:n_fit], each later point appended in order (the
        same factor), then its Y and α installed (as :meth:`ilosa.Policy.from_snapshot`)."""
        gp = GaussianProcess(kernel.lengthscales, kernel.signal_variance, kernel.noise_variance, kernel.jitter)
        X, Y, n_fit = snap.X, snap.Y, int(snap.n_fit)
        gp.fit(X[:n_fit], Y[:n_fit])
        for i in range(n_fit, X.shape[0]):
            gp.append(X[i], Y[i])
        gp.restore_targets(np.array(Y), np.array(snap.alpha))
        return cls(gp, config, snap.reference, snap.n_corrections, snap.n_appended)
