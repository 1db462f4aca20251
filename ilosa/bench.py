"""Benchmark: ``python -m ilosa.bench`` prints query, correction, model-file and memory tables.

Data: four random smooth 3-D curves (sums of sines, fixed seed) spanning about 0.5 m, with n
points in total, kernel fixed at the paper's defaults (no training, to keep the run short).
Every table puts a baseline measured in the same run beside ours, with the ratio:

1. Query: median and p99 of one full ``Policy.query`` (6 means + null space, variance, variance
   gradient, stabilisation, modulation) against scikit-learn's ``predict(return_std=True)`` for
   one point on the same data and kernel.
2. Correction: 30 ``Policy.correct`` calls that spread (at a data point, paper eq. 3), after 5 untimed
   ones; 30 more spreads, each after 50 untimed queries ("between queries", as in a running session);
   and 30 that append (far from the data), against the previous method re-implemented here
   (:class:`CopyOnAppend`: the GP part of the old ``correct``, which solved (K+σ²I)⁻¹k* three times
   to spread and copied the whole factor to append; its low-rank-cache update is left out, so the
   baseline is flattered).
3. Model file: bytes of the file written by ``Policy.save`` against the bytes the version-1 file
   (factor and cache stored) would have held for the same policy, and the time to load it.
4. Memory: resident set (now, and the peak) of a fresh process that loads the largest model,
   answers queries and one correction (``--rss-child``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.linalg import cho_solve, solve_triangular

from .config import PolicyConfig
from .feedback import interpret_feedback
from .kernel import covariance_row
from .lapack import solve_lower_trtrs
from .policy import ATTRACTOR, STIFFNESS, Policy

SIZES = (250, 500, 1000, 5000, 10000)


def demonstration_curves(n: int, n_curves: int = 4, seed: int = 0) -> list[np.ndarray]:
    """n points on n_curves smooth random curves around (0.45, 0, 0.35) m."""
    rng = np.random.default_rng(seed)
    sizes = np.full(n_curves, n // n_curves)
    sizes[: n % n_curves] += 1
    curves = []
    for T in sizes:
        t = np.linspace(0.0, 1.0, T)[:, None]
        amp = rng.normal(scale=0.1, size=(4, 3))
        phase = rng.uniform(0, np.pi, size=(4, 3))
        x = np.array([0.45, 0.0, 0.35]) + sum(amp[j] * np.sin((j + 1) * 0.5 * np.pi * t + phase[j]) for j in range(4))
        curves.append(x + rng.normal(scale=0.002, size=x.shape))
    return curves


def bench_policy(n: int, seed: int = 0, config: PolicyConfig = PolicyConfig()) -> Policy:
    demos = demonstration_curves(n, seed=seed)
    joints = [np.tile(np.linspace(-1, 1, 7), (d.shape[0], 1)) + 0.1 * d[:, :1] for d in demos]
    return Policy.from_demonstrations(demos, joints, config=config, train=False)


class CopyOnAppend:
    """The GP part of the previous ``Policy.correct`` (pseudoinverse rule), as the baseline.

    State: X (n, 3), Y (n, d), α (n, d) and a contiguous (n, n) factor L. Spreading solved
    (K+σ²I)⁻¹k* for the variance, again inside the spread, and (K+σ²I)⁻¹w for α; appending copied
    L into a new (n+1, n+1) array.
    """

    def __init__(self, policy: Policy) -> None:
        g = policy.gp
        # order="K": α keeps its memory layout (Fortran after a fit), on which the bits of k @ α depend
        self.X, self.Y, self.alpha = (np.array(a, order="K") for a in (g.X, g.Y, g.alpha))
        self.L = np.asfortranarray(g.L)
        self.s2, self.sn2, self.jitter, self.inv_l2 = g.signal_variance, g.noise_variance, g.jitter, g.inv_l2
        self.config = policy.config

    def correct(self, x: np.ndarray, eps: np.ndarray) -> bool:
        c, L = self.config, self.L
        k = covariance_row(x, self.X, self.inv_l2, self.s2)
        mean = k @ self.alpha
        w = cho_solve((L, True), k, check_finite=False)
        variance = min(max(1.0 - float(k @ w) / self.s2, 0.0), 1.0)
        K_gp = np.clip(c.k_mean + mean[STIFFNESS], c.k_min, c.k_max)
        dx_inc, k_inc = interpret_feedback(eps, mean[ATTRACTOR], K_gp, c)
        if variance > c.append_threshold:
            y = mean.copy()
            y[ATTRACTOR] += dx_inc
            y[STIFFNESS] = K_gp + k_inc - c.k_mean
            l = solve_triangular(L, k, lower=True, check_finite=False)
            cc = self.s2 + self.sn2 + self.jitter - float(l @ l)
            b = solve_triangular(L, l, lower=True, trans="T", check_finite=False)
            n = L.shape[0]
            L2 = np.zeros((n + 1, n + 1), order="F")
            L2[:n, :n] = L
            L2[n, :n] = l
            L2[n, n] = np.sqrt(cc)
            r = y - k @ self.alpha
            alpha = np.empty((n + 1, self.alpha.shape[1]))
            alpha[:n] = self.alpha - np.outer(b, r / cc)
            alpha[n] = r / cc
            self.L, self.alpha = L2, alpha
            self.X, self.Y = np.vstack([self.X, x]), np.vstack([self.Y, y])
            return True
        e = np.zeros(self.alpha.shape[1])
        e[ATTRACTOR], e[STIFFNESS] = dx_inc, k_inc
        w = cho_solve((L, True), k, check_finite=False)
        ww = float(w @ w)
        self.Y = self.Y + np.outer(w / ww, e)
        self.alpha = self.alpha + np.outer(cho_solve((L, True), w, check_finite=False) / ww, e)
        return False


#: untimed spreads before the timed corrections of each method
WARM_SPREADS = 5
#: queries before each spread of the "between queries" column (50 ms of a 1 kHz loop)
QUERIES_BETWEEN = 50


def _stats(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def _time(fn, args_list, between=None) -> tuple[float, float]:
    """p50 and p99 [µs] of ``fn(*a)`` for each ``a``; ``between()``, if given, runs untimed before each call."""
    out = []
    for a in args_list:
        if between is not None:
            between()
        t0 = time.perf_counter()
        fn(*a)
        out.append(time.perf_counter() - t0)
    return _stats(out)


def _version1_bytes(policy: Policy) -> int:
    """Array bytes the version-1 file stored for ``policy``: X, Y, α, packed L, the cache, kernel, q̄."""
    g, lr, n = policy.gp, policy._lr, policy.size
    return int(g.X.nbytes + g.Y.nbytes + g.alpha.nbytes + 8 * n * (n + 1) // 2 + lr.pivots.size * 8 + lr.phi.nbytes
               + lr.M.nbytes + lr.T.nbytes + 5 * 8 + 7 * 8)


def _rss_child(path: str) -> int:
    """Load ``path``, answer 200 queries and one correction, print VmRSS / VmHWM [kB] as JSON."""
    p = Policy.load(path)
    X = p.gp.X
    for i in range(200):
        p.query(X[(37 * i) % len(X)] + 0.01)
    p.correct(X[3], np.array([0.002, 0.0, 0.0]))
    status = Path("/proc/self/status").read_text().splitlines()
    mem = {line.split(":")[0]: int(line.split()[1]) for line in status if line.startswith(("VmRSS", "VmHWM"))}
    sys.stdout.write(json.dumps({"n": p.size, **mem}) + "\n")
    return 0


def run(sizes=SIZES, n_query: int = 2000, n_sklearn: int = 200, seed: int = 0,
        config: PolicyConfig = PolicyConfig(), memory: bool = True) -> tuple[list[dict], dict | None]:
    """Measure and return one row per size (times in µs) and the memory figures of the largest size."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    cfg = config
    rows = []
    rng = np.random.default_rng(seed + 1)
    tmp = tempfile.TemporaryDirectory(prefix="ilosa-bench-")
    mem = None
    for n in sizes:
        t0 = time.perf_counter()
        policy = bench_policy(n, seed, cfg)
        t_fit = time.perf_counter() - t0
        X = policy.gp.X
        kernel = (ConstantKernel(cfg.signal_variance, "fixed") * RBF(list(cfg.lengthscale), "fixed")
                  + WhiteKernel(cfg.noise_variance, "fixed"))
        t0 = time.perf_counter()
        sk = GaussianProcessRegressor(kernel, alpha=cfg.jitter, optimizer=None).fit(X, policy.gp.Y[:, :6])
        t_skfit = time.perf_counter() - t0
        Q = X[rng.integers(0, n, 256)] + rng.normal(scale=0.01, size=(256, 3))
        for q in Q[:20]:
            policy.query(q)
        tq = _time(policy.query, [(Q[i % 256],) for i in range(n_query)])
        ts = _time(lambda q: sk.predict(q[None], return_std=True), [(Q[i % 256],) for i in range(n_sklearn)])
        del sk
        # corrections: the same inputs for ours and for the previous method on its own copy of the state;
        # WARM_SPREADS untimed spreads first, as a teleoperated stream runs them back to back (the first few
        # after a pause ran 3-6x slower on this machine, for either method)
        n_correct = 30
        old = CopyOnAppend(policy)
        eps = np.array([0.002, -0.001, 0.0])
        warm_in = [(X[i], eps) for i in rng.integers(0, n, WARM_SPREADS)]
        spread_in = [(X[i], eps) for i in rng.integers(0, n, n_correct)]
        far = X[rng.integers(0, n, n_correct)] + rng.choice([-1.0, 1.0], size=(n_correct, 3)) * 0.4
        append_in = [(x, eps) for x in far]
        # and the same spreads again, each after QUERIES_BETWEEN queries of ours (a session's loop between two
        # SpaceNavigator inputs), which leave the caches and the core as a running session does
        between_in = [(X[i], eps) for i in rng.integers(0, n, n_correct)]

        def queries():
            for q in Q[:QUERIES_BETWEEN]:
                policy.query(q)

        for a in warm_in:
            old.correct(*a)
        tc_old = _time(old.correct, spread_in)
        tb_old = _time(old.correct, between_in, queries)
        ta_old = _time(old.correct, append_in)
        del old
        for a in warm_in:
            policy.correct(*a)
        n0, s0 = policy.n_appended, policy._n_lowrank_spreads
        tc = _time(policy.correct, spread_in)
        lowrank_spreads = policy._n_lowrank_spreads - s0
        tb = _time(policy.correct, between_in, queries)
        ta = _time(policy.correct, append_in)
        # the floor of an exact O(n²) step: one triangular pass over the n²/2 factor, same run
        kx = covariance_row(X[0] + 0.01, policy.gp.X, policy.gp.inv_l2, policy.gp.signal_variance)
        n_correct_n = policy.size
        buf = policy.gp._Lbuf
        tp = _time(lambda v: solve_lower_trtrs(buf, n_correct_n, v.copy()), [(kx,)] * n_correct)
        tp_m = _time(policy.gp.forward, [(kx,)] * n_correct)
        path = os.path.join(tmp.name, f"policy-{n}.npz")
        policy.save(path)
        t0 = time.perf_counter()
        Policy.load(path)
        t_load = time.perf_counter() - t0
        rows.append({"n": n, "rank": policy._lr.rank, "fit_s": t_fit, "sk_fit_s": t_skfit, "query": tq,
                     "sklearn": ts, "spread": tc, "spread_old": tc_old, "between": tb, "between_old": tb_old,
                     "append": ta, "append_old": ta_old,
                     "appended": policy.n_appended - n0, "lowrank_spreads": lowrank_spreads,
                     "n_correct": n_correct, "one_pass": tp, "one_pass_dtrsm": tp_m, "file_bytes": os.path.getsize(path),
                     "v1_bytes": _version1_bytes(policy), "load_s": t_load})
        del policy
        if memory and n == max(sizes):
            out = subprocess.run([sys.executable, "-m", "ilosa.bench", "--rss-child", path], capture_output=True,
                                 text=True, check=True, timeout=1800)
            mem = json.loads(out.stdout)
    tmp.cleanup()
    return rows, mem


