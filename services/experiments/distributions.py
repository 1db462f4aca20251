"""The chaotic experiments as 20-seed distributions, before and after a change of round-off (issue #31's rule).

A compiled kernel changes round-off, and ``disturbance`` and ``insert`` are chaotic: a 1e-15 difference in one
query can send one run elsewhere, so their metrics cannot be held to 1e-9 run by run. Issue #31's rule compares
them as distributions over seeds instead. This module runs those distributions and compares them.

``python -m services.experiments.distributions run --experiments disturbance insert --seeds 0-19 --out DIR``
runs each experiment for each seed in one process, with the lockstep semantics of the processes
(:mod:`services.experiments.inprocess`, which answers with the compiled query as the policy server does), and
writes ``DIR/<experiment>/seed-<k>.json``: ``{"experiment", "seed", "commit", "dirty", "wall_s", "metrics"}``
(``commit``: the tree's ``git rev-parse HEAD``; ``dirty``: it had uncommitted changes; ``wall_s``: wall time of
the run [s]). A seed whose file exists is skipped, so a killed run resumes. One line per finished run on stdout.

- ``disturbance``: the teaching session and the two disturbed executions of the saved model of
  :mod:`.disturbance.divergence` (what its ``--scan`` runs), the goal errors by :mod:`.disturbance.analysis`
  unrounded: ``with_prior_m``, ``without_prior_m`` [m] (mean distance to the goal over the last 2 s),
  ``with_prior_diverged``, ``without_prior_diverged`` (above 0.1 m), ``teach_success``,
  ``teach_feedback_time_s`` [s], ``teach_n_points``.
- ``insert``: the experiment's spec through :func:`.inprocess.run_session` (its horizon ``max_time_s``) and
  :func:`.insert.analysis.analyse`: ``success``, ``rounds_of_correction``, ``total_time_s`` [s],
  ``final_depth_m`` [m], and from the session metrics ``goal_error_m`` [m] (null when no goal was reached) and
  ``n_points``.

``python -m services.experiments.distributions compare BEFORE AFTER`` compares, per experiment and metric over
the seeds both folders hold, the mean m and sample standard deviation s (ddof 1) of the N runs before (b) and
after (a). **The rule**: a value metric agrees when |m_a − m_b| <= max(s_a, s_b) (the means differ by at most
the run-to-run spread) and 1/2 <= s_a / s_b <= 2 (both spreads zero count as ratio 1); a yes/no metric (a count:
successes, diverged runs) agrees when the counts differ by at most ceil(N / 10) runs (2 of 20); the number of
runs where a metric is null must agree the same way. It also reports how many runs are equal in every metric
to 1e-9 and to 1e-6 (:func:`.compare_metrics.differences`: absolute, relative above magnitude 1), which the
rule does not judge. Exit 0 when every metric agrees, 1 otherwise, 2 (one line on stderr) on a missing folder or
a missing or malformed file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

from ilosa.errors import ConfigError

#: the tolerances of the run-by-run equality count
EQUAL_TOLS = (1e-9, 1e-6)
#: a count may move by one run in this many, rounded up: 2 of 20
RUNS_PER_COUNT = 10
#: the spreads may differ by this factor
SD_FACTOR = 2.0
#: relative to the values' magnitude, a spread (or a shift of the mean) below this is zero: a constant metric
FLAT = 1e-12


# -- the runs --------------------------------------------------------------------------------------------------


def disturbance_run(seed: int) -> dict[str, Any]:
    """One seed of ``disturbance`` in process: teach, then both disturbed executions (``divergence.scan``)."""
    from .disturbance.analysis import DIVERGED_M, disturbed_goal_error
    from .disturbance.divergence import execute, teach
    from .recording import from_trace

    taught = teach(seed)
    out: dict[str, Any] = {"teach_success": bool(taught.metrics["success"]),
                           "teach_feedback_time_s": float(taught.metrics["feedback_time_s"]),
                           "teach_n_points": int(taught.metrics["n_points"])}
    for variant in ("with_prior", "without_prior"):
        _, res = execute(taught, seed, variant)
        err = float(disturbed_goal_error(from_trace(res.trace))["goal_error_m"])
        out[f"{variant}_m"] = err
        out[f"{variant}_diverged"] = bool(err > DIVERGED_M)
    return out


def insert_run(seed: int) -> dict[str, Any]:
    """One seed of ``insert`` in process: the experiment's spec, its analysis and the session's metrics."""
    from ilosa import PolicyConfig

    from .inprocess import run_session
    from .recording import from_trace
    from .registry import experiment, make_teacher

    exp = experiment("insert")
    spec = exp.spec
    res = run_session(spec.scene, lambda info: make_teacher(spec.task, info, {**spec.teacher_config, "seed": seed}),
                      policy_config=PolicyConfig.from_dict(dict(spec.policy_config)), seed=seed,
                      max_time_s=spec.max_time_s)
    m = exp.analyse(from_trace(res.trace), res.teacher.rounds)
    goal = res.metrics.get("goal_error_m")
    return {"success": bool(m["success"]), "rounds_of_correction": int(m["rounds_of_correction"]),
            "total_time_s": float(m["total_time_s"]), "final_depth_m": float(m["final_depth_m"]),
            "goal_error_m": None if goal is None else float(goal), "n_points": int(res.metrics["n_points"])}


@dataclass(frozen=True)
class Distribution:
    """A chaotic experiment compared over seeds: ``run(seed)`` → its metrics (a flat dict of numbers, booleans
    and nulls; booleans are counted, numbers averaged)."""

    name: str
    run: Callable[[int], dict[str, Any]]


#: the one registry of experiments this check runs
DISTRIBUTIONS: Mapping[str, Distribution] = {d.name: d for d in (Distribution("disturbance", disturbance_run),
                                                                 Distribution("insert", insert_run))}


def seeds_arg(text: str) -> list[int]:
    """``0-19``, ``0,3,5`` or ``0-4,9`` → sorted distinct seeds; ConfigError naming the bad part."""
    out: set[int] = set()
    for part in text.split(","):
        a, dash, b = part.strip().partition("-")
        try:
            lo = int(a)
            hi = int(b) if dash else lo
        except ValueError:
            raise ConfigError(f"seeds {text!r}: {part!r} is not a seed or a range A-B of seeds >= 0") from None
        if lo < 0 or hi < lo:
            raise ConfigError(f"seeds {text!r}: {part!r} is not a seed or a range A-B of seeds >= 0 with A <= B")
        out.update(range(lo, hi + 1))
    return sorted(out)


def tree_commit() -> tuple[str, bool]:
    """(``git rev-parse HEAD`` of the tree this module is in, whether it has uncommitted changes)."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True, timeout=30).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                    capture_output=True, text=True, check=True, timeout=30).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return "unknown", True
    return head, dirty


