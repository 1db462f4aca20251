"""``ilosa experiment <name>``: the paper's experiments in simulation, as real processes in lockstep.

``ilosa experiment unplug --runs 5 --seed 0 --out out/experiments`` runs five teaching sessions (seeds
0..4), each as four processes (plant, policy server, scripted teacher, logger), and writes
``<out>/<name>/metrics.json`` and ``report.md`` (our table beside the paper's, seeds, configuration,
figures). ``ilosa experiment all`` runs every experiment and writes an index ``<out>/report.md``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any

from ..session import setup_logging
from .runner import SESSION_KEYS, PhaseResult, run_phase

log = logging.getLogger("ilosa.experiment")

MODULES = ("unplug", "box", "whiteboard", "insert")


def catalogue() -> dict[str, tuple[Any, dict]]:
    """Every experiment name → (module, spec), from the modules that exist."""
    out: dict[str, tuple[Any, dict]] = {}
    for m in MODULES:
        try:
            mod = importlib.import_module(f"services.experiments.{m}")
        except ModuleNotFoundError as exc:
            if exc.name != f"services.experiments.{m}":
                raise
            continue
        for name, spec in mod.SPECS.items():
            out[name] = (mod, spec)
    return out


def _session_part(ph: PhaseResult) -> dict[str, Any]:
    return {k: ph.session.get(k) for k in SESSION_KEYS}


def run_once(name: str, mod: Any, spec: dict, seed: int, folder: Path, rate: float) -> tuple[dict, Any]:
    """One run of an experiment; returns (metrics, recording or recordings)."""
    common = dict(scene=spec["scene"], seed=seed, sim_config=spec.get("sim_config"), rate=rate,
                  max_time_s=spec.get("max_time_s", 0.0))
    if "phases" in spec:  # teach once, then execute the saved model in each variant
        teach = run_phase(folder / "teach", task=spec["task"], teacher_config=spec.get("teacher_config"),
                          policy_config=spec.get("policy_config"), **common)
        metrics: dict[str, Any] = {"seed": seed, "teach": _session_part(teach)}
        recs: dict[str, Any] = {}
        for variant in spec["phases"][1:]:
            d = spec["disturbed"]
            ph = run_phase(folder / variant, task=d["task"], teacher_config=d.get("teacher_config"),
                           policy_config={**d.get("policy_config", {}), "use_stabilisation": variant == "with_prior"},
                           load=teach.folder / "model.npz", **common)
            metrics[variant] = mod.analyse(name, ph.recording, ph.rounds)
            recs[variant] = ph.recording
        metrics["wall_s"] = round(teach.wall_s, 2)
        return metrics, recs
    ph = run_phase(folder, task=spec["task"], teacher_config=spec.get("teacher_config"),
                   policy_config=spec.get("policy_config"), **common)
    metrics = {"seed": seed, **_session_part(ph), **mod.analyse(name, ph.recording, ph.rounds),
               "wall_s": round(ph.wall_s, 2)}
    if (folder / "model.npz").exists():
        metrics["model"] = str(folder / "model.npz")
    return metrics, ph.recording


def run_experiment(name: str, runs: int | None, seed: int, out: Path, rate: float = 100.0) -> dict[str, Any]:
    cat = catalogue()
    if name not in cat:
        raise SystemExit(f"unknown experiment {name!r}; known: {', '.join(sorted(cat))}")
    mod, spec = cat[name]
    n = runs or spec["runs"]
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    results, recs = [], []
    for i in range(n):
        t0 = time.monotonic()
        m, rec = run_once(name, mod, spec, seed + i, folder / f"run{i + 1}", rate)
        results.append(m)
        recs.append(rec)
        shown = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.items()
                 if k in ("success", "goal_error_m", "data_efficiency", "feedback_time_s", "rounds_of_correction")}
        log.info("[%s %d/%d] seed %d: %s (%.1f s)", name, i + 1, n, seed + i, json.dumps(shown), time.monotonic() - t0)
    summary = mod.summarise(name, results)
    wall = time.monotonic() - started
    section = mod.report(name, summary, results, folder, recs)
    cfg = {k: v for k, v in spec.items() if k != "runs"}
    (folder / "metrics.json").write_text(json.dumps({"experiment": name, "runs": results, "summary": summary,
                                                     "seeds": [seed + i for i in range(n)], "spec": cfg,
                                                     "wall_s": round(wall, 1)}, indent=1, default=_json))
    (folder / "report.md").write_text(
        f"# Experiment `{name}`\n\n{(mod.__doc__ or '').strip()}\n\n"
        f"{n} run(s), seeds {seed}..{seed + n - 1}, real processes in lockstep, {wall:.0f} s wall time.\n"
        f"Configuration: `{json.dumps(cfg, default=_json)}`\n\n{section}\n")
    return {"name": name, "summary": summary, "wall_s": wall, "runs": n}


def _json(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, (tuple, set)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    return float(o)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ilosa experiment", description=__doc__.split("\n\n")[0])
    parser.add_argument("name", help="experiment name, or 'all'; 'list' shows them")
    parser.add_argument("--runs", type=int, default=None, help="runs (default: the experiment's own)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/experiments")
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    os.environ.setdefault("MUJOCO_GL", "egl")
    cat = catalogue()
    if args.name == "list":
        for name, (_mod, spec) in sorted(cat.items()):
            log.info("%-20s scene %-10s %d runs", name, spec["scene"], spec["runs"])
        return 0
    out = Path(args.out)
    names = sorted(cat) if args.name == "all" else [args.name]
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
