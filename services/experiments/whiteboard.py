"""Wiping a whiteboard (paper §IV "Cleaning a Whiteboard", Table IV), its obstacle adaptation and the
null-space ablation.

``whiteboard``: one kinesthetic demonstration of a closed wiping loop, corrections toward the board
where the eraser leaves dirt (the demonstration cannot show the pressing force), then a clean round
of loops without input. ``whiteboard-obstacle``: the same, then an obstacle limits the height over part
of the loop and the person pushes the loop under it (Table IV "Adap."). ``whiteboard-nullspace-off``:
the whiteboard session with the null-space policy switched off (``nullspace_stiffness = 0``), to show
the joint drift across loops that the null-space GP prevents.

Metrics (per run, from the recording and the teacher's round details):
- demo time: ``recording_started`` → ``recording_stopped`` [s];
- feedback time: the teacher's device messages of a stage, grouped into pushes as
  :class:`services.metrics.SessionMetrics` does [s];
- data efficiency: share of a stage's corrections that modified data instead of appending a point;
  appended points are the growth of the database between ``executing_started`` and
  ``executing_stopped`` (no goal marks in this task), inputs are the messages sent while executing;
- loops: the clean round is cut into loops by the angle of the TCP about the loop centre (in the
  board plane, scaled by the loop's half-sizes) from the first contact; each loop is resampled at
  ``N_PHASE`` equal angles. Consistency = max over pairs of the 5 steady loops (the joining loop is
  excluded) of the RMSE between them [m] (paper: "the highest RMSE between each pair of the five
  loops"); also over the first 5 loops, joining loop included;
- coverage: per loop, the share of the area the person wants clean (cells along their loop) that the
  eraser passed with the averaged normal force ≥ the wipe force;
- joint cyclicity: joint angles at the start of each loop against the first steady loop (norm, rad)
  and the worst pairwise joint RMSE between loops;
- obstacle: the highest TCP z under the obstacle in the adapted clean round and the clearance to the
  height limit [m].
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from ..metrics import feedback_time
from .recording import Recording

N_PHASE = 200
COMPARED_LOOPS = 5
_POLICY = {"lengthscale_bounds": [0.025, 0.06], "lengthscale": [0.05, 0.05, 0.05]}

SPECS = {
    "whiteboard": dict(scene="whiteboard", task="whiteboard", teacher_config={}, policy_config=dict(_POLICY),
                       sim_config={}, runs=2, max_time_s=400.0),
    "whiteboard-obstacle": dict(scene="whiteboard", task="whiteboard", teacher_config={"obstacle": True},
                                policy_config=dict(_POLICY), sim_config={}, runs=2, max_time_s=700.0),
    "whiteboard-nullspace-off": dict(scene="whiteboard", task="whiteboard", teacher_config={"clean_loops": 10},
                                     policy_config={**_POLICY, "nullspace_stiffness": 0.0}, sim_config={}, runs=1,
                                     max_time_s=500.0),
}

# paper Table IV (REFERENCE §3): max / mean / min
PAPER = {
    "demo_time_s": (18.27, 16.81, 15.20),
    "feedback_time_s": (6.4, 4.81, 3.53),
    "adapt_feedback_time_s": (8.0, 5.57, 3.27),
    "data_efficiency_pct": (100.0, 98.54, 94.51),
    "adapt_data_efficiency_pct": (91.67, 83.14, 73.47),
    "consistency_m": (0.004, 0.003, 0.003),
    "adapt_consistency_m": (0.004, 0.003, 0.003),
}
CONSISTENCY_TARGET_M = 0.0036  # paper text: 0.36 cm on average


# -- reading the recording ---------------------------------------------------------------------------------
def _plan(rec: Recording) -> dict:
    ev = rec.events_named("demonstration_finished", "teacher")
    return dict(ev[0][3]) if ev else {}


def _rounds(rec: Recording, teacher_rounds: list[dict] | None) -> list[dict]:
    """Round details with their time window [t0, t1] and the database growth while executing."""
    starts = [e[0] for e in rec.events if e[1] == "teacher" and e[2] in ("round_started", "obstacle_placed")]
    ends = rec.events_named("round_finished", "teacher")
    ex0 = rec.events_named("executing_started", "policy")
    ex1 = rec.events_named("executing_stopped", "policy")
    details = list(teacher_rounds) if teacher_rounds else [e[3] for e in ends]
    out = []
    for i, (t1_ev, d) in enumerate(zip(ends, details)):
        t1 = t1_ev[0]
        t0 = max([s for s in starts if s <= t1], default=rec.t[0])
        a = [e for e in ex0 if t0 <= e[0] <= t1]
        b = [e for e in ex1 if t0 <= e[0] <= t1]
        grown = (b[-1][3]["n_points"] - a[0][3]["n_points"]) if a and b else 0
        t_exec = a[0][0] if a else t0
        out.append({**d, "t0": t0, "t_exec": t_exec, "t1": t1, "appended": int(grown)})
    return out


def _feedback_time(times: list[float]) -> float:
    return feedback_time(sorted(times))


def _forces(rec: Recording) -> np.ndarray:
    return np.array([float(d.get("normal_force", 0.0)) for d in rec.task])


def _loops(rec: Recording, t0: float, t1: float, plan: dict) -> dict:
    """The clean round [t0, t1] cut into loops; positions and joints resampled by loop angle."""
    w = rec.window(t0, t1)
    yz = w.tcp_pos[:, 1:]
    f = _forces(w)
    center = np.asarray(plan.get("loop_center", yz.mean(0)), dtype=float)
    half = np.asarray(plan.get("loop_half", np.ptp(yz, axis=0) / 2 + 1e-9), dtype=float)
    direction = int(plan.get("loop_direction", 1))
    phi = np.unwrap(np.arctan2((yz[:, 1] - center[1]) / half[1], (yz[:, 0] - center[0]) / half[0])) * direction
    touch = np.flatnonzero(f > 0.2)
    if touch.size == 0:
        return {"loops": 0}
    i0 = int(touch[0])
    phi = np.maximum.accumulate(phi[i0:])
    ref = phi[0]
    n = int((phi[-1] - ref) // (2 * np.pi))
    grid = np.linspace(0.0, 2 * np.pi, N_PHASE, endpoint=False)
    pos, q, cells, periods, fmean = [], [], [], [], []
    X, Q, T = w.tcp_pos[i0:], w.q[i0:], w.t[i0:]
    fw = f[i0:]
    wipe = float(plan.get("wipe_force", 2.0))
    origin = plan.get("cell_origin", (-0.2, 0.25))
    cell = float(plan.get("cell_size", 0.02))
    for k in range(n):
        lo, hi = ref + 2 * np.pi * k, ref + 2 * np.pi * (k + 1)
        m = (phi >= lo) & (phi < hi)
        ph, uniq = np.unique(phi[m], return_index=True)
        idx = np.flatnonzero(m)[uniq]
        pos.append(np.stack([np.interp(lo + grid, ph, X[idx, j]) for j in range(3)], 1))
        q.append(np.stack([np.interp(lo + grid, ph, Q[idx, j]) for j in range(7)], 1))
        sel = np.flatnonzero(m)
        periods.append(float(T[sel[-1]] - T[sel[0]]))
        on = sel[fw[sel] >= wipe]
        cells.append({(int((X[i, 1] - origin[0]) // cell), int((X[i, 2] - origin[1]) // cell)) for i in on})
        fmean.append(float(fw[sel].mean()))
    return {"loops": n, "pos": pos, "q": q, "cells": cells, "periods": periods, "force_mean": fmean,
            "force_max": float(fw.max()) if fw.size else 0.0}


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def _worst_pair(curves: list[np.ndarray]) -> float:
    if len(curves) < 2:
        return math.nan
    return max(_rmse(a, b) for a, b in itertools.combinations(curves, 2))


def _desired(plan: dict, obstacle: bool) -> set:
    cells = {tuple(c) for c in plan.get("desired_cells", [])}
    if obstacle and "obstacle_y" in plan:
        y0, y1 = plan["obstacle_y"]
        ox, cs = plan.get("cell_origin", (-0.2, 0.25))[0], plan.get("cell_size", 0.02)
        cells = {c for c in cells if not y0 <= ox + (c[0] + 0.5) * cs <= y1}
    return cells


def _clean_metrics(rec: Recording, r: dict, plan: dict, obstacle: bool) -> dict:
    L = _loops(rec, r["t_exec"], r["t1"], plan)
    n = L["loops"]
    out = {"loops": n}
    if n == 0:
        return out
    steady = L["pos"][1:1 + COMPARED_LOOPS] if n > COMPARED_LOOPS else L["pos"][:COMPARED_LOOPS]
    out["consistency_m"] = _worst_pair(steady)
    out["consistency_first5_m"] = _worst_pair(L["pos"][:COMPARED_LOOPS])
    out["consistency_all_m"] = _worst_pair(L["pos"])
    desired = _desired(plan, obstacle)
    cov = [len(c & desired) / len(desired) if desired else math.nan for c in L["cells"]]
    out["coverage_per_loop"] = [round(v, 4) for v in cov]
    out["coverage_min"] = float(min(cov[1:] if n > 1 else cov))
    out["coverage_mean"] = float(np.mean(cov))
    last = rec.task[rec.at(r["t1"])]
    wiped = {tuple(c) for c in last.get("wiped_cells", [])}
    out["coverage_final"] = len(wiped & desired) / len(desired) if desired else math.nan
    out["board_wiped_fraction"] = float(last.get("wiped_fraction", math.nan))
    qs = [q[0] for q in L["q"]]
    base = qs[1] if n > 1 else qs[0]
    drift = [float(np.linalg.norm(v - base)) for v in qs]
    out["joint_start_drift_rad"] = [round(v, 5) for v in drift]
    out["joint_drift_rad"] = float(max(drift[1:] if n > 1 else drift))
    qsteady = L["q"][1:] if n > 1 else L["q"]
    out["joint_consistency_rad"] = _worst_pair(qsteady)
    out["loop_period_s"] = float(np.mean(L["periods"][1:] if n > 1 else L["periods"]))
    out["normal_force_mean_N"] = float(np.mean(L["force_mean"]))
    out["normal_force_max_N"] = L["force_max"]
    if obstacle and "obstacle_y" in plan:
        y0, y1 = plan["obstacle_y"]
        w = rec.window(r["t_exec"], r["t1"])
        under = (w.tcp_pos[:, 1] >= y0) & (w.tcp_pos[:, 1] <= y1) & (_forces(w) > 0.2)
        zmax = float(w.tcp_pos[under, 2].max()) if under.any() else math.nan
        out["max_z_under_obstacle_m"] = zmax
        out["clearance_m"] = float(plan["obstacle_z_max"] - zmax)
    return out


def _stage(rounds: list[dict], stage: str) -> dict:
    rs = [r for r in rounds if r.get("stage") == stage]
    times = [p[0] for r in rs for p in r.get("pushes", [])]
    inputs = sum(int(r.get("feedback_messages", 0)) for r in rs)
    appended = sum(r["appended"] for r in rs)
    clean = [r for r in rs if r.get("success") and not r.get("feedback")]
    return {"rounds": len(rs), "rounds_of_correction": sum(1 for r in rs if r.get("feedback")),
            "feedback_time_s": _feedback_time(times), "feedback_messages": inputs, "appended": appended,
            "data_efficiency": (inputs - appended) / inputs if inputs else None,
            "clean_round": clean[-1] if clean else None}


def analyse(name: str, rec: Recording, teacher_rounds: list[dict]) -> dict:
    """Per-run metrics of ``whiteboard``, ``whiteboard-obstacle`` or ``whiteboard-nullspace-off``."""
    if name not in SPECS:
        raise KeyError(f"unknown whiteboard experiment {name!r}; known: {sorted(SPECS)}")
    plan = _plan(rec)
    t_rec = rec.events_named("recording_started", "policy")
    t_stop = rec.events_named("recording_stopped", "policy")
    demo = float(sum(b[0] - a[0] for a, b in zip(t_rec, t_stop)))
    rounds = _rounds(rec, teacher_rounds)
    out: dict = {"seed": plan.get("seed"), "demo_time_s": demo, "rounds": len(rounds)}
    orig = _stage(rounds, "original")
    for k in ("feedback_time_s", "feedback_messages", "appended", "data_efficiency", "rounds_of_correction"):
        out[k] = orig[k]
    out["success"] = orig["clean_round"] is not None
    if orig["clean_round"] is not None:
        cm = _clean_metrics(rec, orig["clean_round"], plan, False)
        out.update(cm)
        out["success"] = bool(cm["loops"] >= COMPARED_LOOPS)
    if name == "whiteboard-obstacle":
        adap = _stage(rounds, "obstacle")
        for k in ("feedback_time_s", "feedback_messages", "appended", "data_efficiency", "rounds_of_correction"):
            out[f"adapt_{k}"] = adap[k]
        out["adapt_success"] = adap["clean_round"] is not None
        if adap["clean_round"] is not None:
            cm = _clean_metrics(rec, adap["clean_round"], plan, True)
            out.update({f"adapt_{k}": v for k, v in cm.items()})
            out["adapt_success"] = bool(cm["loops"] >= COMPARED_LOOPS and cm.get("clearance_m", -1) > 0)
    return out


# -- summary and report ----------------------------------------------------------------------------------
def _mmm(values) -> dict:
    v = [float(x) for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not v:
        return {"max": None, "mean": None, "min": None, "n": 0}
    return {"max": max(v), "mean": float(np.mean(v)), "min": min(v), "n": len(v)}


def _pct(v):
    return None if v is None else 100.0 * v


def summarise(name: str, runs: list[dict]) -> dict:
    """Max/mean/min over runs in the paper's Table IV layout, plus success counts and joint drift."""
    s = {"runs": len(runs), "successes": sum(1 for r in runs if r.get("success")),
         "demo_time_s": _mmm(r.get("demo_time_s") for r in runs),
         "feedback_time_s": _mmm(r.get("feedback_time_s") for r in runs),
         "data_efficiency_pct": _mmm(_pct(r.get("data_efficiency")) for r in runs),
         "consistency_m": _mmm(r.get("consistency_m") for r in runs),
         "consistency_first5_m": _mmm(r.get("consistency_first5_m") for r in runs),
         "coverage_min": _mmm(r.get("coverage_min") for r in runs),
         "coverage_final": _mmm(r.get("coverage_final") for r in runs),
         "joint_drift_rad": _mmm(r.get("joint_drift_rad") for r in runs),
         "joint_consistency_rad": _mmm(r.get("joint_consistency_rad") for r in runs),
         "loop_period_s": _mmm(r.get("loop_period_s") for r in runs),
         "normal_force_mean_N": _mmm(r.get("normal_force_mean_N") for r in runs),
         "rounds_of_correction": _mmm(r.get("rounds_of_correction") for r in runs)}
    mean_c = s["consistency_m"]["mean"]
    s["consistency_target_met"] = bool(mean_c is not None and mean_c <= CONSISTENCY_TARGET_M)
    if name == "whiteboard-obstacle":
        s["adapt_successes"] = sum(1 for r in runs if r.get("adapt_success"))
        for k in ("feedback_time_s", "consistency_m", "clearance_m", "coverage_min", "joint_drift_rad",
                  "loop_period_s"):
            s[f"adapt_{k}"] = _mmm(r.get(f"adapt_{k}") for r in runs)
        s["adapt_data_efficiency_pct"] = _mmm(_pct(r.get("adapt_data_efficiency")) for r in runs)
    return s


