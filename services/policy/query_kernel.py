"""The policy query (:mod:`ilosa.query`) as one numba-compiled call: :data:`COMPILED_QUERY`.

Why here. ``ilosa`` is numpy/scipy only, so it defines the query's arithmetic and accuracy contract
(:class:`ilosa.query.QueryKernel`) and its numpy reference; the processes that build a policy and answer at
1 kHz are services: the policy wing's :class:`services.policy.teaching.TeachingSession` (the policy server),
the in-process experiment runner and the benchmarks hand it this kernel (:meth:`ilosa.Policy.use_query_kernel`).
``sim_bridge`` would be the wrong home: it is the plant, and never holds a policy.

What is compiled. One call does the whole query: the kernel row k (n,) with its exponential, the exact
mean kᵀα (d,), the low-rank variance and its gradient (ilosa.lowrank), the stabilising force, the modulation
of attractor distance and stiffness, and the null-space attractor, into one output vector that the command's
fields view. That replaces ~25 numpy calls of ~0.5-1 µs of Python overhead each, and BLAS gemv calls whose
threads stalled on this machine.

The variance from one triangle. ilosa.lowrank computes q = ψᵀMψ with ψ = T k_Z and the gradient's Tᵀ M ψ,
reading T twice and M once: 2r² doubles (0.7 MB at r = 209, more than this core's 512 KB L2). Here, with
M = U Uᵀ (U upper triangular, a reversed Cholesky factorisation), N = Uᵀ T is lower triangular and

    q = |N k_Z|²,    Tᵀ M ψ = Nᵀ (N k_Z),

so a query reads one packed triangle of r²/2 doubles, twice (the second pass from cache).
``query_jit.variance_factor`` forms N from U and T, never from Tᵀ M T (whose cancellation costs about
cond(L_Z)² digits, which is why ilosa.lowrank does not fold it), in numba loops: no BLAS threads, and the
same bits whatever BLAS kernel numpy runs. It costs O(r³/2), 0.75 ms at r = 209 and 2.0 ms at r = 303 on
this machine, once per factor: ilosa.lowrank replaces M and T on an append and keeps them on a spread or a
goal, and the kernel keeps the last few N by the identity of their (M, T).

Round-off differs from numpy's (other summation orders; no BLAS), within the contract of
:mod:`ilosa.query` (tests: the command against numpy's to 1e-10, mean and variance against scikit-learn,
the gradient against central differences):

- ``exp`` is evaluated here, vectorisable (4 lanes of AVX2), not by libm (~9 ns a call, 45 µs at n = 5000):
  a 64-entry table of 2^(j/64) and a polynomial of degree 6 on |r| ≤ ln2/128
  (:func:`services.policy.query_jit.exp_nonpositive`). Relative error ≤ 2.3e-16 against libm over
  [−708, 0] (tests); below −708 the result is 0 (numpy's exp is < 3.4e-308 there, negligible beside any s²).
- the kernel row, v = N k_Z and everything element-wise are plain loops with no reduction (axpy form),
  vectorised without reassociating anything; the dots (the mean μ_c = αᵀ[c] · k over rows of a C-ordered αᵀ,
  and u = Nᵀ v) are two small functions compiled with numba's one ``reassoc`` flag, so their sums run in
  vector lanes in the vectoriser's order. The bits are the same on every run of one machine's compiled code
  (cache=True compiles for the host), and may differ in the last place on a CPU of another vector width.

The copies (αᵀ, the scaled inputs, in one array of rows) are made by :meth:`CompiledQuery.prepare`, once per
state of the policy (after each correction). Each call writes into a vector numpy makes for it, which the
command's fields view: numba boxing a vector it returned cost ~0.4 µs more a call.

Start-up: this module imports neither numba nor the compiled code (:mod:`services.policy.query_jit`); the first
``prepare`` does (numba's import ~0.35 s of CPU, the cached machine code ~0.35 s). ``cache=True`` compiles
once per machine into ``services/policy/__pycache__`` (a few seconds of CPU, once; a fresh clone pays it in its
first process that prepares a query with this kernel) and every later process loads it from there.
"""

from __future__ import annotations

import threading

import numpy as np

from ilosa.commands import PolicyCommand
from ilosa.query import QueryInputs

_JIT_MODULE = None
_new = object.__new__
_empty = np.empty
_WARMING: threading.Thread | None = None


def _jit():
    """services.policy.query_jit, imported at the first use (its module docstring says why)."""
    global _JIT_MODULE
    if _JIT_MODULE is None:
        from . import query_jit
        _JIT_MODULE = query_jit
    return _JIT_MODULE


def _warm() -> None:
    j = _jit()
    Np = j.variance_factor(np.ones((1, 1)), np.ones((1, 1)))
    j.query(np.zeros(3), np.ones(j.N_PARAMS), np.zeros((17, 1)), np.zeros(1, dtype=np.int64), Np, np.zeros((1, 3)),
            np.empty(j.OUT))