def run(names: list[str], seeds: list[int], out: Path, say: Callable[[str], None] = print) -> int:
    """Run every (experiment, seed) without a file yet; returns how many ran."""
    for name in names:
        if name not in DISTRIBUTIONS:
            raise ConfigError(f"unknown experiment {name!r}; known: {', '.join(DISTRIBUTIONS)}")
    commit, dirty = tree_commit()
    done = 0
    for seed in seeds:  # seed by seed, so that a run cut short leaves every experiment the same seeds
        for name in names:
            folder = out / name
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"seed-{seed}.json"
            if path.exists():
                say(f"{name} seed {seed}: {path} exists, skipped")
                continue
            started = time.monotonic()
            metrics = DISTRIBUTIONS[name].run(seed)
            doc = {"experiment": name, "seed": seed, "commit": commit, "dirty": dirty,
                   "wall_s": round(time.monotonic() - started, 2), "metrics": metrics}
            tmp = path.with_suffix(".json.tmp")  # written whole, then renamed: a killed run leaves no half file
            tmp.write_text(json.dumps(doc, indent=1) + "\n")
            os.replace(tmp, path)
            done += 1
            say(f"{name} seed {seed}: {json.dumps(metrics)} ({doc['wall_s']:.0f} s)")
    return done


# -- the comparison --------------------------------------------------------------------------------------------


