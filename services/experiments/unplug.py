"""Unplugging (paper §IV-A): one demonstration, three demonstrations, and disturbance rejection.

- ``unplug``: single demonstration, corrections until the plug comes out and the goal is reached
  (3 cm); Table I: demonstration time, feedback time, data efficiency, goal error.
- ``unplug-multi``: three demonstrations at different heights; the same metrics, and the wider
  variance furrow.
- ``disturbance``: a policy taught as in ``unplug`` executed while N(10, 5) N per axis is applied
  every 0.2 s (a random sign per axis), with and without the stabilisation prior (Table II), the
  prior bounded at 20 N as in the authors' later code. The goal error is the mean distance from the
  goal over the last 2 s of a 10 s disturbed execution.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from .recording import Recording
from .tables import fmt, paper_table, stats

TEACH = dict(scene="unplug", task="unplug", teacher_config={"variation": 0.2}, policy_config={}, sim_config={})

SPECS: dict[str, dict[str, Any]] = {
    "unplug": dict(TEACH, runs=5),
    "unplug-multi": dict(TEACH, teacher_config={"variation": 0.2, "demo_heights": [0.03, 0.07, 0.11]}, runs=5),
    "disturbance": dict(TEACH, runs=5, phases=("teach", "with_prior", "without_prior"),
                        # the authors raised the prior's force bound from 10 N to 20 N (REFERENCE §2)
                        disturbed=dict(task="disturbance", teacher_config={"duration_s": 10.0},
                                       policy_config={"max_stabilising_force": 20.0})),
}

PAPER = {
    "unplug": {"demo_time_s": (8.00, 6.73, 5.67), "feedback_time_s": (3.47, 1.96, 1.27),
               "data_efficiency": (0.9706, 0.9536, 0.9286), "goal_error_m": (0.016, 0.009, 0.003)},
    "unplug-multi": {"demo_time_s": (28.27, 23.84, 21.40), "feedback_time_s": (2.13, 1.61, 1.40),
                     "data_efficiency": (0.9706, 0.9610, 0.9565), "goal_error_m": (0.030, 0.014, 0.008)},
    "disturbance": {"goal_error_without_prior_m": (0.756, 0.337, 0.073),
                    "goal_error_with_prior_m": (0.040, 0.033, 0.019)},
}
TARGET_GOAL_ERROR_M, TARGET_EFFICIENCY, TARGET_RATIO = 0.009, 0.95, 10.0
LABELS = {"demo_time_s": "Demo time [s]", "feedback_time_s": "Feedback time [s]",
          "data_efficiency": "Data efficiency [%]", "goal_error_m": "Goal error [m]",
          "goal_error_without_prior_m": "Goal error without prior [m]",
          "goal_error_with_prior_m": "Goal error with prior [m]"}


def disturbed_goal_error(rec: Recording, last_s: float = 2.0) -> dict[str, float]:
    """Distance to the goal while disturbed: mean over the last ``last_s`` and maximum [m]."""
    start = rec.events_named("disturbance_started")
    end = rec.events_named("disturbed_run_finished")
    if not start or not end:
        return {"goal_error_m": math.nan, "max_error_m": math.nan}
    t0, t1 = start[0][0], end[0][0]
    w = rec.window(t0, t1)
    goal = np.asarray(w.task[-1]["goal"])
    d = np.linalg.norm(w.tcp_pos - goal, axis=1)
    tail = d[w.t >= t1 - last_s]
    return {"goal_error_m": float(tail.mean()), "max_error_m": float(d.max()), "final_error_m": float(d[-1])}


def analyse(name: str, rec: Recording, teacher_rounds: list[dict]) -> dict[str, Any]:
    if name == "disturbance":
        return disturbed_goal_error(rec)
    return {"demos": len(rec.events_named("recording_started"))}


def summarise(name: str, runs: list[dict]) -> dict[str, Any]:
    if name == "disturbance":
        with_p = [r["with_prior"]["goal_error_m"] for r in runs]
        without = [r["without_prior"]["goal_error_m"] for r in runs]
        s = {"goal_error_with_prior_m": stats(with_p), "goal_error_without_prior_m": stats(without),
             "diverged_without_prior": sum(1 for v in without if v > 0.1),
             "diverged_with_prior": sum(1 for v in with_p if v > 0.1)}
        s["ratio_without_over_with"] = (s["goal_error_without_prior_m"]["mean"] /
                                        max(s["goal_error_with_prior_m"]["mean"], 1e-12))
        return s
    out = {k: stats([r[k] for r in runs]) for k in PAPER[name]}
    out["successes"] = sum(bool(r["success"]) for r in runs)
    out["runs"] = len(runs)
    return out


def report(name: str, summary: dict, runs: list[dict], out_dir: Path, recs: list[Recording]) -> str:
    lines = [paper_table(PAPER[name], summary, LABELS), ""]
    if name == "disturbance":
        lines += [f"Runs that diverged (mean error > 0.1 m): without prior {summary['diverged_without_prior']} of "
                  f"{len(runs)}, with prior {summary['diverged_with_prior']} of {len(runs)}. Mean error without / "
                  f"with the prior: {summary['ratio_without_over_with']:.1f}× (paper: about 10×; target ≥ "
                  f"{TARGET_RATIO:.0f}×: {'met' if summary['ratio_without_over_with'] >= TARGET_RATIO else 'MISSED'}).",
                  ""]
        fig = _plot_disturbed(recs, out_dir / "disturbance.png")
        lines += [f"![disturbed executions]({fig})", ""]
    else:
        err, eff = summary["goal_error_m"]["mean"], summary["data_efficiency"]["mean"]
        lines += [f"Successful (plug out, goal within 3 cm, clean final round): {summary['successes']} of "
                  f"{summary['runs']}.", "",
                  f"Targets (the paper's means): goal error ≤ {TARGET_GOAL_ERROR_M} m: "
                  f"{'met' if err <= TARGET_GOAL_ERROR_M else 'MISSED'} ({err:.4f} m); data efficiency ≥ "
                  f"{TARGET_EFFICIENCY:.0%}: {'met' if eff >= TARGET_EFFICIENCY else 'MISSED'} ({eff:.1%}). "
                  "Data efficiency counts every SpaceNavigator message (20 Hz) that changed the policy; the goal "
                  "mark always appends a point (as in the paper), so a session with few inputs scores low: "
                  "ten messages and one goal give 90 %.", ""]
        model = runs[-1].get("model")
        if model:
            fig = _plot_field(model, recs[-1], out_dir / f"{name}_field.png")
            lines += [f"![attractor field]({fig})", "",
                      "Arrows: K_s·Δx in the plane the demonstrations span; shading: normalised variance "
                      "(the furrow); red: the demonstrations.", ""]
    lines += ["| run | seed | " + " | ".join(LABELS.get(k, k) for k in _row_keys(name)) + " |",
              "|---|---|" + "---|" * len(_row_keys(name))]
    for i, r in enumerate(runs):
        vals = [fmt(k, _get(r, k)) for k in _row_keys(name)]
        lines.append(f"| {i + 1} | {r['seed']} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _row_keys(name: str) -> list[str]:
    if name == "disturbance":
        return ["goal_error_with_prior_m", "goal_error_without_prior_m"]
    return ["demo_time_s", "feedback_time_s", "data_efficiency", "goal_error_m"]


def _get(r: dict, k: str):
    if k == "goal_error_with_prior_m":
        return r["with_prior"]["goal_error_m"]
    if k == "goal_error_without_prior_m":
        return r["without_prior"]["goal_error_m"]
    return r.get(k)


def _plot_field(model: str, rec: Recording, path: Path) -> str:
    from ilosa import Policy

    from ..report import plot_attractor_field

    demos, cur = [], None
    for t, _src, name, _d in rec.events:
        if name == "recording_started":
            cur = [t, None]
        elif name == "recording_stopped" and cur is not None:
            cur[1] = t
            w = rec.window(cur[0], cur[1])
            if len(w.t) > 1:
                demos.append(w.tcp_pos[::10])
            cur = None
    goal = rec.task[-1].get("goal") if rec.task else None
    plot_attractor_field(Policy.load(model), demos, path, goal=np.asarray(goal) if goal is not None else None)
    return path.name


def _plot_disturbed(recs: list[Recording], path: Path) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for rec in recs:
        for variant, color in (("with_prior", "tab:blue"), ("without_prior", "tab:red")):
            r = rec.get(variant) if isinstance(rec, dict) else None
            if r is None:
                continue
            s = r.events_named("disturbance_started")
            e = r.events_named("disturbed_run_finished")
            if not s or not e:
                continue
            w = r.window(s[0][0], e[0][0])
            d = np.linalg.norm(w.tcp_pos - np.asarray(w.task[-1]["goal"]), axis=1)
            ax.plot(w.t - w.t[0], d, color=color, lw=1, alpha=0.8,
                    label=variant.replace("_", " ") if rec is recs[0] else None)
    ax.set_xlabel("time under disturbance [s]")
    ax.set_ylabel("distance to goal [m]")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title("Random disturbances N(10, 5) N every 0.2 s")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path.name
