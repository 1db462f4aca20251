"""``ilosa experiment <name>``: the paper's experiments in simulation, as real processes in lockstep.

``ilosa experiment unplug --runs 5 --seed 0 --out out/experiments`` runs five teaching sessions (seeds
0..4), each as four processes (plant, policy server, scripted teacher, logger), and writes
``<out>/<name>/metrics.json`` and ``report.md`` (our table beside the paper's, seeds, configuration,
figures). ``ilosa experiment all`` runs every experiment and writes an index ``<out>/report.md``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from ilosa.errors import ConfigError

from ..runtime import EXIT_INTERRUPTED, add_log_argument, make_parser
from ..session import setup_logging
from .registry import Experiment, experiment, experiments

log = logging.getLogger("ilosa.experiment")

#: the per-run metrics the progress log shows
SHOWN = ("success", "goal_error_m", "data_efficiency", "feedback_time_s", "rounds_of_correction")


def run_experiment(name: str, runs: int | None, seed: int, out: Path, rate: float = 100.0) -> dict[str, Any]:
    """Every run of experiment ``name`` (seeds seed..seed+runs-1) into ``out/<name>``: metrics.json, report.md."""
    exp: Experiment = experiment(name)
    spec = exp.spec
    n = runs or spec.runs
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    results, recs = [], []
    for i in range(n):
        t0 = time.monotonic()
        m, rec = exp.run(seed + i, folder / f"run{i + 1}", rate)
        results.append(m)
        recs.append(rec)
        shown = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.items() if k in SHOWN}
        log.info("[%s %d/%d] seed %d: %s (%.1f s)", name, i + 1, n, seed + i, json.dumps(shown), time.monotonic() - t0)
    summary = exp.summarise(results)
    wall = time.monotonic() - started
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
    add_log_argument(parser)
    args = parser.parse_args(argv)
    if args.runs is not None and args.runs < 1:
        print(f"ilosa experiment: --runs must be >= 1, got {args.runs}", file=sys.stderr)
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
    done = []
    for name in names:
        log.info("experiment %s ...", name)
        done.append(run_experiment(name, args.runs, args.seed, out, args.rate))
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