def load_folder(folder: Path) -> dict[str, dict[int, dict[str, Any]]]:
    """``{experiment: {seed: metrics}}`` of every ``<experiment>/seed-<k>.json`` below ``folder``; ConfigError
    naming the file on anything malformed."""
    if not folder.is_dir():
        raise ConfigError(f"{folder} is not a folder")
    out: dict[str, dict[int, dict[str, Any]]] = {}
    for path in sorted(folder.glob("*/seed-*.json")):
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{path}: not a readable JSON file ({exc})") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("metrics"), dict) \
                or not isinstance(doc.get("seed"), int) or isinstance(doc.get("seed"), bool):
            raise ConfigError(f"{path}: not a run file (needs an integer 'seed' and a 'metrics' object)")
        if doc.get("experiment", path.parent.name) != path.parent.name or path.stem != f"seed-{doc['seed']}":
            raise ConfigError(f"{path}: holds experiment {doc.get('experiment')!r} seed {doc['seed']}, "
                              f"not what its path says")
        for k, v in doc["metrics"].items():
            if not (v is None or isinstance(v, (bool, int)) or isinstance(v, float) and math.isfinite(v)):
                raise ConfigError(f"{path}: metric {k!r} = {v!r} is not a finite number, a boolean or null")
        out.setdefault(path.parent.name, {})[doc["seed"]] = doc["metrics"]
    if not out:
        raise ConfigError(f"no <experiment>/seed-<k>.json below {folder}")
    return out


def _mean_sd(v: list[float]) -> tuple[float, float]:
    if not v:
        return math.nan, math.nan
    m = sum(v) / len(v)
    return m, (math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0)


@dataclass(frozen=True)
class MetricVerdict:
    """One metric of one experiment before (b) and after (a) over N runs; ``line`` says it in one line."""

    name: str
    agrees: bool
    line: str