def format_tables(rows: list[dict], mem: dict | None) -> str:
    L = ["Query (one point) [µs]",
         "|     n | rank r | ours p50 / p99 | sklearn predict p50 / p99 | sklearn / ours |",
         "|------:|-------:|---------------:|--------------------------:|---------------:|"]
    for r in rows:
        L.append(f"| {r['n']:5d} | {r['rank']:6d} | {r['query'][0]:6.1f} / {r['query'][1]:6.1f} | "
                 f"{r['sklearn'][0]:11.1f} / {r['sklearn'][1]:11.1f} | {r['sklearn'][0] / r['query'][0]:13.1f}x |")
    L += ["", "Correction p50 [ms] (previous copy-on-append method, same inputs, same run; low-rank: spreads "
          "that took the low-rank path of n >= lowrank_spread_from; one pass: one triangular solve with the factor, "
          "dtrtrs (appends) / dtrsm (exact spreads))",
          "|     n | spread ours | spread previous | previous / ours | between queries: ours / previous | "
          "low-rank | append ours | append previous | previous / ours | one pass dtrtrs / dtrsm | fit [s] (sklearn) |",
          "|------:|------------:|----------------:|----------------:|---------------------------------:|"
          "---------:|------------:|----------------:|----------------:|-----------------------:|------------------:|"]
    for r in rows:
        L.append(f"| {r['n']:5d} | {r['spread'][0] / 1e3:11.2f} | {r['spread_old'][0] / 1e3:15.2f} | "
                 f"{r['spread_old'][0] / r['spread'][0]:14.1f}x | "
                 f"{r['between'][0] / 1e3:14.2f} / {r['between_old'][0] / 1e3:15.2f} | "
                 f"{r['lowrank_spreads']:3d} of {r['n_correct']:2d} | "
                 f"{r['append'][0] / 1e3:11.2f} | "
                 f"{r['append_old'][0] / 1e3:15.2f} | {r['append_old'][0] / r['append'][0]:14.1f}x | "
                 f"{r['one_pass'][0] / 1e3:10.2f} / {r['one_pass_dtrsm'][0] / 1e3:10.2f} | "
                 f"{r['fit_s']:6.2f} ({r['sk_fit_s']:5.2f}) |")
    L += ["", "Model file",
          "|     n | file [MB] | version-1 layout [MB] | v1 / ours | load [s] |",
          "|------:|----------:|----------------------:|----------:|---------:|"]
    for r in rows:
        L.append(f"| {r['n']:5d} | {r['file_bytes'] / 1e6:9.2f} | {r['v1_bytes'] / 1e6:21.1f} | "
                 f"{r['v1_bytes'] / r['file_bytes']:8.0f}x | {r['load_s']:8.2f} |")
    if mem:
        L += ["", f"Memory: a fresh process that loaded the n = {mem['n']} model, answered 200 queries and one "
              f"correction: resident {mem['VmRSS'] / 1024:.0f} MB now, {mem['VmHWM'] / 1024:.0f} MB at its peak"]
    return "\n".join(L)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lowrank-tolerance", type=float, default=PolicyConfig().lowrank_tolerance)
    parser.add_argument("--no-memory", action="store_true", help="skip the resident-memory child process")
    parser.add_argument("--rss-child", metavar="FILE", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.rss_child:
        return _rss_child(args.rss_child)
    rows, mem = run(tuple(args.sizes), seed=args.seed, config=PolicyConfig(lowrank_tolerance=args.lowrank_tolerance),
                    memory=not args.no_memory)
    load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    sys.stdout.write(format_tables(rows, mem) + f"\n\nload average at the end: {load}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
