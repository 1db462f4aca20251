"""Plug insertion by fifteen non-expert teachers (paper §IV, "Evaluation with Non-Expert Users", Table V).

A square peg (20 mm) goes into a square hole with 1 mm clearance, 30 mm deep, sharp edges. Each run is
one simulated participant (:mod:`teleop.teacher_insert`, persona drawn from the run's seed): a
kinesthetic demonstration, then rounds of execution with corrections, the goal labelled once the peg
is in, until a round inserts the peg without any input. The policy uses the paper's plugging
parameters (K_max 4000 N/m, Δ_lim 0.02 m); everything else is the default.

Per run (:func:`analyse`, from the recording and the teacher's round reports): rounds of correction
(rounds with any input, corrections or the goal label; the clean verification round is not one),
feedback time (time spent pushing the SpaceNavigator, pushes closer than 0.2 s counted as one
continuous input lasting to one device period after the last message), total time (demonstration
plus every round, the verification included), success, data efficiency of the corrections.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from .recording import Recording
from .tables import fmt, paper_table, stats

#: the paper's plugging parameters (§IV: "the only change ... K_max = 4000 N/m and ... 0.02 m")
POLICY = {"k_max": 4000.0, "delta_lim": 0.02}

SPECS: dict[str, dict[str, Any]] = {
    "insert": dict(scene="insert", task="insert", teacher_config={}, policy_config=dict(POLICY), sim_config={},
                   runs=15, max_time_s=100.0),
}

#: Table V (feedback time [s], total time [s], rounds of correction): max, mean, min
PAPER = {"feedback_time_s": (17.49, 4.72, 1.22), "total_time_s": (193.85, 95.84, 54.46),
         "rounds_of_correction": (6, 2.07, 1)}
LABELS = {"feedback_time_s": "Feedback time [s]", "total_time_s": "Total time [s]",
          "rounds_of_correction": "Rounds of correction", "demo_time_s": "Demo time [s]",
          "data_efficiency": "Data efficiency [%]"}
TARGET_MEAN_ROUNDS = 2.07

#: what was found about why participants miss (printed when not all succeed)
FINDINGS = (
    "**Why participants fail here (what we found).** (1) The learnt attractor distance is a velocity field: "
    "the trained kernel puts at least one lengthscale at its 0.2 m bound and the noise variance at its 1e-4 floor "
    "(10 mm std), so the field cannot hold millimetre structure. The first execution rounds the corner between "
    "the carry and the descent and lands the peg 5-20 mm off the hole on the wall's top; the stabilisation prior's "
    "pull back toward the demonstration is about 0.1 mm of attractor per mm of offset there, far too weak for a "
    "±0.5 mm window. (2) A correction changes Δx at every point within a lengthscale (eq. 3 spreads it over the "
    "targets), so a nudge on the rim also bends the descent above it and the next round lands somewhere else; "
    "a uniform lateral change keeps the peg sliding (it is a velocity), which the person has to counter. (3) The "
    "goal label (exact rule) spreads Δx = 0 and 2000 N/m over the mouth region: it undoes part of the round's "
    "lateral corrections and stiffens the axes, where the force-preserving feedback rule turns a 6 mm nudge into "
    "a 19 mm attractor at 600 N/m and the peg shoots across the hole. (4) What does work is the person's way: "
    "press lightly and slide the peg slowly (friction-limited, about 5 mm/s) across the mouth until it drops "
    "(the count of participants who got it in by correcting is above); but the slide catches only if the other "
    "axis is within ±0.5 mm, and the device's dead band (2 mm per axis and message) leaves that last half "
    "millimetre to chance. A clean round without input needs the robot itself to land on the near side of the "
    "hole within that window, which the field above does not give.")
SUCCESS_DEPTH_M = 0.025


def _spans(rec: Recording, start: str, stop: str, source: str) -> list[tuple[float, float]]:
    """(t_start, t_stop) pairs of matching events, in order."""
    out, t0 = [], None
    for t, src, name, _ in rec.events:
        if src != source:
            continue
        if name == start:
            t0 = t
        elif name == stop and t0 is not None:
            out.append((t0, t))
            t0 = None
    return out


def _depth_at(rec: Recording, t: float) -> float:
    return float(rec.task[rec.at(t)].get("insertion_depth", 0.0)) if rec.task else math.nan


def analyse(name: str, rec: Recording, teacher_rounds: list[dict]) -> dict[str, Any]:
    """Per-run metrics of one participant, from the recording (events and task state)."""
    demos = _spans(rec, "recording_started", "recording_stopped", "policy")
    demo_time = float(sum(b - a for a, b in demos))
    demo_depth = _depth_at(rec, demos[-1][1]) if demos else math.nan
    finished = {round(t, 6): d for t, src, n, d in rec.events if n == "round_finished" and src == "teacher"}
    spans = _spans(rec, "round_started", "round_finished", "teacher")
    rounds = []
    for a, b in spans:
        d = dict(finished.get(round(b, 6), {}))
        w = rec.window(a, b)
        depth = np.array([tk.get("insertion_depth", 0.0) for tk in w.task]) if w.task else np.zeros(1)
        rounds.append({"round": d.get("round", len(rounds) + 1), "duration_s": b - a,
                       "feedback": bool(d.get("feedback", False)),
                       "feedback_time_s": float(d.get("feedback_time_s", 0.0)),
                       "feedback_messages": int(d.get("feedback_messages", 0)),
                       "pushes": d.get("pushes", {}), "ended": d.get("ended", ""),
                       "inserted": bool(_depth_at(rec, b) >= SUCCESS_DEPTH_M),
                       "final_depth_m": _depth_at(rec, b), "max_depth_m": float(depth.max())})
    if not rounds and teacher_rounds:  # a recording without round markers: trust the teacher's account
        rounds = [dict(r, duration_s=math.nan) for r in teacher_rounds]
    session = [d for _, src, n, d in rec.events if n == "session_finished" and src == "teacher"]
    persona = dict(session[-1].get("persona", {})) if session else {}
    if not persona:
        started = [d for _, src, n, d in rec.events if n == "demonstration_started"]
        persona = dict(started[0].get("persona", {})) if started else {}
    last = rounds[-1] if rounds else None
    success = bool(last and last["inserted"] and not last["feedback"])
    goal_marks = rec.events_named("goal_marked", "policy")
    trained = rec.events_named("trained", "policy")
    stops = rec.events_named("executing_stopped", "policy")
    n0 = int(trained[0][3].get("n_points", 0)) if trained else 0
    n1 = int(stops[-1][3].get("n_points", n0)) if stops else n0
    messages = int(sum(r["feedback_messages"] for r in rounds))
    appended = max(n1 - n0 - len(goal_marks), 0)
    retries = [d for _, _, n, d in rec.events if n == "demonstration_finished"]
    return {
        "success": success,
        "rounds": len(rounds),
        "rounds_of_correction": int(sum(1 for r in rounds if r["feedback"])),
        "feedback_time_s": float(sum(r["feedback_time_s"] for r in rounds)),
        "demo_time_s": demo_time,
        "total_time_s": demo_time + float(sum(r["duration_s"] for r in rounds)),
        "demo_depth_m": demo_depth,
        "demo_retries": int(retries[0].get("retries", 0)) if retries else 0,
        "goal_marked": bool(goal_marks),
        "goal_depth_m": _depth_at(rec, goal_marks[0][0]) if goal_marks else math.nan,
        "correction_messages": messages,
        "appended_by_corrections": appended,
        "data_efficiency": (messages - appended) / messages if messages else math.nan,
        "final_depth_m": last["final_depth_m"] if last else math.nan,
        "persona": persona,
        "round_details": rounds,
    }


def summarise(name: str, runs: list[dict]) -> dict[str, Any]:
    """Table V's max/mean/min, and how many participants succeeded."""
    out: dict[str, Any] = {k: stats([r[k] for r in runs]) for k in ("feedback_time_s", "total_time_s",
                                                                     "rounds_of_correction", "demo_time_s",
                                                                     "data_efficiency")}
    ok = [r for r in runs if r["success"]]
    out["successes"] = len(ok)
    out["runs"] = len(runs)
    out["rounds_of_correction_successful"] = stats([r["rounds_of_correction"] for r in ok])
    mean_rounds = out["rounds_of_correction"]["mean"]
    out["target"] = {"all_succeed": len(ok) == len(runs),
                     "mean_rounds_at_most_2.07": bool(mean_rounds <= TARGET_MEAN_ROUNDS) if ok else False}
    helped = [r for r in runs if any(d.get("inserted") and d.get("feedback") for d in r.get("round_details", []))]
    out["inserted_with_help"] = len(helped)  # participants who got the peg in at least once by correcting
    habits: dict[str, list[dict]] = {}
    for r in runs:
        habits.setdefault(r.get("persona", {}).get("habit", "?"), []).append(r)
    out["by_habit"] = {h: {"runs": len(rs), "successes": sum(r["success"] for r in rs),
                           "mean_rounds": float(np.mean([r["rounds_of_correction"] for r in rs]))}
                       for h, rs in sorted(habits.items())}
    return out