def count_tolerance(n: int) -> int:
    """How many of ``n`` runs a count may move by: ceil(n / RUNS_PER_COUNT) (2 of 20)."""
    return -(-n // RUNS_PER_COUNT)


def judge_metric(name: str, before: list[Any], after: list[Any]) -> MetricVerdict:
    """The rule (module docstring) for one metric's values over the same seeds, before and after."""
    n = len(before)
    tol = count_tolerance(n)
    kinds = {type(v) for v in before + after if v is not None}
    nulls_b, nulls_a = sum(v is None for v in before), sum(v is None for v in after)
    null_part = f", null {nulls_b} → {nulls_a}" if nulls_b or nulls_a else ""
    nulls_ok = abs(nulls_a - nulls_b) <= tol
    if kinds == {bool}:
        cb, ca = sum(v is True for v in before), sum(v is True for v in after)
        ok = abs(ca - cb) <= tol and nulls_ok
        return MetricVerdict(name, ok, f"{name}: count {cb}/{n} → {ca}/{n} (|Δ| {abs(ca - cb)}, at most {tol})"
                                       f"{null_part}: {'agrees' if ok else 'DIFFERS'}")
    if bool in kinds:
        raise ConfigError(f"metric {name!r} mixes booleans and numbers across runs")
    mb, sb = _mean_sd([float(v) for v in before if v is not None])
    ma, sa = _mean_sd([float(v) for v in after if v is not None])
    spread = max(sb, sa)
    shift = abs(ma - mb)
    both_flat = spread <= FLAT * max(1.0, abs(mb), abs(ma))
    ratio = 1.0 if both_flat else (sa / sb if sb > 0 else math.inf)
    in_units = (0.0 if shift <= FLAT * max(1.0, abs(mb)) else math.inf) if both_flat else shift / spread
    if math.isnan(mb) or math.isnan(ma):  # no value on one side (every run null): agrees only if on both
        ok = math.isnan(mb) and math.isnan(ma) and nulls_ok
    else:
        ok = in_units <= 1.0 and 1.0 / SD_FACTOR <= ratio <= SD_FACTOR and nulls_ok
    return MetricVerdict(name, ok, f"{name}: mean {mb:.6g} (sd {sb:.3g}) → {ma:.6g} (sd {sa:.3g}); |Δmean| = "
                                   f"{in_units:.3g} sd, sd ratio {ratio:.3g}{null_part}: "
                                   f"{'agrees' if ok else 'DIFFERS'}")


def compare(before: Mapping[str, Mapping[int, dict]], after: Mapping[str, Mapping[int, dict]]) \
        -> tuple[bool, list[str]]:
    """(everything agrees, report lines) for two :func:`load_folder` results; ConfigError when an experiment is
    in one only, when they share no seed, or when a run lacks a metric the other side has."""
    from .compare_metrics import differences

    if set(before) != set(after):
        raise ConfigError(f"experiments differ: before {sorted(before)}, after {sorted(after)}")
    lines: list[str] = []
    everything = True
    for name in sorted(before):
        b, a = before[name], after[name]
        seeds = sorted(set(b) & set(a))
        if not seeds:
            raise ConfigError(f"{name}: no seed in both (before {sorted(b)}, after {sorted(a)})")
        keys = sorted(set().union(*(b[s] for s in seeds), *(a[s] for s in seeds)))
        for s in seeds:
            for side, runs in (("before", b), ("after", a)):
                missing = [k for k in keys if k not in runs[s]]
                if missing:
                    raise ConfigError(f"{name} seed {s} {side}: no metric {', '.join(missing)}")
        only = [f"only before: {sorted(set(b) - set(a))}"] * bool(set(b) - set(a)) + \
               [f"only after: {sorted(set(a) - set(b))}"] * bool(set(a) - set(b))
        lines.append(f"{name}: {len(seeds)} seeds ({seeds[0]}-{seeds[-1]})" + (f"; {'; '.join(only)}" if only else ""))
        for k in keys:
            v = judge_metric(k, [b[s][k] for s in seeds], [a[s][k] for s in seeds])
            everything &= v.agrees
            lines.append(f"  {v.line}")
        equal = [f"{sum(not any(True for _ in differences(b[s], a[s], tol)) for s in seeds)}/{len(seeds)} to {tol:g}"
                 for tol in EQUAL_TOLS]
        lines.append(f"  runs equal in every metric: {', '.join(equal)}")
    lines.append("every metric agrees" if everything else "some metrics DIFFER")
    return everything, lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.experiments.distributions",
                                 description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="verb", required=True)
    r = sub.add_parser("run", help="run experiments over seeds in process, one JSON file per run")
    r.add_argument("--experiments", nargs="+", default=list(DISTRIBUTIONS), metavar="NAME",
                   help=f"which (default: {' '.join(DISTRIBUTIONS)})")
    r.add_argument("--seeds", default="0-19", help="seeds, e.g. 0-19 or 0,3,5 (default: 0-19)")
    r.add_argument("--out", type=Path, required=True, help="folder of the run files")
    c = sub.add_parser("compare", help="compare two folders of run files by the rule")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    args = ap.parse_args(argv)
    prog = "distributions"
    try:
        if args.verb == "run":
            try:
                run(args.experiments, seeds_arg(args.seeds), args.out, say=lambda s: print(s, flush=True))
            except OSError as exc:  # the output folder cannot be made or written
                raise ConfigError(f"--out {args.out}: {exc.strerror or exc}") from None
            return 0
        ok, lines = compare(load_folder(args.before), load_folder(args.after))
    except ConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    for line in lines:
        print(line)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
