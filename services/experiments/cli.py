"""``ilosa experiment <name>``: the paper's experiments in simulation, as real processes in lockstep.

``ilosa experiment unplug --runs 5 --seed 0 --out out/experiments`` runs five teaching sessions (seeds
0..4), each as four processes (plant, policy server, scripted teacher, logger), and writes
``<out>/<name>/metrics.json`` and ``report.md`` (our table beside the paper's, seeds, configuration,
figures). ``ilosa experiment all`` runs every experiment and writes an index ``<out>/report.md``.
``--jobs J`` runs J sessions side by side (default: one per CPU, at most 8); the metrics do not depend on it.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

from ilosa.errors import ConfigError

from ..runtime import EXIT_INTERRUPTED, add_log_argument, make_parser, setup_logging
from . import runner
from .registry import Experiment, experiment, experiments

log = logging.getLogger("ilosa.experiment")

#: the default --jobs: one session per CPU, at most this many (each session is four processes of 50-100 MB resident)
MAX_DEFAULT_JOBS = 8

#: the per-run metrics the progress log shows
SHOWN = ("success", "goal_error_m", "data_efficiency", "feedback_time_s", "rounds_of_correction")


def run_experiments(names: list[str], runs: int | None, seed: int, out: Path, rate: float = 100.0,
                    jobs: int = 1) -> list[dict[str, Any]]:
    """Every run of every experiment in ``names`` (seeds seed..seed+runs-1) into ``out/<name>`` (metrics.json,
    report.md), ``jobs`` sessions at a time; one index entry each, in order.

    A run is one seed of one experiment (``Experiment.run``: one or more sessions one after the other).
    With ``jobs`` > 1 the runs of all the experiments share ``jobs`` worker threads, the experiments with
    the fewest default runs first (theirs are the longest runs), and an experiment's report is written as soon as
    its last run is in. The metrics are the same as one at a time: a lockstep session is a function of its
    seed (tested). An experiment's ``wall_s`` is from its first run's start to its last run's end.
    """
    exps: dict[str, Experiment] = {name: experiment(name) for name in names}
    counts = {name: runs or exp.spec.runs for name, exp in exps.items()}
    for name in names:
        (out / name).mkdir(parents=True, exist_ok=True)
    done: dict[str, dict[int, tuple[dict, Any]]] = {name: {} for name in names}
    span: dict[str, list[float]] = {}  # first run's start, last run's end [s, monotonic]
    summaries: dict[str, dict[str, Any]] = {}

    def one(name: str, i: int) -> str:
        t0 = time.monotonic()
        span.setdefault(name, [t0, t0])
        m, rec = exps[name].run(seed + i, out / name / f"run{i + 1}", rate)
        t1 = time.monotonic()
        span[name][1] = max(span[name][1], t1)
        done[name][i] = (m, rec)
        shown = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.items() if k in SHOWN}
        log.info("[%s %d/%d] seed %d: %s (%.1f s)", name, i + 1, counts[name], seed + i, json.dumps(shown), t1 - t0)
        return name

    def finish(name: str) -> None:
        if name not in summaries and len(done[name]) == counts[name]:
            results = [done[name][i] for i in range(counts[name])]
            summaries[name] = _write_experiment(exps[name], [m for m, _ in results], [r for _, r in results], seed,
                                                out / name, span[name][1] - span[name][0])

    units = [(name, i) for name in names for i in range(counts[name])]
    jobs = max(1, min(int(jobs), len(units)))
    if jobs == 1:
        for name, i in units:
            finish(one(name, i))
    else:
        # longest runs first: the experiments with the fewest default runs have the longest ones (stable sort)
        _run_parallel(sorted(units, key=lambda u: exps[u[0]].spec.runs), one, finish, jobs)
    return [summaries[name] for name in names]


def _run_parallel(units: list[tuple[str, int]], one, finish, jobs: int) -> None:
    """``one(*unit)`` for every unit on ``jobs`` threads; ``finish(name)`` in this thread as runs end.

    Ctrl-C (KeyboardInterrupt here) or a failed run sets :data:`runner.CANCEL`: every running session's
    processes are stopped, the queued runs are dropped, and the interrupt or the first failure is raised.
    """
    runner.CANCEL.clear()
    pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="experiment")
    pending = {pool.submit(one, *u) for u in units}
    try:
        while pending:
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in finished:
                finish(fut.result())  # a failed run raises here
    except BaseException:
        runner.CANCEL.set()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        runner.CANCEL.clear()


def _write_experiment(exp: Experiment, results: list[dict], recs: list[Any], seed: int, folder: Path,
                      wall: float) -> dict[str, Any]:
    """Summarise the runs of ``exp`` and write ``folder``/metrics.json and report.md; its index entry."""
    name, spec, n = exp.name, exp.spec, len(results)
    summary = exp.summarise(results)
    section = exp.report(summary, results, folder, recs)
    cfg = spec.to_dict()
    (folder / "metrics.json").write_text(json.dumps({"experiment": name, "runs": results, "summary": summary,
                                                     "seeds": [seed + i for i in range(n)], "spec": cfg,
                                                     "wall_s": round(wall, 1)}, indent=1, default=_json))
    (folder / "report.md").write_text(
        f"# Experiment `{name}`\n\n{exp.doc.strip()}\n\n"
        f"{n} run(s), seeds {seed}..{seed + n - 1}, real processes in lockstep, {wall:.0f} s wall time.\n"
        f"Configuration: `{json.dumps(cfg, default=_json)}`\n\n{section}\n")
    return {"name": name, "summary": summary, "wall_s": wall, "runs": n}


def default_jobs() -> int:
    """One session per CPU, at most :data:`MAX_DEFAULT_JOBS`."""
    return max(1, min(os.cpu_count() or 1, MAX_DEFAULT_JOBS))


def list_table() -> str:
    """One line per registered experiment: name, scene, default runs, description."""
    exps = experiments()
    w = max(len("experiment"), *(len(n) for n in exps))
    sw = max(len("scene"), *(len(e.spec.scene) for e in exps.values()))
    lines = [f"{'experiment':<{w}}  {'scene':<{sw}}  runs  description"]
    lines += [f"{n:<{w}}  {e.spec.scene:<{sw}}  {e.spec.runs:>4}  {e.spec.description}" for n, e in exps.items()]
    return "\n".join(lines)


def _json(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, (tuple, set)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    return float(o)


def main(argv: list[str] | None = None) -> int:
    """Ctrl-C: the running session's processes are stopped (the runner's ``finally``), exit 130."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        log.error("interrupted: the running session's processes were stopped")
        return EXIT_INTERRUPTED


