"""Why a disturbed run escapes the demonstration although the stabilisation prior is on.

``python -m services.experiments.disturbance.divergence --seed 18 --out DIR`` runs the disturbance experiment's
session for one seed in one process (teach as in ``unplug``, then execute the taught policy under the random
pushes, :mod:`services.experiments.inprocess`; it repeats the real processes where the arm stays near the data,
but a limp, wandering run can part from them: seed 6 without the prior), re-queries the unchanged
policy at every tick of the disturbed execution and writes ``divergence_seed<S>.png`` and one JSON line:

- the disturbance F (3,) [N] the plant applied (the same seeded draws, N(10, 5) N per axis with a random sign,
  re-drawn every 0.2 s of robot time);
- the normalised variance Σ/Σ_max of the position, the stabilising force f_stable = −α∇Σ (3,) [N] against its
  bound, and the commanded stiffness K (3,) [N/m];
- the distance to the nearest data point [m] and to the goal [m].

What the paper's method implies: f_stable is the gradient of a variance that is flat both on the data and far
from it, so it peaks about one lengthscale off the demonstration (at the bound, 20 N here) and falls back to
zero beyond; and where Σ/Σ_max > θ = 0.99 the stiffness is modulated to zero. A push that carries the hand past
the peak faster than f_stable and the impedance can brake it leaves the hand limp in a region where nothing
pulls it back: the run diverges. The summary gives the moment the hand left the furrow (Σ/Σ_max first above
0.5), the largest prior force before it, and the pushes just before it.

``--scan 20-39`` instead runs each seed's teaching and both disturbed executions in one process and prints the
experiment's goal errors (mean over the last 2 s, :mod:`.analysis`), which seeds escape with the prior, the
means and their ratio: a block of seeds without the four processes of ``ilosa experiment disturbance``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Σ/Σ_max above this counts as outside the demonstration's variance furrow
OUTSIDE = 0.5


@dataclass(frozen=True)
class DisturbedTrace:
    """One disturbed execution, tick by tick (T ticks of the policy period).

    t (T,) [s]; x (T, 3) TCP [m]; goal (3,) [m]; data (n, 3) the policy's database [m]; force (T, 3) applied
    disturbance [N]; variance (T,) Σ/Σ_max; f_stable (T, 3) [N]; stiffness (T, 3) [N/m]; start [s] disturbance
    on; bound [N] the prior's force bound.
    """

    seed: int
    t: np.ndarray
    x: np.ndarray
    goal: np.ndarray
    data: np.ndarray
    force: np.ndarray
    variance: np.ndarray
    f_stable: np.ndarray
    stiffness: np.ndarray
    start: float
    bound: float

    @property
    def nearest_data_m(self) -> np.ndarray:
        """(T,) distance from the TCP to the nearest database point [m]."""
        return np.min(np.linalg.norm(self.x[:, None, :] - self.data[None], axis=2), axis=1)

    @property
    def goal_error_m(self) -> np.ndarray:
        return np.linalg.norm(self.x - self.goal, axis=1)


def disturbance_forces(seed: int, start: float, t: np.ndarray, mean: float = 10.0, std: float = 5.0,
                       period: float = 0.2) -> np.ndarray:
    """(T, 3) the force in effect at each tick time ``t``: the plant's seeded draws from ``start`` on."""
    from sim_bridge.disturbance import RandomForce

    rf = RandomForce(mean, std, period, seed=seed)
    rf.start(start)
    out = np.zeros((len(t), 3))
    current = np.zeros(3)
    for i, ti in enumerate(t):
        # the plant draws in the first physics substep at or after start + k·period, which is a tick boundary
        # (the period is a whole number of policy periods): at tick resolution the draw holds from that tick
        if ti >= start - 1e-9:
            f = rf.update(float(ti))
            if f is not None:
                current = f
            out[i] = current
    return out


def _envelope(rules: bool):
    """The plant's envelope and equilibrium rules as the experiment's plant runs them (on), or off (``None``: the
    simulator's own rules only, as before they were on by default)."""
    from ...plant.envelope import ENVELOPES

    return ENVELOPES["panda"] if rules else None