#: (M, T, packed Nᵀ) pairs a kernel keeps: a few policies (a session's, a reloaded one) share one kernel
_FACTORS_KEPT = 4


class CompiledQuery:
    """:class:`ilosa.query.QueryKernel` in one numba call (module docstring)."""

    name = "numba"

    def __init__(self) -> None:
        self._factors: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def warm_in_background(self) -> None:
        """Import numba and load (or, the first time on a machine, compile) the kernel on a daemon thread, once
        per process, so that the first query of a realtime control loop does not spend the 0.7-0.9 s of CPU it
        takes (module docstring) on the control thread. Idempotent; a query before it is done waits for the same
        import."""
        global _WARMING
        if _WARMING is None:
            _WARMING = threading.Thread(target=_warm, name="query-kernel-warm-up", daemon=True)
            _WARMING.start()

    def wait_warm(self, timeout: float = 120.0) -> None:
        """:meth:`warm_in_background`, and wait until it is done (at most ``timeout`` s): a realtime server given a
        policy at start does this before it subscribes, since the warm-up thread holds the GIL for most of its
        0.7-0.9 s of CPU (at load 17 a first tick waited 8.8 s for it in ``services.tools.bench --only process``)."""
        self.warm_in_background()
        _WARMING.join(timeout)

    def prepare(self, inputs: QueryInputs) -> tuple:
        """Parameters packed in one vector, and the arrays in the layouts of the module docstring."""
        p, c = inputs, inputs.config
        j = _jit()
        P = np.zeros(j.N_PARAMS)
        P[j.S2], P[j.SMAX] = p.signal_variance, p.max_variance
        P[j.USE_STAB], P[j.FMAX] = float(bool(c.use_stabilisation)), c.max_stabilising_force
        P[j.KMEAN], P[j.KMIN], P[j.KMAX], P[j.LIM], P[j.THETA] = c.k_mean, c.k_min, c.k_max, c.delta_lim, c.theta
        P[j.ATT_ONLY] = float(c.feedback_mode == "attractor_only")
        P[j.KNS] = c.nullspace_stiffness
        P[j.HAS_NS] = float(p.q_mean is not None)
        P[j.ORIGIN:j.ORIGIN + 3] = p.origin
        P[j.LS:j.LS + 3] = p.lengthscales
        P[j.INV_L2:j.INV_L2 + 3] = p.inv_l2
        P[j.GAIN:j.GAIN + 3] = p.gain
        if p.q_mean is not None:
            P[j.QMEAN:j.QMEAN + 7] = p.q_mean
        n, d = p.alpha.shape
        R = np.empty((4 + d, n))  # the rows the kernel row and the mean read: Xsᵀ, Xs_h, αᵀ
        R[0:3], R[3], R[4:] = p.Xs.T, p.Xs_h, p.alpha.T
        arrays = (P, R, np.ascontiguousarray(p.pivots, dtype=np.int64), self._factor(p.M, p.T),
                  np.ascontiguousarray(p.Z))
        return j.query, arrays, p.q_mean is not None, j.OUT

    def _factor(self, M: np.ndarray, T: np.ndarray) -> np.ndarray:
        """The packed Nᵀ of ``query_jit.variance_factor`` for this M and T, made once per pair: ilosa.lowrank
        replaces both arrays when the factor changes (an append), and keeps them when only the targets do (a
        spread, a goal), so the last few pairs are kept by identity (held here, so an id is never reused)."""
        for m, t, Np in self._factors:
            if m is M and t is T:
                return Np
        Np = _jit().variance_factor(np.ascontiguousarray(M), np.ascontiguousarray(T))
        self._factors = [(M, T, Np), *self._factors[:_FACTORS_KEPT - 1]]
        return Np

    def query(self, prepared: tuple, x: np.ndarray) -> PolicyCommand:
        fn, arrays, has_ns, size = prepared
        if not x.flags.c_contiguous:  # one compiled signature (cached): a strided view would compile another
            x = np.ascontiguousarray(x)
        o = _empty(size)  # a new vector a call: the command's fields are views of it
        fn(x, *arrays, o)
        # the frozen dataclass's __init__ sets each field through object.__setattr__ (~1.4 µs for seven);
        # filling the new instance's __dict__ makes the same object in ~0.6 µs
        c = _new(PolicyCommand)
        d = c.__dict__
        d["attractor"], d["attractor_distance"], d["stiffness"] = o[0:3], o[3:6], o[6:9]
        d["variance"], d["f_stable"] = float(o[9]), o[10:13]
        d["nullspace_q"], d["nullspace_stiffness"] = (o[13:20] if has_ns else None), float(o[20])
        return c


#: the compiled kernel the policy server, the in-process runner and the benchmarks hand their policies
COMPILED_QUERY = CompiledQuery()
