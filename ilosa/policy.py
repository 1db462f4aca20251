"""The ILoSA policy: attractor, stiffness and null-space GPs with corrections (paper Alg. 1).

One GaussianProcess holds all outputs, since they share inputs and kernel:
columns 0:3 attractor distance Δx [m], 3:6 stiffness offsets K − K_mean [N/m] (the
stiffness GP has prior mean K_mean), 6:13 joint-angle offsets q − q̄ [rad] (null-space GP,
prior mean q̄ = mean demonstrated joint angles; present only when joints are given).

Cost: ``query`` is O(n) for the means plus O(r²) for the variance and its gradient
(``LowRankVariance``, r pivots, independent of n once the workspace is covered);
``correct`` and ``mark_goal`` are O(n²) below ``config.lowrank_spread_from`` points: triangular passes over the
exact factor (a correction decides with one, appends with two more, spreads with three more); from there on
a spread is O(n r) (``LowRankVariance.variance_bounds``) and only an append reads the factor.
"""

from __future__ import annotations

import numpy as np

from .commands import CorrectionResult, PolicyCommand, PolicyCommandBatch
from .config import PolicyConfig
from .demonstrations import attractor_targets, check_demonstrations
from .errors import ConfigError, IlosaError, InputError, ModelFileError
from .feedback import interpret_feedback
from .gp import GaussianProcess
from .gripper import GripperCommand, GripperConfig, GripperModel
from .kernel import covariance_row, cross_covariance
from .lapack import blas_threads, using_blas_threads
from .lowrank import LowRankVariance
from .model_file import read_snapshot, write_snapshot
from .modulation import modulate, stabilising_force
from .query import NUMPY_QUERY, QueryInputs, QueryKernel
from .rotation import RotationModel
from .snapshot import PolicySnapshot
from .training import train as train_gp

#: half-width of the band of normalised variance around append_threshold inside which a large-n
#: correction computes the exact variance instead of trusting its bounds (rounding of G's updates)
_DECISION_MARGIN = 1e-6
_GRAD_OFFSETS = np.array([-2.0, -1.5, -1.0, -0.5, 0.5, 1.0, 1.5, 2.0])

# the GP's output columns (module docstring): attractor distance, stiffness offset, joint-angle offset
ATTRACTOR = slice(0, 3)
STIFFNESS = slice(3, 6)
NULLSPACE = slice(6, 13)


def _gain(alpha) -> float | tuple[float, float, float]:
    """A stored α: one finite gain >= 0, or three (per axis); ConfigError otherwise."""
    if isinstance(alpha, (list, tuple, np.ndarray)):
        a = tuple(float(v) for v in alpha)
        if len(a) != 3:
            raise ConfigError(f"alpha_stable must be one gain or three (per axis), got {alpha!r}")
    else:
        a = (float(alpha),)
    if not all(np.isfinite(v) and v >= 0 for v in a):
        raise ConfigError(f"alpha_stable must be finite and >= 0, got {alpha!r}")
    return a if len(a) == 3 else a[0]


def _point(x, name: str = "x") -> np.ndarray:
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (3,):  # the 1 kHz path: no array temporaries
        a, b, c = x.tolist()
        if a - a == 0.0 and b - b == 0.0 and c - c == 0.0:  # finite
            return x
    a = np.asarray(x, dtype=float)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise InputError(f"{name} must be a finite (3,) vector [m], got {np.asarray(x).shape} {x!r}")
    return a


