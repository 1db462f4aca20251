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
  :func:`services.experiments.metrics.feedback_time` [s];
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

from ..contract import POLICY, TEACHER, Note, PolicyEvent
from ..metrics import data_efficiency, demo_time, feedback_time, stats
from ..recording import Recording
from .teacher import WhiteboardRound

N_PHASE = 200
COMPARED_LOOPS = 5
CONSISTENCY_TARGET_M = 0.0036  # paper text: 0.36 cm on average


# -- reading the recording ---------------------------------------------------------------------------------
def plan_of(rec: Recording) -> dict:
    """What the person noted they intend (loop, wanted cells, obstacle) when the demonstration ended."""
    ev = rec.events_named(Note.DEMONSTRATION_FINISHED, TEACHER)
    return dict(ev[0][3]) if ev else {}


def rounds_of(rec: Recording, teacher_rounds: list[dict] | None) -> list[dict]:
    """Round details with their time window [t0, t1] and the database growth while executing."""
    starts = [e[0] for e in rec.events if e[1] == TEACHER and e[2] in (Note.ROUND_STARTED, Note.OBSTACLE_PLACED)]
    ends = rec.events_named(Note.ROUND_FINISHED, TEACHER)
    ex0 = rec.events_named(PolicyEvent.EXECUTING_STARTED, POLICY)
    ex1 = rec.events_named(PolicyEvent.EXECUTING_STOPPED, POLICY)
    details = [WhiteboardRound.of(r).to_dict() for r in (teacher_rounds or [e[3] for e in ends])]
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


def _forces(rec: Recording) -> np.ndarray:
    return np.array([float(d.get("normal_force", 0.0)) for d in rec.task])


def loops_of(rec: Recording, t0: float, t1: float, plan: dict) -> dict:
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
    L = loops_of(rec, r["t_exec"], r["t1"], plan)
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


def stage_of(rounds: list[dict], stage: str) -> dict:
    rs = [r for r in rounds if r.get("stage") == stage]
    times = [p[0] for r in rs for p in r.get("pushes", [])]
    inputs = sum(int(r.get("feedback_messages", 0)) for r in rs)
    appended = sum(r["appended"] for r in rs)
    clean = [r for r in rs if r.get("success") and not r.get("feedback")]
    return {"rounds": len(rs), "rounds_of_correction": sum(1 for r in rs if r.get("feedback")),
            "feedback_time_s": feedback_time(times), "feedback_messages": inputs, "appended": appended,
            "data_efficiency": data_efficiency(inputs, appended),
            "clean_round": clean[-1] if clean else None}


def analyse(rec: Recording, teacher_rounds: list[dict], obstacle: bool = False) -> dict:
    """Per-run metrics of a whiteboard session; ``obstacle``: also the adaptation stage's (``adapt_*``)."""
    plan = plan_of(rec)
    demo = demo_time(rec)
    rounds = rounds_of(rec, teacher_rounds)
    out: dict = {"seed": plan.get("seed"), "demo_time_s": demo, "rounds": len(rounds)}
    orig = stage_of(rounds, "original")
    for k in ("feedback_time_s", "feedback_messages", "appended", "data_efficiency", "rounds_of_correction"):
        out[k] = orig[k]
    out["success"] = orig["clean_round"] is not None
    if orig["clean_round"] is not None:
        cm = _clean_metrics(rec, orig["clean_round"], plan, False)
        out.update(cm)
        out["success"] = bool(cm["loops"] >= COMPARED_LOOPS)
    if obstacle:
        adap = stage_of(rounds, "obstacle")
        for k in ("feedback_time_s", "feedback_messages", "appended", "data_efficiency", "rounds_of_correction"):
            out[f"adapt_{k}"] = adap[k]
        out["adapt_success"] = adap["clean_round"] is not None
        if adap["clean_round"] is not None:
            cm = _clean_metrics(rec, adap["clean_round"], plan, True)
            out.update({f"adapt_{k}": v for k, v in cm.items()})
            out["adapt_success"] = bool(cm["loops"] >= COMPARED_LOOPS and cm.get("clearance_m", -1) > 0)
    return out


def _pct(v):
    return None if v is None else 100.0 * v


def summarise(runs: list[dict], obstacle: bool = False) -> dict:
    """Max/mean/min over runs in the paper's Table IV layout, plus success counts and joint drift."""
    s = {"runs": len(runs), "successes": sum(1 for r in runs if r.get("success")),
         "demo_time_s": stats(r.get("demo_time_s") for r in runs),
         "feedback_time_s": stats(r.get("feedback_time_s") for r in runs),
         "data_efficiency_pct": stats(_pct(r.get("data_efficiency")) for r in runs),
         "consistency_m": stats(r.get("consistency_m") for r in runs),
         "consistency_first5_m": stats(r.get("consistency_first5_m") for r in runs),
         "coverage_min": stats(r.get("coverage_min") for r in runs),
         "coverage_final": stats(r.get("coverage_final") for r in runs),
         "joint_drift_rad": stats(r.get("joint_drift_rad") for r in runs),
         "joint_consistency_rad": stats(r.get("joint_consistency_rad") for r in runs),
         "loop_period_s": stats(r.get("loop_period_s") for r in runs),
         "normal_force_mean_N": stats(r.get("normal_force_mean_N") for r in runs),
         "rounds_of_correction": stats(r.get("rounds_of_correction") for r in runs)}
    mean_c = s["consistency_m"]["mean"]
    s["consistency_target_met"] = bool(mean_c <= CONSISTENCY_TARGET_M)
    if obstacle:
        s["adapt_successes"] = sum(1 for r in runs if r.get("adapt_success"))
        for k in ("feedback_time_s", "consistency_m", "clearance_m", "coverage_min", "joint_drift_rad",
                  "loop_period_s"):
            s[f"adapt_{k}"] = stats(r.get(f"adapt_{k}") for r in runs)
        s["adapt_data_efficiency_pct"] = stats(_pct(r.get("adapt_data_efficiency")) for r in runs)
    return s