def teach(seed: int, rules: bool = True):
    """The disturbance experiment's teaching session for ``seed``, in one process (its ``SessionResult``);
    rules: the plant's envelope and equilibrium rules on (the default, as the experiment) or off."""
    from ilosa import PolicyConfig

    from ..inprocess import run_session
    from ..registry import experiment, make_teacher

    spec = experiment("disturbance").spec
    return run_session(spec.scene, lambda info: make_teacher(spec.task, info, {**spec.teacher_config, "seed": seed}),
                       policy_config=PolicyConfig.from_dict(dict(spec.policy_config)), seed=seed, record_trace=False,
                       envelope=_envelope(rules))


def execute(taught, seed: int, variant: str, rules: bool = True, **execution):
    """Execute the policy ``taught`` learned, saved and loaded as the experiment does, under the disturbance;
    returns the executed policy and the execution's ``SessionResult``."""
    from ilosa import Policy

    from ..inprocess import run_session
    from ..registry import experiment, make_teacher

    spec = experiment("disturbance").spec
    with tempfile.TemporaryDirectory() as d:  # the experiment executes the saved model, so do the same
        taught.session.policy.save(Path(d) / "model.npz")
        policy = Policy.load(Path(d) / "model.npz")
    d = spec.disturbed
    policy.configure_execution_inplace(**{**d.policy_config, "use_stabilisation": variant == "with_prior",
                                          **execution})
    res = run_session(spec.scene, lambda info: make_teacher(d.task, info, {**d.teacher_config, "seed": seed}),
                      policy_config=policy.config, seed=seed, policy=policy, envelope=_envelope(rules))
    return policy, res


def scan(seeds: list[int]) -> list[dict]:
    """For each seed, the experiment's goal errors with and without the prior, in one process (the analysis
    of :mod:`.analysis` on the in-process trace; on seeds 0–19 the numbers of ``ilosa experiment disturbance``
    but for seed 6 without the prior, a limp run that parts from the processes: 0.25 m here, 0.91 m there)."""
    from ..recording import from_trace
    from .analysis import disturbed_goal_error

    rows = []
    for seed in seeds:
        taught = teach(seed)
        row: dict = {"seed": seed, "teach_success": bool(taught.metrics["success"]),
                     "teach_feedback_time_s": round(float(taught.metrics["feedback_time_s"]), 2)}
        for variant in ("with_prior", "without_prior"):
            _, res = execute(taught, seed, variant)
            row[variant] = round(disturbed_goal_error(from_trace(res.trace))["goal_error_m"], 4)
        rows.append(row)
    return rows


def scan_summary(rows: list[dict]) -> dict:
    """Means, median and divergence counts of :func:`scan` rows (diverged: mean error above 0.1 m)."""
    from .analysis import DIVERGED_M

    w = np.array([r["with_prior"] for r in rows])
    wo = np.array([r["without_prior"] for r in rows])
    return {"runs": len(rows), "mean_with_prior_m": round(float(w.mean()), 4),
            "median_with_prior_m": round(float(np.median(w)), 4), "mean_without_prior_m": round(float(wo.mean()), 4),
            "ratio_without_over_with": round(float(wo.mean() / max(w.mean(), 1e-12)), 2),
            "diverged_with_prior": [r["seed"] for r in rows if r["with_prior"] > DIVERGED_M],
            "diverged_without_prior": int(np.sum(wo > DIVERGED_M))}


def trace_run(seed: int, variant: str = "with_prior", rules: bool = True, **execution) -> DisturbedTrace:
    """Teach for ``seed`` and execute the taught policy under the disturbance, in one process; ``execution``:
    execution settings to change from the experiment's (``Policy.EXECUTION_FIELDS``); rules: the plant's envelope
    and equilibrium rules on (the default) or off (as the findings of this module were made)."""
    policy, res = execute(teach(seed, rules), seed, variant, rules, **execution)
    tr = res.trace.arrays()
    start = next(t for t, source, name, _ in res.trace.events if name == "disturbance_on")
    cmds = [policy.query(x) for x in tr["tcp_pos"]]  # the policy takes no feedback while disturbed
    return DisturbedTrace(seed=seed, t=tr["t"], x=tr["tcp_pos"], goal=np.asarray(res.trace.task[-1]["goal"]),
                          data=np.array(policy.gp.X), force=disturbance_forces(seed, start, tr["t"]),
                          variance=np.array([c.variance for c in cmds]),
                          f_stable=np.array([c.f_stable for c in cmds]), stiffness=tr["stiffness"], start=start,
                          bound=float(policy.config.max_stabilising_force))