class Policy:
    """ILoSA policy. Build with :meth:`from_demonstrations` or :meth:`load`."""

    def __init__(self, gp: GaussianProcess, config: PolicyConfig, nullspace_mean: np.ndarray | None = None,
                 *, lowrank: LowRankVariance | None = None, alpha_stable: float | None = None,
                 n_corrections: int = 0, n_appended: int = 0, gripper: GripperModel | None = None,
                 rotation: RotationModel | None = None) -> None:
        self._gp = gp
        self._gripper = gripper
        self._rot = rotation  # orientation="learned": the rotation GP (ilosa.rotation), else None
        self._config = config
        self._q_mean = None if nullspace_mean is None else np.asarray(nullspace_mean, dtype=float)
        self._lr = lowrank if lowrank is not None else LowRankVariance(gp, config.lowrank_tolerance)
        self._gain = self._stabilising_gain() if alpha_stable is None else _gain(alpha_stable)
        self._n_corrections = int(n_corrections)
        self._n_appended = int(n_appended)
        self._n_lowrank_spreads = 0  # spreads along the low-rank direction in this process (for tests, benchmarks)
        # scaled coordinates about X[0] for the O(n) kernel row of query(): |a−b|² = |a|² + |b|² − 2a·b
        self._origin = gp.X[0].copy()
        self._Xs = (gp.X - self._origin) / gp.lengthscales
        self._Xs_h = -0.5 * np.einsum("ij,ij->i", self._Xs, self._Xs)  # −½|X_s|²
        self._kernel: QueryKernel = NUMPY_QUERY
        self._prepared: tuple | None = None  # (α, factor version, config, kernel.prepare(query_inputs()))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_demonstrations(cls, demos, joints=None, config: PolicyConfig = PolicyConfig(),
                            seed: int = 0, train: bool = True, progress=None, gripper=None,
                            gripper_config: GripperConfig = GripperConfig(), orientations=None) -> "Policy":
        """Policy from demonstrations: list of (T_i, 3) positions [m], optional (T_i, 7) joints [rad].

        gripper: optional list of (T_i,) hand widths [m] recorded with the positions (clipped into
        [0, gripper_config.open_width]); the policy then learns the gripper along the demonstrations
        (:mod:`ilosa.gripper`, in the trained kernel's metric).
        orientations: optional list of (T_i, 4) TCP orientations wxyz, read only with
        ``config.orientation == "learned"`` (the rotation GP's initial targets, :mod:`ilosa.rotation`).

        train=True maximises the likelihood on the attractor data (L-BFGS-B, config.n_restarts
        seeded restarts from ``seed``); train=False keeps the config's kernel values. ``progress``: see
        :func:`ilosa.training.train`.
        """
        demos, joints = check_demonstrations(demos, joints)
        X = np.vstack(demos)
        D = np.vstack([attractor_targets(d, config.lookahead) for d in demos])
        c = config
        if train:
            bounds = [c.signal_variance_bounds] + [c.lengthscale_bounds] * 3 + [c.noise_variance_bounds]
            theta0 = np.log(np.r_[c.signal_variance, c.lengthscale, c.noise_variance])
            hyper = train_gp(X, D, theta0, bounds, c.n_restarts, seed, c.jitter, progress)
            gp = GaussianProcess(hyper.lengthscales, hyper.signal_variance, hyper.noise_variance, c.jitter)
        else:
            gp = GaussianProcess(c.lengthscale, c.signal_variance, c.noise_variance, c.jitter)
        Y = [D, np.zeros_like(D)]
        q_mean = None
        if joints is not None:
            Q = np.vstack(joints)
            q_mean = Q.mean(0)
            Y.append(Q - q_mean)
        gp.fit(X, np.hstack(Y))
        hand = None
        if gripper is not None:
            if isinstance(gripper, np.ndarray) and gripper.ndim == 1:
                gripper = [gripper]
            widths = [np.asarray(w, dtype=float) for w in gripper]
            if len(widths) != len(demos) or any(w.shape != (d.shape[0],) for w, d in zip(widths, demos)):
                raise InputError(f"gripper widths must be one (T_i,) array per demonstration, got shapes "
                                 f"{[w.shape for w in widths]} for {[d.shape[0] for d in demos]} points")
            # measured widths: a finger's joint limit lets them pass the stroke by a few µm, so clip into it
            hand = GripperModel(X, np.clip(np.concatenate(widths), 0.0, gripper_config.open_width), gp.lengthscales,
                                gripper_config)
        rotation = None
        if config.orientation == "learned":
            rotation = RotationModel.fit(X, None if orientations is None else np.vstack(orientations), gp, config)
        return cls(gp, config, q_mean, gripper=hand, rotation=rotation)

    def _stabilising_gain(self) -> float | tuple[float, float, float]:
        """α = f_max / max|∇Σ| over candidates: up to 64 data points shifted by ±0.5…2 lengthscales per axis.

        With ``config.stabilising_gain == "per_axis"``, one gain per axis, α_i = f_max / max|∂Σ/∂x_i| over the
        same candidates (a tuple of three). Why: for the RBF kernel ∂k/∂x_i = −k (x_i − X_i)/ℓ_i², so
        ∂Σ/∂x_i = 2 k*ᵀ(K+σ²I)⁻¹ k_i (x_i − X_i)/ℓ_i² peaks near ℓ_i/√2 off a point at a height ∝ 1/ℓ_i. One α
        set by the steepest axis leaves the axis with the longest lengthscale ℓ_i only about ℓ_min/ℓ_i of
        f_max: 4.7-6.3 N of 20 N where training put ℓ_x at its 0.2 m bound (finding 2026-12-24, item 4).
        Per axis, each axis's prior reaches f_max at its own steepest candidate; |f| is still clipped at f_max.
        A gain is 0 on an axis whose gradient is 0 at every candidate.
        """
        X = self._gp.X
        idx = np.unique(np.linspace(0, X.shape[0] - 1, min(64, X.shape[0])).astype(int))
        shifts = np.zeros((3 * _GRAD_OFFSETS.size, 3))
        for i in range(3):
            shifts[i * _GRAD_OFFSETS.size:(i + 1) * _GRAD_OFFSETS.size, i] = _GRAD_OFFSETS * self._gp.lengthscales[i]
        C = (X[idx, None, :] + shifts[None]).reshape(-1, 3)
        _, grad = self._lr.quadratic_batch(self._kz_batch(C), C)
        f_max = self._config.max_stabilising_force
        if self._config.stabilising_gain == "per_axis":
            g_axes = np.abs(grad).max(0)
            return tuple(f_max / float(g) if g > 0 else 0.0 for g in g_axes)
        gmax = float(np.sqrt((grad * grad).sum(1)).max())
        return f_max / gmax if gmax > 0 else 0.0

    #: config fields that shape only how the learned data is executed, not the data itself
    EXECUTION_FIELDS = ("use_stabilisation", "max_stabilising_force", "stabilising_gain", "theta",
                        "nullspace_stiffness")

    def configure_execution_inplace(self, **changes) -> None:
        """Change execution-only settings (:attr:`EXECUTION_FIELDS`) of a learned policy, e.g. for ablations.

        The data and hyperparameters stay; α is recomputed when ``max_stabilising_force`` or
        ``stabilising_gain`` changes.
        Any other field is refused with ConfigError, since it would not match the learned data.
        """
        bad = sorted(set(changes) - set(self.EXECUTION_FIELDS))
        if bad:
            raise ConfigError(f"cannot change {', '.join(bad)} of a learned policy; "
                              f"changeable: {', '.join(self.EXECUTION_FIELDS)}")
        self._config = self._config.replace(**changes)
        if "max_stabilising_force" in changes or "stabilising_gain" in changes:
            self._gain = self._stabilising_gain()

    # ---------------------------------------------------------------------- counters
    @property
    def config(self) -> PolicyConfig:
        return self._config

    @property
    def size(self) -> int:
        """Number of points in the database."""
        return self._gp.n

    @property
    def n_corrections(self) -> int:
        """Feedback inputs applied (non-zero corrections and goal marks)."""
        return self._n_corrections

    @property
    def n_appended(self) -> int:
        """Feedback inputs that appended a point (goal marks included)."""
        return self._n_appended

    @property
    def data_efficiency(self) -> float:
        """Share of feedback inputs that modified existing data instead of appending; nan before any input."""
        if self._n_corrections == 0:
            return float("nan")
        return (self._n_corrections - self._n_appended) / self._n_corrections

    @property
    def hyperparameters(self) -> dict[str, float]:
        """Kernel values: signal_variance, lengthscale_x/y/z [m], noise_variance."""
        g = self._gp
        return {"signal_variance": g.signal_variance, "lengthscale_x": float(g.lengthscales[0]),
                "lengthscale_y": float(g.lengthscales[1]), "lengthscale_z": float(g.lengthscales[2]),
                "noise_variance": g.noise_variance}

    @property
    def gp(self) -> GaussianProcess:
        """The exact GP (read it, do not modify it)."""
        return self._gp

    @property
    def stabilising_gain(self) -> float | tuple[float, float, float]:
        """α of f_stable = −α∇Σ [N per variance unit per m] (not the GP's dual weights ``gp.alpha``); a tuple
        (α_x, α_y, α_z) with ``config.stabilising_gain == "per_axis"``."""
        return self._gain

    @property
    def nullspace_mean(self) -> np.ndarray | None:
        """Prior mean q̄ (7,) [rad] of the null-space GP (a copy), or None without null space."""
        return None if self._q_mean is None else self._q_mean.copy()

    @property
    def has_nullspace(self) -> bool:
        return self._q_mean is not None

    @property
    def rotation(self) -> RotationModel | None:
        """The learned orientation attractor and rotational stiffness (``orientation="learned"``), else None."""
        return self._rot

    # ---------------------------------------------------------------------- gripper
    @property
    def gripper(self) -> GripperModel | None:
        """The learned gripper (:class:`ilosa.gripper.GripperModel`, immutable), or None without one."""
        return self._gripper

    def gripper_command(self, x, closed: bool | None = None) -> GripperCommand:
        """The gripper command at x (3,) [m] for a hand last commanded ``closed`` (:meth:`GripperModel.command`);
        InputError when the policy has no gripper."""
        if self._gripper is None:
            raise InputError("this policy has no gripper (demonstrations were given without widths)")
        return self._gripper.command(_point(x), closed)

    def correct_gripper(self, x, closed: bool) -> int:
        """A gripper correction at x (3,) [m] to the state ``closed`` (:meth:`GripperModel.relabelled`): returns
        how many points changed state. The attractor, stiffness and their counters are untouched."""
        if self._gripper is None:
            raise InputError("this policy has no gripper (demonstrations were given without widths)")
        self._gripper, changed = self._gripper.relabelled(_point(x), closed)
        return changed

    # ------------------------------------------------------------------------ query
    def _kz_batch(self, X: np.ndarray) -> np.ndarray:
        g = self._gp
        return cross_covariance(X, self._lr.Z, g.lengthscales, g.signal_variance)

    @property
    def query_kernel(self) -> QueryKernel:
        """The implementation of :meth:`query` (:mod:`ilosa.query`); :data:`ilosa.query.NUMPY_QUERY` by default."""
        return self._kernel

    def use_query_kernel(self, kernel: QueryKernel) -> None:
        """Answer :meth:`query` with ``kernel`` (an :class:`ilosa.query.QueryKernel`, e.g. a compiled one)."""
        if not isinstance(kernel, QueryKernel):
            raise ConfigError(f"a query kernel needs name, prepare(inputs) and query(prepared, x), got {kernel!r}")
        self._kernel, self._prepared = kernel, None

    def query_inputs(self) -> QueryInputs:
        """The current state a query reads (:class:`ilosa.query.QueryInputs`), O(1): views, no copies."""
        g, lr = self._gp, self._lr
        return QueryInputs(self._origin, g.lengthscales, self._Xs, self._Xs_h, g.signal_variance, g.max_variance,
                           g._alpha, lr.pivots, lr.T, lr.M, lr.Z, g.inv_l2, self._config, self._gain, self._q_mean)

    def query(self, x) -> PolicyCommand:
        """The command at end-effector position x (3,) [m] (paper Alg. 1, ll. 21-25; maths in :mod:`ilosa.query`)."""
        x = _point(x)
        p, g = self._prepared, self._gp
        # the prepared state is that of the current targets, factor and settings (each change makes a new
        # α array, bumps the factor's version or replaces the config)
        if p is None or p[0] is not g._alpha or p[1] != g._version or p[2] is not self._config:
            p = self._prepared = (g._alpha, g._version, self._config, self._kernel.prepare(self.query_inputs()))
        return self._kernel.query(p[3], x)

    def query_batch(self, X, chunk: int = 2048) -> PolicyCommandBatch:
        """Vectorised :meth:`query` for X (m, 3) [m]; fields have a leading dimension m."""
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != 3 or not np.isfinite(X).all():
            raise InputError(f"X must be a finite (m, 3) array [m], got shape {X.shape}")
        g, c = self._gp, self._config
        mean = np.empty((X.shape[0], g.alpha.shape[1]))
        q = np.empty(X.shape[0])
        grad = np.empty_like(X)
        for a in range(0, X.shape[0], chunk):
            Xc = X[a:a + chunk]
            mean[a:a + chunk] = cross_covariance(Xc, g.X, g.lengthscales, g.signal_variance) @ g.alpha
            q[a:a + chunk], grad[a:a + chunk] = self._lr.quadratic_batch(self._kz_batch(Xc), Xc)
        variance = np.clip(1.0 - q / g.signal_variance, 0.0, 1.0)
        ratio = (g.max_variance - q) / g.max_variance
        f_stable = (stabilising_force(grad, self._gain, c.max_stabilising_force)
                    if c.use_stabilisation else np.zeros_like(X))
        dx, K = modulate(mean[:, ATTRACTOR], c.k_mean + mean[:, STIFFNESS], f_stable, ratio, c)
        ns_q = None if self._q_mean is None else self._q_mean + mean[:, NULLSPACE]
        return PolicyCommandBatch(X + dx, dx, K, variance, f_stable, ns_q, c.nullspace_stiffness * (1.0 - variance))

    # ------------------------------------------------------------------ corrections
    def correct(self, x, feedback) -> CorrectionResult:
        """Apply a teleoperated attractor increment feedback (3,) [m] at x (3,) [m] (Alg. 1, ll. 12-20).

        Zero feedback changes nothing and is not counted. Otherwise the feedback is
        interpreted per axis (ilosa.feedback), then appended as a new point where the exact
        normalised variance exceeds config.append_threshold, else spread over the targets
        (paper eq. 3 or the kernel rule); hyperparameters stay fixed.

        From n = config.lowrank_spread_from on (pseudoinverse rule), the decision comes from exact
        bounds on the variance (ilosa.lowrank) and a spread moves the targets along the low-rank
        cache's approximation of eq. 3's direction, normalised so that μ(x*) moves by exactly the
        increment; no pass over the factor. Below it, every step is exact eq. 3.
        """
        x = _point(x)
        eps = _point(feedback, "feedback")
        zeros = np.zeros(3)
        if not np.any(eps):
            return CorrectionResult(False, zeros, zeros.copy())
        g, c = self._gp, self._config
        k = covariance_row(x, g.X, g.inv_l2, g.signal_variance)
        mean = k @ g.alpha
        K_gp = np.clip(c.k_mean + mean[STIFFNESS], c.k_min, c.k_max)
        dx_inc, k_inc = interpret_feedback(eps, mean[ATTRACTOR], K_gp, c)
        l = lowrank = None
        if c.correction_rule == "pseudoinverse" and g.n >= c.lowrank_spread_from:
            # exact bounds on the variance, O(n r): the decision is the exact one unless it is within
            # _DECISION_MARGIN of the threshold, where the exact variance is computed
            q_lo, q_hi, lowrank = self._lr.variance_bounds(g, k)
            v_lo, v_hi = 1.0 - q_hi / g.signal_variance, 1.0 - q_lo / g.signal_variance
            if v_lo > c.append_threshold + _DECISION_MARGIN:
                appended = True
            elif v_hi <= c.append_threshold - _DECISION_MARGIN:
                appended = False
            else:
                lowrank = None
        if lowrank is None:
            # L⁻¹k* by the first half of the solve a spread needs (dtrsm, so a spread keeps the bits of
            # eq. 3 as it always was): one pass; |L⁻¹k*|² = k*ᵀ(K+σ²I)⁻¹k*, the exact variance
            l = g.forward(k)
            appended = min(max(1.0 - float(l @ l) / g.signal_variance, 0.0), 1.0) > c.append_threshold
        if appended:  # the block update solves by dtrtrs itself, two more passes
            y = mean.copy()
            y[ATTRACTOR] += dx_inc
            y[STIFFNESS] = K_gp + k_inc - c.k_mean
            self._append(x, y, k)
        else:
            e = np.zeros(g.alpha.shape[1])
            e[ATTRACTOR], e[STIFFNESS] = dx_inc, k_inc
            if lowrank is not None:  # low-rank direction v = Φa, exact dual weights G a: μ(x*) moves by e
                g.shift_targets(lowrank, e, float(k @ lowrank.Wv))
                self._n_lowrank_spreads += 1
            else:
                s = g.solved(k, forward=l)  # Aᵀ = (K+σ²I)⁻¹ k* = L⁻ᵀl, one more pass: both rules' weights
                if c.correction_rule == "pseudoinverse":
                    self._spread(s, e)
                else:  # kernel rule: y ← y + k* eᵀ/Σ_max
                    g.shift_targets(s, e, g.max_variance)
        self._n_corrections += 1
        self._n_appended += int(appended)
        return CorrectionResult(bool(appended), dx_inc, k_inc)

    def mark_goal(self, x) -> CorrectionResult:
        """Append x (3,) [m] as a goal: Δx = 0 and stiffness config.goal_stiffness on every axis."""
        x = _point(x)
        g, c = self._gp, self._config
        k = covariance_row(x, g.X, g.inv_l2, g.signal_variance)
        mean = k @ g.alpha
        y = mean.copy()
        y[ATTRACTOR] = 0.0
        y[STIFFNESS] = c.goal_stiffness - c.k_mean
        self._append(x, y, k)
        if c.goal_rule == "exact":  # make the label hold: spread the residual at x with eq. 3
            k2 = covariance_row(x, g.X, g.inv_l2, g.signal_variance)
            residual = np.zeros(g.alpha.shape[1])
            residual[:6] = y[:6] - k2 @ g.alpha[:, :6]
            self._spread(g.solved(k2), residual)
        self._n_corrections += 1
        self._n_appended += 1
        K_gp = np.clip(c.k_mean + mean[STIFFNESS], c.k_min, c.k_max)
        return CorrectionResult(True, -mean[ATTRACTOR], c.goal_stiffness - K_gp)

    def _spread(self, s, e: np.ndarray) -> None:
        """Paper eq. 3: y ← y + A⁺e with A = k*ᵀ(K+σ²I)⁻¹ (1×n), so μ(x) moves by exactly e (d,).

        s = gp.solved(k*), so s.Wv = Aᵀ; A⁺ = Aᵀ/|A|², and α moves by (K+σ²I)⁻¹Aᵀ eᵀ/|A|².
        """
        g = self._gp
        w = s.Wv  # Aᵀ
        ww = float(w @ w)
        g.shift_targets(g.solved(w), e, ww)

    def _append(self, x: np.ndarray, y: np.ndarray, k: np.ndarray) -> None:
        n = self._gp.n
        schur = self._gp.append(x, y)
        # from lowrank_spread_from on a new pivot's dual weights come from the block inverse, O(n r), not two passes
        self._lr.append(self._gp, k, schur, solve_pivot=n < self._config.lowrank_spread_from)
        xs = (x - self._origin) / self._gp.lengthscales
        self._Xs = np.vstack([self._Xs, xs])
        self._Xs_h = np.append(self._Xs_h, -0.5 * (xs @ xs))

    # ------------------------------------------------------------------- snapshots and model files
    def to_snapshot(self) -> PolicySnapshot:
        """The policy now, as plain data (:class:`~ilosa.snapshot.PolicySnapshot`), O(n): the arrays are copies.

        So that a caller may write the file later or elsewhere (:func:`ilosa.model_file.write_snapshot`) while
        the policy goes on changing (corrections update Y and α in place). The low-rank cache drops its spread
        factor (``LowRankVariance.restart_spread_factor``), so that from here on this policy and one rebuilt
        from the snapshot (plus the journal) answer bit for bit alike.
        """
        g = self._gp
        self._lr.restart_spread_factor()
        return PolicySnapshot(
            config=self._config, X=np.array(g.X), Y=np.array(g.Y), alpha=np.array(g.alpha),
            kernel=np.r_[g.signal_variance, g.lengthscales, g.noise_variance], n_fit=g.n_fit,
            nullspace_mean=self.nullspace_mean, alpha_stable=self._gain, hyperparameters=self.hyperparameters,
            n_corrections=self._n_corrections, n_appended=self._n_appended, blas_threads=blas_threads(),
            gripper=self._gripper, rotation=None if self._rot is None else self._rot.to_snapshot())

    @classmethod
    def from_snapshot(cls, snap: PolicySnapshot) -> "Policy":
        """The policy of a snapshot, bit for bit: one fit of X[:n_fit], then each later point appended in order
        (the same factor and cache as the policy it was taken from), under the BLAS thread counts it records
        (OpenBLAS's threaded dpotrf sums in a thread-count-dependent order); then its Y and α installed."""
        s2, lx, ly, lz, sn2 = (float(v) for v in snap.kernel)
        X, Y, n_fit = snap.X, snap.Y, snap.n_fit
        with using_blas_threads(snap.blas_threads):
            gp = GaussianProcess([lx, ly, lz], s2, sn2, snap.config.jitter).fit(X[:n_fit], Y[:n_fit])
            policy = cls(gp, snap.config, snap.nullspace_mean, alpha_stable=snap.alpha_stable,
                         n_corrections=snap.n_corrections, n_appended=snap.n_appended, gripper=snap.gripper)
            for i in range(n_fit, X.shape[0]):
                k = covariance_row(X[i], gp.X, gp.inv_l2, gp.signal_variance)
                policy._append(X[i], Y[i], k)
            if snap.rotation is not None:
                policy._rot = RotationModel.from_snapshot(snap.rotation, gp, snap.config)
        gp.restore_targets(np.array(Y, order="K"), np.array(snap.alpha, order="K"))
        return policy

    def save(self, path) -> None:
        """Write the policy to ``path`` (format in ilosa.model_file)."""
        write_snapshot(self.to_snapshot(), path)

    @classmethod
    def load(cls, path) -> "Policy":
        """Read a policy written by :meth:`save`; raises ModelFileError on a bad file."""
        snap = read_snapshot(path)
        try:
            return cls.from_snapshot(snap)
        except ModelFileError:
            raise
        except (IlosaError, KeyError, TypeError, ValueError, IndexError) as exc:
            raise ModelFileError(f"{path}: invalid content ({exc})") from exc