def report(name: str, summary: dict, runs: list[dict], out_dir: Path, recs: list[Recording]) -> str:
    """Markdown: our Table V beside the paper's, the targets, one row per participant, the figure."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n, ok = summary["runs"], summary["successes"]
    mr = summary["rounds_of_correction"]["mean"]
    lines = [paper_table(PAPER, summary, LABELS), "",
             f"Participants who succeeded (a round inserted the peg ≥ 25 mm without any input): **{ok} of {n}** "
             f"(paper: 15 of 15). Mean rounds of correction: **{fmt('r', mr)}** (target ≤ {TARGET_MEAN_ROUNDS}; "
             f"{'met' if summary['target']['mean_rounds_at_most_2.07'] and ok == n else 'not met'}). "
             f"Data efficiency of the corrections: mean {fmt('data_efficiency', summary['data_efficiency']['mean'])} % "
             f"(paper: 100 %; the goal label, which always appends, is not counted).", "",
             f"Participants who got the peg in during a round by correcting it: {summary.get('inserted_with_help', 0)} "
             f"of {n}.", "",
             "A round of correction is a round in which the participant gave any input (SpaceNavigator "
             "pushes or the goal label); the clean round that ends the session is not counted. Total time is "
             "the demonstration plus every round, robot time. Policy: K_max 4000 N/m, Δ_lim 0.02 m (the paper's "
             "plugging parameters), the rest default. Scene: 20 mm peg, 21 mm hole, 30 mm deep, no chamfer.", ""]
    if ok < n:
        lines += [FINDINGS, ""]
    by = summary.get("by_habit", {})
    if by:
        lines += ["| habit | participants | succeeded | mean rounds of correction |", "|---|---|---|---|"]
        lines += [f"| {h} | {v['runs']} | {v['successes']} | {v['mean_rounds']:.2f} |" for h, v in by.items()]
        lines.append("")
    lines += ["| participant | seed | habit | gain | noise | reaction [s] | patience [s] | rounds of correction | "
              "feedback [s] | total [s] | success |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(runs):
        p = r.get("persona", {})
        lines.append(f"| {i + 1} | {r.get('seed', i)} | {p.get('habit', '?')} | {fmt('g', p.get('gain'))} | "
                     f"{fmt('g', p.get('direction_noise'))} | {fmt('g', p.get('reaction_s'))} | "
                     f"{fmt('g', p.get('patience_s'))} | {r['rounds_of_correction']} | "
                     f"{fmt('f', r['feedback_time_s'])} | {fmt('f', r['total_time_s'])} | {fmt('s', r['success'])} |")
    lines.append("")
    if recs:
        fig = plot_insertions(recs, runs, out_dir / "insert_trajectories.png")
        lines += [f"![insertion trajectories]({fig})", "",
                  "Left: the peg tip's lateral offset from the hole's centre against its height over the mouth, "
                  "for each demonstration (grey) and each participant's last round (blue: inserted without input, "
                  "red: not); the walls' tops are the hatched bands, the hole the gap between them. Right: "
                  "insertion depth over the last round.", ""]
    return "\n".join(lines)


def _tip_path(rec: Recording, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w = rec.window(t0, t1)
    tips = np.array([tk.get("peg_tip", [np.nan] * 3) for tk in w.task], dtype=float).reshape(-1, 3)
    depth = np.array([tk.get("insertion_depth", 0.0) for tk in w.task], dtype=float)
    return w.t - t0, tips, depth


def plot_insertions(recs: list[Recording], runs: list[dict], path: Path, hole=(0.50, 0.15), mouth_z: float = 0.03,
                    hole_half: float = 0.0105) -> str:
    """The figure: peg tip near the hole (lateral offset vs height), and depth over the last round."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for i, rec in enumerate(recs):
        ok = bool(runs[i]["success"]) if i < len(runs) else False
        demos = _spans(rec, "recording_started", "recording_stopped", "policy")
        # a round as executed: from the policy's execution start (after the scene's reset) to its end
        execs = _spans(rec, "executing_started", "executing_stopped", "policy")
        rounds = [next(((x, y) for x, y in execs if a <= x <= b), (a, b))
                  for a, b in _spans(rec, "round_started", "round_finished", "teacher")]
        for (a, b), style in [(d, dict(color="0.6", lw=0.8)) for d in demos[:1]] + \
                [(r, dict(color="tab:blue" if ok else "tab:red", lw=1.0)) for r in rounds[-1:]]:
            _, tips, _ = _tip_path(rec, a, b)
            if not len(tips):
                continue
            off = tips[:, :2] - np.asarray(hole)
            # the signed offset along the axis that moves most near the mouth
            near = tips[:, 2] < mouth_z + 0.03
            axis = int(np.argmax(np.ptp(off[near], axis=0))) if near.sum() > 1 else 0
            ax.plot(1e3 * off[:, axis], 1e3 * (tips[:, 2] - mouth_z), alpha=0.8, **style)
        if rounds:
            a, b = rounds[-1]
            t, _, depth = _tip_path(rec, a, b)
            bx.plot(t, 1e3 * depth, color="tab:blue" if ok else "tab:red", lw=1.0, alpha=0.8)
    for s in (-1, 1):
        ax.fill_between([s * 1e3 * hole_half, s * 1e3 * (hole_half + 0.015)], -1, 0, color="0.8", hatch="//",
                        edgecolor="0.5", lw=0)
    ax.set_xlim(-40, 40)
    ax.set_ylim(-32, 40)
    ax.axhline(-30, color="k", lw=0.8)
    ax.set_xlabel("lateral offset of the peg tip from the hole's centre [mm]")
    ax.set_ylabel("height of the peg tip over the mouth [mm]")
    ax.set_title("Peg tip near the hole")
    bx.axhline(1e3 * SUCCESS_DEPTH_M, color="k", ls="--", lw=0.8)
    bx.set_xlabel("time in the last round [s]")
    bx.set_ylabel("insertion depth [mm]")
    bx.set_title("Insertion depth, last round")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path).name