def _f(v, fmt="{:.3f}"):
    return "–" if v is None else fmt.format(v)


def _table(summary: dict, rows: list[tuple[str, str, str]]) -> str:
    """Markdown: one column pair (ours | paper) per metric, rows max/mean/min."""
    head = "| | " + " | ".join(f"{label} ours | {label} paper" for label, _, _ in rows) + " |"
    sep = "|---" * (1 + 2 * len(rows)) + "|"
    lines = [head, sep]
    for i, stat in enumerate(("max", "mean", "min")):
        cells = []
        for _label, key, fmt in rows:
            ours = summary.get(key, {}).get(stat)
            paper = PAPER.get(key)
            cells += [_f(ours, fmt), _f(paper[i], fmt) if paper else "–"]
        lines.append(f"| **{stat.capitalize()}** | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def report(name: str, summary: dict, runs: list[dict], out_dir: Path, recs: list[Recording]) -> str:
    """Markdown section with our Table IV beside the paper's, the configuration, and the figures."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    spec = SPECS[name]
    seeds = [r.get("seed") for r in runs]
    md = [f"## {name}", ""]
    if name == "whiteboard-nullspace-off":
        md += ["Ablation: the whiteboard session with the null-space policy off (`nullspace_stiffness = 0`):",
               "the controller keeps only the Cartesian impedance and a damped null space, so nothing brings the",
               "joints back to the demonstrated configuration. Compare the joint drift with `whiteboard`.", ""]
    else:
        md += ["One kinesthetic demonstration of a closed wiping loop (a rounded rectangle on the board), corrections",
               "toward the board where the eraser leaves dirt, then a clean round of loops without input",
               "(paper Table IV)." + (" Then an obstacle limits the height over part of the loop and the teacher"
                                      " pushes the loop under it (\"Adap.\")." if name == "whiteboard-obstacle"
                                      else ""), ""]
    rows = [("Demo [s]", "demo_time_s", "{:.2f}"), ("Fdbk [s]", "feedback_time_s", "{:.2f}"),
            ("Data eff. [%]", "data_efficiency_pct", "{:.2f}"), ("Consist. [m]", "consistency_m", "{:.5f}")]
    md += ["Orig.:", "", _table(summary, rows), ""]
    if name == "whiteboard-obstacle":
        rows_a = [("Fdbk [s]", "adapt_feedback_time_s", "{:.2f}"),
                  ("Data eff. [%]", "adapt_data_efficiency_pct", "{:.2f}"),
                  ("Consist. [m]", "adapt_consistency_m", "{:.5f}")]
        md += ["Adap.:", "", _table(summary, rows_a), ""]
    c = summary["consistency_m"]["mean"]
    md += [f"- runs: {summary['runs']}, seeds {seeds}; clean rounds of ≥ {COMPARED_LOOPS} loops: "
           f"{summary['successes']}/{summary['runs']}"
           + (f"; adapted clean rounds under the obstacle: {summary.get('adapt_successes')}/{summary['runs']}"
              if name == "whiteboard-obstacle" else ""),
           f"- consistency (worst pairwise RMSE of the {COMPARED_LOOPS} steady loops): mean {_f(c, '{:.5f}')} m, "
           f"target ≤ {CONSISTENCY_TARGET_M} m: {'met' if summary['consistency_target_met'] else 'MISSED'}; "
           f"with the joining loop: mean {_f(summary['consistency_first5_m']['mean'], '{:.4f}')} m",
           f"- coverage of the wanted area per loop (worst loop): mean {_f(summary['coverage_min']['mean'], '{:.2f}')},"
           f" min {_f(summary['coverage_min']['min'], '{:.2f}')}; after the round "
           f"{_f(summary['coverage_final']['mean'], '{:.2f}')}",
           f"- joint drift at the loop start (vs the first steady loop): mean of the worst "
           f"{_f(summary['joint_drift_rad']['mean'], '{:.4f}')} rad, max "
           f"{_f(summary['joint_drift_rad']['max'], '{:.4f}')} rad; joint RMSE between loops "
           f"{_f(summary['joint_consistency_rad']['mean'], '{:.4f}')} rad",
           f"- loop period {_f(summary['loop_period_s']['mean'], '{:.2f}')} s; mean normal force "
           f"{_f(summary['normal_force_mean_N']['mean'], '{:.2f}')} N (wipe force 2 N)"]
    if name == "whiteboard-obstacle":
        md.append(f"- clearance under the obstacle in the adapted loops: min "
                  f"{_f(summary['adapt_clearance_m']['min'], '{:.4f}')} m, mean "
                  f"{_f(summary['adapt_clearance_m']['mean'], '{:.4f}')} m (the obstacle is a height limit the"
                  f" teacher sees; the simulation has no geometry for it)")
    if name == "whiteboard-nullspace-off":
        on = _sibling_summary(out_dir, "whiteboard")
        if on is not None:
            md.append(f"- with the null-space policy (`whiteboard`, beside this folder): joint drift mean of the worst "
                      f"{_f(on['joint_drift_rad']['mean'], '{:.4f}')} rad, joint RMSE between loops "
                      f"{_f(on['joint_consistency_rad']['mean'], '{:.4f}')} rad, consistency "
                      f"{_f(on['consistency_m']['mean'], '{:.5f}')} m")
    if name == "whiteboard-obstacle":
        md.append(f"- coverage of the wanted area outside the obstacle's columns in the adapted loops (worst loop): mean "
                  f"{_f(summary['adapt_coverage_min']['mean'], '{:.2f}')}: where it is low the adapted loop took a "
                  "short cut back down after the obstacle instead of climbing back to the top edge")
    md += ["", f"Consistency in simulation is far below the paper's 3 mm: the plant is deterministic (no sensor "
           "noise, no friction changes, no person touching it), so once the loop has settled it repeats to tens of "
           "µm; the joining loop (first contact after the approach) is the least consistent one.",
           "", f"Configuration: teacher {spec['teacher_config'] or 'defaults'}, policy {spec['policy_config']}, "
           f"sim {spec['sim_config'] or 'defaults'}, horizon {spec['max_time_s']} s. The lengthscale bound 0.06 m "
           "(authors' code: 0.2 m) keeps the learned field from blurring opposite sides of the 16 cm loop: with "
           "0.2 m the likelihood picks 0.1–0.18 m and the executed loop shrinks toward its centre.", ""]
    figs = _figures(name, runs, out_dir, recs)
    md += [f"![{f.stem}]({f.name})" for f in figs]
    return "\n".join(md) + "\n"


# -- figures ---------------------------------------------------------------------------------------------
def replay_policy(name: str, rec: Recording):
    """The run's policy rebuilt from the recording: the demonstration as the policy server sampled it
    (10 Hz by the robot clock), with the kernel of the session's ``trained`` event (trained again with
    the run's seed if the event has none), then every correction the teacher sent,
    at the TCP position of the tick it was applied in. Returns (policy, demo positions (T, 3))."""
    from ilosa import Policy, PolicyConfig

    plan = _plan(rec)
    a = rec.events_named("recording_started", "policy")[0][0]
    b = rec.events_named("recording_stopped", "policy")[0][0]
    idx, last = [], -math.inf
    for i in np.flatnonzero((rec.t >= a) & (rec.t < b)):
        if rec.t[i] - last >= 0.1 - 1e-9:
            idx.append(i)
            last = rec.t[i]
    X, Q = rec.tcp_pos[idx], rec.q[idx]
    cfg = PolicyConfig.from_dict(SPECS[name]["policy_config"])
    trained = rec.events_named("trained", "policy")
    hp = trained[0][3].get("hyperparameters") if trained else None
    if hp:  # the kernel the session trained, as it announced it: no training again, the same numbers
        cfg = cfg.replace(signal_variance=hp["signal_variance"], noise_variance=hp["noise_variance"],
                          lengthscale=(hp["lengthscale_x"], hp["lengthscale_y"], hp["lengthscale_z"]))
    policy = Policy.from_demonstrations([X], joints=[Q], config=cfg, seed=int(plan.get("seed") or 0),
                                        train=not hp)
    pushes = sorted(p for e in rec.events_named("round_finished", "teacher") for p in e[3].get("pushes", []))
    for p in pushes:  # the state the push was answered to: the tick nearest its time
        i = int(np.argmin(np.abs(rec.t - p[0])))
        policy.correct(rec.tcp_pos[i], np.asarray(p[1:4]))
    return policy, X


def _board_axes(ax, plan: dict, obstacle: bool) -> None:
    import matplotlib.patches as mp

    cs = plan.get("cell_size", 0.02)
    ox, oz = plan.get("cell_origin", (-0.2, 0.25))
    for i, j in plan.get("desired_cells", []):
        ax.add_patch(mp.Rectangle((ox + i * cs, oz + j * cs), cs, cs, color="#cfe3f7", lw=0, zorder=0))
    ax.add_patch(mp.Rectangle((ox, oz), 20 * cs, 15 * cs, fill=False, ec="0.5", lw=0.8))
    if obstacle and "obstacle_y" in plan:
        y0, y1 = plan["obstacle_y"]
        ax.add_patch(mp.Rectangle((y0, plan["obstacle_z_max"]), y1 - y0, 0.56 - plan["obstacle_z_max"],
                                  color="0.55", alpha=0.6, lw=0, hatch="//", zorder=3))
    ax.set_aspect("equal")
    ax.set_xlim(ox - 0.01, ox + 20 * cs + 0.01)
    ax.set_ylim(oz - 0.01, oz + 15 * cs + 0.01)
    ax.set_xlabel("y [m]")
    ax.set_ylabel("z [m]")


def _sibling_summary(out_dir: Path, other: str) -> dict | None:
    """The summary of experiment ``other`` if the runner wrote it beside this one."""
    import json

    try:
        return json.loads((Path(out_dir).parent / other / "metrics.json").read_text())["summary"]
    except (OSError, ValueError, KeyError):
        return None


def _figures(name: str, runs: list[dict], out_dir: Path, recs: list[Recording]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs: list[Path] = []
    if not recs:
        return figs
    rec = recs[0]
    plan = _plan(rec)
    rounds = _rounds(rec, None)
    stages = [("original", "Orig.")] + ([("obstacle", "Adap.")] if name == "whiteboard-obstacle" else [])
    # the overlapping loops of the clean round(s), in the board plane
    fig, axes = plt.subplots(1, len(stages), figsize=(4.2 * len(stages), 3.4), squeeze=False)
    for ax, (stage, label) in zip(axes[0], stages):
        st = _stage(rounds, stage)
        _board_axes(ax, plan, stage == "obstacle")
        if st["clean_round"] is not None:
            L = _loops(rec, st["clean_round"]["t_exec"], st["clean_round"]["t1"], plan)
            for k, p in enumerate(L.get("pos", [])):
                ax.plot(p[:, 1], p[:, 2], color="k" if k else "0.6", lw=0.8)
            ax.set_title(f"{label}: {L['loops']} loops, seed {plan.get('seed')}", fontsize=9)
    fig.tight_layout()
    path = out_dir / f"{name}_loops.png"
    fig.savefig(path, dpi=150)
    plt.close(fig)
    figs.append(path)
    # the attractor field K_s·Δx in the contact plane, from the replayed policy
    try:
        policy, demo = replay_policy(name, rec)
    except (IndexError, KeyError, ValueError):
        policy = None
    if policy is not None:
        ys, zs = np.linspace(-0.2, 0.2, 29), np.linspace(0.25, 0.55, 22)
        Y, Z = np.meshgrid(ys, zs)
        x_contact = float(np.median(demo[:, 0][demo[:, 0] > demo[:, 0].max() - 0.005]))
        P = np.c_[np.full(Y.size, x_contact), Y.ravel(), Z.ravel()]
        cmd = policy.query_batch(P)
        F = cmd.stiffness * cmd.attractor_distance
        fig, ax = plt.subplots(figsize=(5.2, 3.8))
        _board_axes(ax, plan, name == "whiteboard-obstacle")
        qv = ax.quiver(P[:, 1], P[:, 2], F[:, 1], F[:, 2], F[:, 0], cmap="viridis", scale=120, width=0.004,
                       zorder=4)
        fig.colorbar(qv, ax=ax, label="force into the board K·Δx [N]")
        ax.plot(demo[:, 1], demo[:, 2], "r-", lw=0.8, label="demonstration", zorder=5)
        ax.legend(loc="lower right", fontsize=7)
        ax.set_title(f"attractor field K_s·Δx at x = {x_contact:.3f} m (after corrections)", fontsize=9)
        fig.tight_layout()
        path = out_dir / f"{name}_field.png"
        fig.savefig(path, dpi=150)
        plt.close(fig)
        figs.append(path)
    # joint drift across loops
    fig, ax = plt.subplots(figsize=(4.6, 3.0))
    for r in runs:
        for key, style in (("joint_start_drift_rad", "-o"), ("adapt_joint_start_drift_rad", "--s")):
            d = r.get(key)
            if d:
                ax.plot(range(len(d)), d, style, ms=3, label=f"seed {r.get('seed')}" + (" adapted" if "adapt" in key
                                                                                       else ""))
    ax.set_xlabel("loop")
    ax.set_ylabel("|q(loop start) − q(loop 1)| [rad]")
    ax.set_title("joint configuration at the start of each loop", fontsize=9)
    ax.legend(fontsize=6)
    fig.tight_layout()
    path = out_dir / f"{name}_joints.png"
    fig.savefig(path, dpi=150)
    plt.close(fig)
    figs.append(path)
    return figs