def summarise(tr: DisturbedTrace, window_s: float = 0.6) -> dict:
    """When the hand left the furrow and what acted on it in the ``window_s`` before."""
    on = tr.t >= tr.start - 1e-9
    outside = np.flatnonzero(on & (tr.variance > OUTSIDE))
    fs = np.linalg.norm(tr.f_stable, axis=1)
    fn = np.linalg.norm(tr.force, axis=1)
    out = {"seed": tr.seed, "goal_error_final_m": round(float(tr.goal_error_m[-1]), 4),
           "max_goal_error_m": round(float(tr.goal_error_m[on].max()), 4), "prior_bound_N": tr.bound}
    if outside.size == 0:
        return {**out, "left_furrow": False}
    i = int(outside[0])
    before = on & (tr.t >= tr.t[i] - window_s) & (tr.t <= tr.t[i])
    back = np.flatnonzero(on & (tr.t > tr.t[i]) & (tr.variance < OUTSIDE))
    return {**out, "left_furrow": True, "left_at_s": round(float(tr.t[i] - tr.start), 2),
            "came_back": bool(back.size), "max_prior_force_before_N": round(float(fs[before].max()), 2),
            "max_push_before_N": round(float(fn[before].max()), 2),
            "mean_push_before_N": round(float(fn[before].mean()), 2),
            "share_of_time_outside": round(float(np.mean(tr.variance[on] > OUTSIDE)), 3),
            "share_of_time_limp": round(float(np.mean(np.all(tr.stiffness[on] < 1.0, axis=1))), 3)}


def plot(tr: DisturbedTrace, path: Path) -> Path:
    """Four panels over the disturbed execution: distances, pushes, variance and prior force, stiffness."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = tr.t - tr.start
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    a = ax[0, 0]
    a.plot(t, tr.goal_error_m, label="distance to the goal")
    a.plot(t, tr.nearest_data_m, label="distance to the nearest data point")
    a.set_ylabel("[m]")
    a.legend(fontsize=8)
    a.set_title(f"seed {tr.seed}: where the hand goes")
    a = ax[0, 1]
    for i, c in enumerate("xyz"):
        a.step(t, tr.force[:, i], where="post", lw=0.9, label=f"F_{c}")
    a.plot(t, np.linalg.norm(tr.force, axis=1), "k", lw=0.8, label="|F|")
    a.axhline(tr.bound, color="r", ls=":", lw=0.8, label="prior bound")
    a.set_ylabel("[N]")
    a.legend(ncol=5, fontsize=7)
    a.set_title("disturbance: N(10, 5) N per axis, random sign, every 0.2 s")
    a = ax[1, 0]
    a.plot(t, tr.variance, label="Σ/Σ_max")
    a.set_ylabel("normalised variance")
    a.set_xlabel("time under disturbance [s]")
    b = a.twinx()
    b.plot(t, np.linalg.norm(tr.f_stable, axis=1), "r", lw=0.9, label="|f_stable| [N]")
    b.axhline(tr.bound, color="r", ls=":", lw=0.8)
    b.set_ylabel("[N]")
    a.legend(loc="upper right", fontsize=8)
    b.legend(loc="center right", fontsize=8)
    a.set_title("variance and the stabilising force")
    a = ax[1, 1]
    for i, c in enumerate("xyz"):
        a.plot(t, tr.stiffness[:, i], lw=0.9, label=f"K_{c}")
    a.set_ylabel("[N/m]")
    a.set_xlabel("time under disturbance [s]")
    a.legend(fontsize=8)
    a.set_title("commanded stiffness (zero where Σ/Σ_max > 0.99)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.experiments.disturbance.divergence",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=18, help="the run's seed (default: 18, one that escapes)")
    ap.add_argument("--variant", choices=("with_prior", "without_prior"), default="with_prior")
    ap.add_argument("--out", type=Path, default=Path("out/divergence"), help="folder of the figure")
    ap.add_argument("--scan", metavar="SEEDS", help="instead: which runs of these seeds (e.g. 20-39) escape; one "
                    "JSON line per seed, then a summary")
    args = ap.parse_args(argv)
    if args.scan:
        from ..unplug.breakdown import seeds_arg

        rows = []
        for seed in seeds_arg(args.scan):
            rows.extend(scan([seed]))
            print(json.dumps(rows[-1]), flush=True)
        print(json.dumps({"summary": scan_summary(rows)}))
        return 0
    tr = trace_run(args.seed, args.variant)
    fig = plot(tr, args.out / f"divergence_seed{args.seed}.png")
    print(json.dumps({**summarise(tr), "figure": str(fig)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
