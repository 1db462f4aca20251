"""One protocol for the policy query's arithmetic (paper Alg. 1, ll. 21-25), and its numpy implementation.

A query at x (3,) [m] computes, from the state of a :class:`ilosa.Policy` (:class:`QueryInputs`):

    x_s  = (x − x_0) / l,   e_j = (−½|X_s,j|²) + (−½|x_s|²) + X_s,j · x_s,   k_j = s² exp(min(e_j, 0))   (n,)
    μ    = kᵀ α                                        (d,)  exact: every data point, no approximation
    ψ    = T k_Z,   q = ψᵀ M ψ,   w = k_Z ∘ (Tᵀ M ψ)     low-rank variance (ilosa.lowrank), O(r²)
    ∇Σ   = 2 (Σ_j w_j · x − Σ_j w_j z_j) / l²             (3,) [variance unit per m]
    variance = clip(1 − q / s², 0, 1),   ratio = (Σ_max − q) / Σ_max

then the stabilising force f = −α_s ∇Σ clipped at f_max (ilosa.modulation), the modulation of
attractor distance and stiffness by ``ratio`` (:func:`ilosa.modulation.modulate_floats`), and the null-space
attractor q̄ + μ[6:13] with stiffness k_ns (1 − variance); the result is a :class:`PolicyCommand`.

Accuracy contract of any implementation (checked in tests against this module and scikit-learn): the mean
to round-off of the exact kᵀα (relative ~1e-15), the variance within 1e-4 of Σ_max of the exact GP, the
gradient that of the variance it returns (finite differences), and the rest the same function of those.

A :class:`QueryKernel` turns inputs into commands in two steps: ``prepare(inputs)`` once whenever the policy's
state changes (a correction, a goal, a new execution setting), ``query(prepared, x)`` at every tick. The
policy keeps the prepared value and hands ``x`` already checked to be a finite (3,) float64 array. ilosa
holds only :data:`NUMPY_QUERY`; a compiled kernel lives outside this package (numpy/scipy only) and is
handed to :meth:`ilosa.Policy.use_query_kernel` by the process that builds the policy
(``services.query_kernel``).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from .commands import PolicyCommand
from .config import PolicyConfig
from .modulation import modulate_floats, stabilising_force_floats


class QueryInputs(NamedTuple):
    """The arrays and settings one query reads (read-only; a new value whenever any of them changes).

    origin (3,) [m], lengthscales l (3,) [m], Xs (n, 3) scaled inputs (X − origin)/l, Xs_h (n,) −½|Xs|²,
    signal_variance s², max_variance Σ_max = s² + σn², alpha (n, d) dual weights, pivots (r,) int64,
    T (r, r) L_Z⁻¹ (lower), M (r, r) symmetric, Z (r, 3) [m] pivot inputs, inv_l2 (3,) 1/l² [1/m²],
    config, gain α_s (one float or three), q_mean (7,) [rad] or None (no null-space outputs).
    """

    origin: np.ndarray
    lengthscales: np.ndarray
    Xs: np.ndarray
    Xs_h: np.ndarray
    signal_variance: float
    max_variance: float
    alpha: np.ndarray
    pivots: np.ndarray
    T: np.ndarray
    M: np.ndarray
    Z: np.ndarray
    inv_l2: np.ndarray
    config: PolicyConfig
    gain: float | tuple[float, float, float]
    q_mean: np.ndarray | None


@runtime_checkable
class QueryKernel(Protocol):
    """An implementation of the query (module docstring): ``name``, ``prepare(inputs)``, ``query(prepared, x)``."""

    name: str

    def prepare(self, inputs: QueryInputs) -> Any:
        """Whatever :meth:`query` needs, made from ``inputs`` (called once per state of the policy)."""

    def query(self, prepared: Any, x: np.ndarray) -> PolicyCommand:
        """The command at x, a finite (3,) float64 array [m]."""


_NULLSPACE = slice(6, 13)


class NumpyQuery:
    """The query in numpy and Python floats (the reference; the bits ilosa always had)."""

    name = "numpy"

    def prepare(self, inputs: QueryInputs) -> tuple:
        return inputs, tuple(inputs.inv_l2.tolist())

    def query(self, prepared: tuple, x: np.ndarray) -> PolicyCommand:
        p, (lx, ly, lz) = prepared
        c = p.config
        # kernel row from cached scaled coordinates: the factors −½ and 2 are powers of two, so e is bit for
        # bit −½ times the plain |a|² + |b|² − 2a·b (relative error ~1e-15 against ilosa.kernel.covariance_row)
        xs = (x - p.origin) / p.lengthscales
        k = p.Xs_h + (-0.5 * float(xs @ xs))
        k += p.Xs @ xs
        np.minimum(k, 0.0, out=k)
        np.exp(k, out=k)
        k *= p.signal_variance
        mean = k @ p.alpha
        m, xl = mean.tolist(), x.tolist()
        kz = k[p.pivots]
        psi = p.T @ kz
        Mpsi = p.M @ psi
        q = float(psi @ Mpsi)
        w = kz * (Mpsi @ p.T)
        ws = float(w.sum())
        zx, zy, zz = (w @ p.Z).tolist()
        grad = (2.0 * (ws * xl[0] - zx) * lx, 2.0 * (ws * xl[1] - zy) * ly, 2.0 * (ws * xl[2] - zz) * lz)
        variance = min(max(1.0 - q / p.signal_variance, 0.0), 1.0)
        ratio = (p.max_variance - q) / p.max_variance
        # three-vector arithmetic in Python floats, entry by entry as the array forms do it (same bits)
        if c.use_stabilisation:
            f_stable = stabilising_force_floats(grad, p.gain, c.max_stabilising_force)
        else:
            f_stable = (0.0, 0.0, 0.0)
        k_mean = c.k_mean
        dx, K = modulate_floats(m[0:3], [k_mean + m[3], k_mean + m[4], k_mean + m[5]], f_stable, ratio, c)
        ns_q = None if p.q_mean is None else p.q_mean + mean[_NULLSPACE]
        return PolicyCommand(np.array([xl[0] + dx[0], xl[1] + dx[1], xl[2] + dx[2]]), np.array(dx), np.array(K),
                             variance, np.array(f_stable), ns_q, c.nullspace_stiffness * (1.0 - variance))


#: the reference implementation, every policy's kernel until another is handed to it
NUMPY_QUERY = NumpyQuery()