def _main(argv: list[str] | None = None) -> int:
    parser = make_parser("ilosa experiment", __doc__)  # a bad option is one line, as for every command
    parser.add_argument("name", help="experiment name, or 'all'; 'list' shows them")
    parser.add_argument("--runs", type=int, default=None, help="runs, >= 1 (default: the experiment's own)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first run (default: %(default)s)")
    parser.add_argument("--out", default="out/experiments", help="output folder (default: %(default)s)")
    parser.add_argument("--rate", type=float, default=100.0, help="control rate [Hz] (default: %(default)s)")
    parser.add_argument("--jobs", type=int, default=None,
                        help="sessions run side by side, >= 1 (default: one per CPU, at most %d: %d here); the "
                             "metrics are the same for any value" % (MAX_DEFAULT_JOBS, default_jobs()))
    add_log_argument(parser)
    args = parser.parse_args(argv)
    if args.runs is not None and args.runs < 1:
        print(f"ilosa experiment: --runs must be >= 1, got {args.runs}", file=sys.stderr)
        return 2
    if args.jobs is not None and args.jobs < 1:
        print(f"ilosa experiment: --jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    try:
        known = experiments()
    except ConfigError as exc:
        print(f"ilosa experiment: {exc}", file=sys.stderr)
        return 2
    if args.name == "list":
        print(list_table())
        return 0
    if args.name != "all" and args.name not in known:
        print(f"ilosa experiment: unknown experiment {args.name!r}; known: {', '.join(known)}, all, list",
              file=sys.stderr)
        return 2
    setup_logging(args.log_level)
    os.environ.setdefault("MUJOCO_GL", "egl")
    out = Path(args.out)
    names = list(known) if args.name == "all" else [args.name]
    started = time.monotonic()
    jobs = args.jobs or default_jobs()
    log.info("experiment%s %s, %d session(s) at a time ...", "s" if len(names) > 1 else "", ", ".join(names), jobs)
    done = run_experiments(names, args.runs, args.seed, out, args.rate, jobs)
    if args.name == "all":
        total = time.monotonic() - started
        lines = ["# ILoSA experiments in simulation", "", f"All experiments took {total:.0f} s of wall time.", "",
                 "| experiment | runs | wall time [s] | report |", "|---|---|---|---|"]
        lines += [f"| {d['name']} | {d['runs']} | {d['wall_s']:.0f} | [{d['name']}/report.md]({d['name']}/report.md) |"
                  for d in done]
        (out / "report.md").write_text("\n".join(lines) + "\n")
        log.info("all experiments: %.0f s; index in %s", total, out / "report.md")
    print(f"report: {out / 'report.md' if args.name == 'all' else out / names[0] / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
