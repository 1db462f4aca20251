"""Benchmark: ``python -m ilosa.bench`` prints query / correct / scikit-learn timings.

Data: four random smooth 3-D curves (sums of sines, fixed seed) spanning about 0.5 m, with
n points in total, kernel fixed at the paper's defaults (no training, to keep the run
short). For each n: median and p99 of one full ``Policy.query`` (6 means + null space,
variance, variance gradient, stabilisation, modulation), of one ``Policy.correct`` at a
data point (spreading, eq. 3), and of scikit-learn's ``predict(return_std=True)`` for one
point on the same data and kernel, all measured in this run.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from .config import PolicyConfig
from .policy import Policy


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


def _stats(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def _time(fn, args_list) -> tuple[float, float]:
    out = []
    for a in args_list:
        t0 = time.perf_counter()
        fn(*a)
        out.append(time.perf_counter() - t0)
    return _stats(out)


def run(sizes=(250, 1000, 5000), n_query: int = 2000, n_sklearn: int = 200, n_correct: int = 30,
        seed: int = 0, config: PolicyConfig = PolicyConfig()) -> list[dict]:
    """Measure and return one row per size (times in µs)."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    cfg = config
    rows = []
    rng = np.random.default_rng(seed + 1)
    for n in sizes:
        demos = demonstration_curves(n, seed=seed)
        joints = [np.tile(np.linspace(-1, 1, 7), (d.shape[0], 1)) + 0.1 * d[:, :1] for d in demos]
        t0 = time.perf_counter()
        policy = Policy.from_demonstrations(demos, joints, config=cfg, train=False)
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
        idx = rng.integers(0, n, n_correct)
        tc = _time(policy.correct, [(X[i], np.array([0.002, -0.001, 0.0])) for i in idx])
        rows.append({"n": n, "rank": policy._lr.rank, "fit_s": t_fit, "sk_fit_s": t_skfit,
                     "query": tq, "correct": tc, "sklearn": ts, "appended": policy.n_appended})
    return rows


def format_table(rows: list[dict]) -> str:
    lines = [
        "|     n | rank r | query p50 / p99 [µs] | sklearn predict p50 / p99 [µs] | speed-up p50 | "
        "correct p50 / p99 [µs] | fit [s] (sklearn) |",
        "|------:|-------:|---------------------:|-------------------------------:|-------------:|"
        "-----------------------:|------------------:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['n']:5d} | {r['rank']:6d} | {r['query'][0]:8.1f} / {r['query'][1]:8.1f} | "
            f"{r['sklearn'][0]:14.1f} / {r['sklearn'][1]:13.1f} | {r['sklearn'][0] / r['query'][0]:11.1f}x | "
            f"{r['correct'][0]:10.0f} / {r['correct'][1]:10.0f} | {r['fit_s']:6.2f} ({r['sk_fit_s']:5.2f}) |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[250, 1000, 5000])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lowrank-tolerance", type=float, default=PolicyConfig().lowrank_tolerance)
    args = parser.parse_args(argv)
    rows = run(tuple(args.sizes), seed=args.seed, config=PolicyConfig(lowrank_tolerance=args.lowrank_tolerance))
    sys.stdout.write(format_table(rows) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
