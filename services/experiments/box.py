"""Pushing a box (paper §IV "Pushing a Box", Table III and Fig. 6), and its attractor-only ablation.

The box is heavy (13 kg at μ 0.5: about 64 N of friction), as the paper's "pushing a heavy box": more
force than K_mean·Δ_lim = 24 N, so ILoSA can only push it by raising the stiffness beyond the attractor
cap, while the ablation must move the attractor far out. (With the plant's default 1 kg box, 4.9 N,
both variants push with Δx < Δ_lim at K_mean and differ only by how much the person over-teaches.)

``box``: ILoSA. One kinesthetic demonstration pushes the box with the paddle from its start to the goal
along +y; rounds of execution follow in which the person pushes the SpaceNavigator cap toward the goal
where the box stalls (beyond the attractor cap Δ_lim that raises the stiffness), pulls it back where the
box runs past the goal, and marks the goal once; a round without any input is the clean run. Then a last
execution in which the person lifts the box away about half-way (``remove_box``) and watches the arm
come to rest. ``box-ablation``: the same person and scene, the policy in ``feedback_mode =
"attractor_only"``: feedback only moves the attractor (unbounded) and the stiffness stays at K_mean.
The two are separate experiments so each is one set of real-process runs; the same seeds give the same
person. Each one's report compares itself with the other's ``metrics.json`` beside it when that exists
(``ilosa experiment all`` runs ``box`` first, so the ``box-ablation`` report holds the comparison).

Metrics (per run, from the recording and the teacher's round details):
- demo time: ``recording_started`` → ``recording_stopped`` [s];
- feedback time: the teacher's device messages of all rounds (``feedback_t``), grouped into pushes as
  :class:`services.metrics.SessionMetrics` does [s];
- data efficiency: feedback inputs are the device messages plus the goal marks (each one correction of
  the policy); appended points are the growth of the database from ``trained`` to the last
  ``executing_stopped`` (the goal mark always appends, so 100 % is out of reach, as in the paper);
- goal error: distance of the box from the scene's goal when the clean round ends [m], split into the
  part along the push axis (positive: short of the goal) and the lateral part; success: a clean round
  and goal error ≤ 3 cm;
- removal: the TCP velocity along the push axis against the TCP's position along it in the removal run;
  peak velocity after the box is taken away, the velocity at that moment, where the arm came to rest.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..metrics import GOAL_TOLERANCE_M, SessionMetrics, feedback_time
from .recording import Recording
from .tables import fmt, paper_table, stats

PROFILE_STEP = 2  # keep every 2nd state of the removal run in the metrics (the figure's curve)

# The person grips the paddle firmly to push a heavy box (a 1000 N/m hand would lag 6 cm behind it); a
# heavy box that slides fast overshoots the goal, so the person may need more rounds than the default 8.
_TEACH = dict(scene="box", task="box",
              teacher_config={"variation": 0.2, "hand_stiffness": 4000.0, "hand_damping": 200.0, "max_rounds": 12},
              sim_config={"box_mass": 13.0}, runs=5, max_time_s=240.0)
SPECS: dict[str, dict[str, Any]] = {
    "box": dict(_TEACH, policy_config={}),
    "box-ablation": dict(_TEACH, policy_config={"feedback_mode": "attractor_only"}),
}
VARIANT = {"box": "ILoSA", "box-ablation": "attractor only (unbounded Δx, K = K_mean)"}
COLOR = {"box": "tab:blue", "box-ablation": "tab:red"}

# paper Table III (REFERENCE §3): max / mean / min
PAPER = {
    "demo_time_s": (6.80, 5.23, 4.47),
    "feedback_time_s": (4.53, 4.16, 3.87),
    "data_efficiency": (0.9857, 0.9582, 0.9000),
    "goal_error_m": (0.016, 0.008, 0.001),
}
LABELS = {"demo_time_s": "Demo time [s]", "feedback_time_s": "Feedback time [s]",
          "data_efficiency": "Data efficiency [%]", "goal_error_m": "Goal error of the box [m]",
          "goal_error_along_m": "along the push axis [m]", "goal_error_lateral_m": "lateral [m]",
          "peak_velocity_mps": "Peak velocity after removal [m/s]"}
TARGET_RATIO = 0.5  # paper: the ILoSA peak is less than half the ablation's


def _f(value: Any, digits: int = 3) -> str:
    return "n/a" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:.{digits}f}"


def other(name: str) -> str:
    return "box-ablation" if name == "box" else "box"


# -- reading the recording ---------------------------------------------------------------------------------
def push_frame(rec: Recording) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Goal (3,), box start (3,) and the unit push axis (3,) in the table plane, from the task stream."""
    goal = np.asarray(rec.task[0]["goal"], dtype=float)
    start = np.asarray(rec.task[0]["box_pos"], dtype=float)
    axis = goal - start
    axis[2] = 0.0
    return goal, start, axis / np.linalg.norm(axis)


def _times(rec: Recording, feedback_t: list[float]) -> tuple[float, float]:
    """Demonstration time and feedback time [s], by the rules of :class:`services.metrics.SessionMetrics`."""
    m = SessionMetrics()
    for t, src, name, detail in rec.events:
        if src == "policy" and name in ("recording_started", "recording_stopped"):
            m.feed("event", {"t": t, "name": name, "detail": detail})
    return float(sum(m.demo_times)), feedback_time(sorted(feedback_t))


def _teaching(rec: Recording, rounds: list[dict]) -> dict[str, Any]:
    """Feedback time, inputs and data efficiency from the rounds' notes and the policy's events."""
    times = [t for r in rounds for t in r.get("feedback_t", [])]
    demo_s, feedback_s = _times(rec, times)
    marks = len(rec.events_named("goal_marked", "policy"))
    trained = rec.events_named("trained", "policy")
    stopped = rec.events_named("executing_stopped", "policy")
    n0 = int(trained[-1][3]["n_points"]) if trained else 0
    n1 = int(stopped[-1][3]["n_points"]) if stopped else n0
    inputs = len(times) + marks
    return {"demo_time_s": demo_s, "feedback_time_s": feedback_s, "feedback_messages": len(times), "goal_marks": marks,
            "feedback_inputs": inputs, "appended": n1 - n0, "n_points_trained": n0, "n_points": n1,
            "data_efficiency": (inputs - (n1 - n0)) / inputs if inputs else math.nan,
            "rounds": len(rounds), "rounds_of_correction": sum(1 for r in rounds if r.get("feedback"))}


def _clean_round(rec: Recording, rounds: list[dict], goal: np.ndarray, axis: np.ndarray) -> dict[str, Any]:
    ends = rec.events_named("round_finished", "teacher")
    if not ends or not rounds or rounds[-1].get("feedback", True):
        return {"clean": False, "success": False, "goal_error_m": math.nan, "goal_error_along_m": math.nan,
                "goal_error_lateral_m": math.nan}
    box = np.asarray(rec.task[rec.at(ends[-1][0])]["box_pos"], dtype=float)
    e = goal - box
    along = float(e @ axis)
    err = float(np.linalg.norm(e))
    return {"clean": True, "success": err <= GOAL_TOLERANCE_M, "goal_error_m": err, "goal_error_along_m": along,
            "goal_error_lateral_m": float(np.linalg.norm(e - along * axis)),
            "box_pos_final": [float(v) for v in box]}


def _removal(rec: Recording, goal: np.ndarray, start: np.ndarray, axis: np.ndarray) -> dict[str, Any]:
    began = rec.events_named("removal_started", "teacher")
    removed = rec.events_named("box_removed", "teacher")
    ended = rec.events_named("removal_finished", "teacher")
    if not (began and removed and ended):
        return {"removed": False}
    t_ex = [e[0] for e in rec.events_named("executing_started", "policy") if e[0] >= began[-1][0]]
    t0, t_rm, t1 = (t_ex[0] if t_ex else began[-1][0]), removed[-1][0], ended[-1][0]
    w = rec.window(t0, t1)
    s = (w.tcp_pos - w.tcp_pos[0]) @ axis  # position along the push path from the run's start [m]
    v = w.twist[:, :3] @ axis  # velocity along it [m/s]
    speed = np.linalg.norm(w.twist[:, :3], axis=1)
    i_rm = int(np.searchsorted(w.t, t_rm))
    after = slice(i_rm, None)
    k = i_rm + int(np.argmax(v[after]))
    box_then = np.asarray(w.task[max(i_rm - 1, 0)]["box_pos"], dtype=float)  # the last state with the box
    return {"removed": True, "removal_ended": ended[-1][3].get("ended", ""),
            "box_progress_at_removal": float((box_then - start) @ axis) / float((goal - start) @ axis),
            "removed_at_m": float(s[i_rm]), "velocity_at_removal_mps": float(v[i_rm]),
            "peak_velocity_mps": float(v[k]), "peak_at_m": float(s[k]),
            "peak_speed_mps": float(speed[after].max()),
            "peak_velocity_before_removal_mps": float(v[:i_rm].max(initial=0.0)),
            "rest_at_m": float(s[-1]), "run_after_removal_m": float(s[-1] - s[i_rm]),
            "profile": {"s": [round(float(a), 5) for a in s[::PROFILE_STEP]],
                        "v": [round(float(a), 5) for a in v[::PROFILE_STEP]]}}


def analyse(name: str, rec: Recording, teacher_rounds: list[dict]) -> dict[str, Any]:
    rounds = list(teacher_rounds) if teacher_rounds else [e[3] for e in rec.events_named("round_finished")]
    goal, start, axis = push_frame(rec)
    out: dict[str, Any] = {"variant": VARIANT[name]}
    out.update(_teaching(rec, rounds))
    out.update(_clean_round(rec, rounds, goal, axis))
    out.update(_removal(rec, goal, start, axis))
    return out


# -- summary -------------------------------------------------------------------------------------------------
SUMMARY_KEYS = ("demo_time_s", "feedback_time_s", "data_efficiency", "goal_error_m", "goal_error_along_m",
                "goal_error_lateral_m", "peak_velocity_mps", "velocity_at_removal_mps",
                "peak_velocity_before_removal_mps", "box_progress_at_removal", "run_after_removal_m")


def summarise(name: str, runs: list[dict]) -> dict[str, Any]:
    out: dict[str, Any] = {k: stats([r.get(k) for r in runs]) for k in SUMMARY_KEYS}
    out["successes"] = sum(bool(r.get("success")) for r in runs)
    out["removals"] = sum(bool(r.get("removed")) for r in runs)
    out["runs"] = len(runs)
    return out


def paired_ratios(ilosa_runs: list[dict], ablation_runs: list[dict]) -> list[dict[str, Any]]:
    """Peak velocity after removal, ILoSA over the ablation, for the seeds both have."""
    abl = {r["seed"]: r for r in ablation_runs if r.get("removed")}
    out = []
    for r in ilosa_runs:
        a = abl.get(r.get("seed"))
        if a is not None and r.get("removed") and a["peak_velocity_mps"] > 0:
            out.append({"seed": r["seed"], "ilosa_mps": r["peak_velocity_mps"], "ablation_mps": a["peak_velocity_mps"],
                        "ratio": r["peak_velocity_mps"] / a["peak_velocity_mps"]})
    return out


# -- the field along the push path ------------------------------------------------------------------------------
def field_along_path(model: str | Path, rec: Recording, from_m: float = 0.0) -> dict[str, Any] | None:
    """The learned command along the demonstrated path, from ``from_m`` [m] of it on: the push axis
    component of the attractor distance Δx [m], the stiffness K_s [N/m] and the force K_s·Δx [N]."""
    from ilosa import Policy

    if not model or not Path(model).exists():
        return None
    started = rec.events_named("recording_started", "policy")
    stopped = rec.events_named("recording_stopped", "policy")
    if not started or not stopped:
        return None
    demo = rec.window(started[0][0], stopped[0][0]).tcp_pos
    _, _, axis = push_frame(rec)
    s = (demo - demo[0]) @ axis
    keep = s >= from_m
    if keep.sum() < 2:
        return None
    c = Policy.load(model).query_batch(demo[keep])
    dx = np.asarray(c.attractor_distance) @ axis
    k = np.asarray(c.stiffness) @ np.abs(axis)
    return {"s": s[keep], "delta_x": dx, "stiffness": k, "force": k * dx}


def attractor_clamp() -> float:
    """The plant's bound on the attractor's distance from the TCP in these experiments [m]
    (``SimConfig.max_attractor_distance``): a learned Δx beyond it acts as this much."""
    from sim_bridge import SimConfig

    return SimConfig.from_dict(_TEACH["sim_config"]).max_attractor_distance


def field_summary(run: dict, rec: Recording | None) -> dict[str, float] | None:
    """The learned command ahead of where the box was removed: the largest push force K_s·Δx [N], the
    stiffness there, the largest Δx and K_s, the largest force the plant lets act (Δx clamped to
    :func:`attractor_clamp`) and the free-arm speed index max Δx·√K_s [m·√(N/m)] with the clamped Δx
    (a free arm under critically damped impedance runs at about Δx·√(K_s/Λ)/2)."""
    if rec is None or not run.get("removed"):
        return None
    f = field_along_path(run.get("model"), rec, run["removed_at_m"])
    if f is None:
        return None
    i = int(np.argmax(f["force"]))
    acting = np.clip(f["delta_x"], -attractor_clamp(), attractor_clamp())
    k = np.maximum(f["stiffness"], 0.0)
    return {"force_N": float(f["force"][i]), "stiffness_at_force": float(f["stiffness"][i]),
            "max_delta_x_m": float(f["delta_x"].max()), "max_stiffness": float(f["stiffness"].max()),
            "acting_force_N": float(np.max(k * acting)), "speed_index": float(np.max(acting * np.sqrt(k)))}


# -- report --------------------------------------------------------------------------------------------------
def _sibling(name: str, out_dir: Path) -> dict | None:
    path = out_dir.parent / other(name) / "metrics.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _recording_beside(model: str | None) -> Recording | None:
    """The recording of the run whose model is ``model`` (the runner keeps ``session.mcap`` beside it)."""
    mcap = Path(model).parent / "session.mcap" if model else None
    if mcap is None or not mcap.exists():
        return None
    from .recording import from_mcap

    return from_mcap(mcap)


def report(name: str, summary: dict, runs: list[dict], out_dir: Path, recs: list[Recording]) -> str:
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = [f"Variant: **{VARIANT[name]}**.", "", paper_table(PAPER, summary, LABELS), ""]
    g = summary
    lines += [f"Clean runs with the box within 3 cm of the goal: {g['successes']} of {g['runs']}. Goal error "
              f"split: along the push axis {_f(g['goal_error_along_m']['mean'], 4)} m on average (positive: "
              f"short of the goal), lateral {_f(g['goal_error_lateral_m']['mean'], 4)} m.", "",
              f"Box removal ({g['removals']} of {g['runs']} runs): the box was lifted "
              f"{_f(g['box_progress_at_removal']['mean'], 2)} of the way to the goal on average; peak velocity "
              f"after removal {_f(g['peak_velocity_mps']['mean'])} m/s (max {_f(g['peak_velocity_mps']['max'])}), "
              f"velocity at the removal {_f(g['velocity_at_removal_mps']['mean'])} m/s; the arm ran on "
              f"{_f(g['run_after_removal_m']['mean'])} m before it came to rest.", ""]
    sib = _sibling(name, out_dir)
    sib_runs = sib["runs"] if sib is not None else []
    sib_recs = [_recording_beside(r.get("model")) for r in sib_runs]
    fields = {name: [field_summary(r, recs[i] if i < len(recs) else None) for i, r in enumerate(runs)],
              other(name): [field_summary(r, rec) for r, rec in zip(sib_runs, sib_recs)]}
    pairs: list[dict] = []
    if sib is not None:
        both = {name: runs, other(name): sib_runs}
        index = {n: {r.get("seed"): f for r, f in zip(both[n], fields[n])} for n in both}
        pairs = paired_ratios(both["box"], both["box-ablation"])
        for p in pairs:
            fi, fa = index["box"].get(p["seed"]), index["box-ablation"].get(p["seed"])
            p["predicted"] = fi["speed_index"] / fa["speed_index"] if fi and fa and fa["speed_index"] > 0 else None
    lines += _comparison_section(pairs, sib is not None)
    sets = {name: runs, other(name): sib_runs}
    lines += [f"![velocity against position]({_plot_velocity(sets, out_dir / 'box_velocity.png')})", "",
              "Velocity along the push axis against the TCP's position along it in the removal run (as "
              "the paper's Fig. 6): blue ILoSA, red the attractor-only ablation; a cross marks where the "
              "box was taken away.", ""]
    own = [(i, f) for i, f in enumerate(fields[name]) if f is not None]
    if own:
        lines += ["Learned command ahead of the removal point (largest push force on the demonstrated path, "
                  "from the saved model):", "",
                  "| run | seed | force K_s·Δx [N] | K_s there [N/m] | max Δx [m] | max K_s [N/m] | "
                  "acting force [N] | speed index max Δx·√K_s |", "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {i + 1} | {runs[i]['seed']} | {f['force_N']:.1f} | {f['stiffness_at_force']:.0f} | "
                  f"{f['max_delta_x_m']:.3f} | {f['max_stiffness']:.0f} | {f['acting_force_N']:.1f} | "
                  f"{f['speed_index']:.3f} |" for i, f in own]
        lines += ["", f"The plant never puts the attractor farther than {attractor_clamp():.2f} m from the TCP "
                  "(a safety bound of the simulated controller): the acting force and the speed index use "
                  "Δx clamped to it. A learned Δx beyond it makes the ablation slower than its field alone "
                  "would, which works against the comparison, not for it."]
        lines += ["", "Under critically damped impedance (D = 2√(K_sΛ), Λ the arm's inertia along the push) a "
                  "free arm driven by the field runs at about K_s·Δx/D = Δx·√(K_s/Λ)/2. ILoSA's Δx ≤ Δ_lim "
                  "bounds that by Δ_lim·√(K_max/Λ)/2 whatever the person taught; the ablation's grows with "
                  "the taught Δx. For the same force F > K_mean·Δ_lim the ratio of the two speeds is "
                  "√(K_mean·Δ_lim/F) ≥ √(K_mean/K_max) = 0.55: \"less than half\" needs the ablation's field "
                  "to carry more force than ILoSA's. The person's pushes at successive stalls overlap in the "
                  "GP and add up; ILoSA's sum stops at K_max·Δ_lim = 80 N, the ablation's does not.", ""]
        forces = {n: [f["acting_force_N"] for f in fields[n] if f is not None] for n in fields}
        if forces["box"] and forces["box-ablation"]:
            lines += [f"Largest acting push force ahead of the removal, mean over runs: ILoSA "
                      f"{np.mean(forces['box']):.0f} N, attractor only {np.mean(forces['box-ablation']):.0f} N.", ""]
    profiles = {n: field_along_path(rs[-1].get("model"), rc[-1])
                for n, rs, rc in ((name, runs, recs), (other(name), sib_runs, sib_recs)) if rs and rc and rc[-1]}
    profiles = {n: f for n, f in profiles.items() if f is not None}
    if profiles:
        lines += [f"![command along the push path]({_plot_command(profiles, out_dir / 'box_command.png')})", "",
                  "The learned command along the demonstrated path (push-axis components), last run of each "
                  "variant: ILoSA keeps Δx ≤ Δ_lim and carries extra force in K_s; the ablation carries it "
                  "in Δx at K_mean.", ""]
    model = runs[-1].get("model") if runs else None
    if model and Path(model).exists() and recs:
        fig = _plot_field(model, recs[-1], out_dir / f"{name}_field.png")
        lines += [f"![attractor field]({fig})", "", "Arrows: K_s·Δx in the table plane at the paddle's "
                  "height; shading: normalised variance; red: the demonstration; star: the box goal.", ""]
    keys = ["demo_time_s", "feedback_time_s", "data_efficiency", "goal_error_m", "peak_velocity_mps"]
    lines += ["| run | seed | rounds | " + " | ".join(LABELS[k] for k in keys) + " | clean | removal |",
              "|---|---|---|" + "---|" * (len(keys) + 2)]
    for i, r in enumerate(runs):
        lines.append(f"| {i + 1} | {r['seed']} | {r.get('rounds')} | " + " | ".join(fmt(k, r.get(k)) for k in keys)
                     + f" | {fmt('b', r.get('clean'))} | {r.get('removal_ended', 'none')} |")
    return "\n".join(lines)


def _comparison_section(pairs: list[dict], have_sibling: bool) -> list[str]:
    if not have_sibling:
        return ["The comparison with the other variant appears once both `box` and `box-ablation` have run "
                "into the same output folder.", ""]
    if not pairs:
        return ["No seed has a removal run in both variants: no velocity comparison.", ""]
    ratios = [p["ratio"] for p in pairs]
    mean = sum(ratios) / len(ratios)
    met = sum(1 for r in ratios if r <= TARGET_RATIO)
    lines = ["Peak velocity after the box was removed, same seed (same person) in both variants; the last "
             "column is the ratio the learned fields predict (speed indices, below):", "",
             "| seed | ILoSA [m/s] | attractor only [m/s] | ILoSA / attractor only | predicted |",
             "|---|---|---|---|---|"]
    lines += [f"| {p['seed']} | {p['ilosa_mps']:.3f} | {p['ablation_mps']:.3f} | {p['ratio']:.2f} | "
              f"{_f(p.get('predicted'), 2)} |" for p in pairs]
    lines += ["", f"Mean ratio {mean:.2f}; at most {TARGET_RATIO} (the paper's \"less than half\") in {met} of "
              f"{len(ratios)} seeds: the target is {'met' if mean <= TARGET_RATIO else 'not met'} on average.", ""]
    return lines


def _plot_velocity(sets: dict[str, list[dict]], path: Path) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    for name in ("box", "box-ablation"):
        for j, r in enumerate(sets.get(name, [])):
            if not r.get("removed"):
                continue
            s, v = np.asarray(r["profile"]["s"]), np.asarray(r["profile"]["v"])
            ax.plot(s, v, color=COLOR[name], lw=1.2, alpha=0.75, label=VARIANT[name] if j == 0 else None)
            ax.plot(r["removed_at_m"], r["velocity_at_removal_mps"], "x", color=COLOR[name], ms=8)
    ax.set_xlabel("TCP position along the push path [m]")
    ax.set_ylabel("TCP velocity along the push axis [m/s]")
    ax.set_title("Box removed mid-push")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path.name


def _plot_command(profiles: dict[str, dict], path: Path) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), dpi=110, sharex=True)
    for name in ("box", "box-ablation"):
        f = profiles.get(name)
        if f is None:
            continue
        for ax, key in zip(axes, ("delta_x", "stiffness", "force")):
            ax.plot(f["s"], f[key], color=COLOR[name], lw=1.5, label=VARIANT[name])
    for ax, label in zip(axes, ("Δx [m]", "K_s [N/m]", "K_s·Δx [N]")):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    from ilosa import PolicyConfig

    axes[0].axhline(PolicyConfig().delta_lim, color="k", lw=0.8, ls="--")  # Δ_lim
    axes[0].axhline(attractor_clamp(), color="k", lw=0.8, ls=":")  # the plant's clamp
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("TCP position along the demonstrated push path [m]")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path.name


def _plot_field(model: str, rec: Recording, path: Path, half_width: float = 0.12, n: int = 21) -> str:
    """K_s·Δx over the table plane at the paddle's height, ``half_width`` [m] either side of the
    demonstration, arrows scaled to the largest force, shading the normalised variance."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ilosa import Policy

    started = rec.events_named("recording_started", "policy")
    stopped = rec.events_named("recording_stopped", "policy")
    demo = rec.window(started[0][0], stopped[0][0]).tcp_pos
    goal, _, _ = push_frame(rec)
    lo = demo[:, :2].min(axis=0) - half_width
    hi = demo[:, :2].max(axis=0) + half_width
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    grid = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, float(np.median(demo[:, 2])))]
    c = Policy.load(model).query_batch(grid)
    force = np.asarray(c.stiffness) * np.asarray(c.attractor_distance)
    mag = np.linalg.norm(force[:, :2], axis=1)
    fig, ax = plt.subplots(figsize=(6, 6.5), dpi=110)
    im = ax.pcolormesh(gx, gy, np.asarray(c.variance).reshape(gx.shape), shading="auto", cmap="Greys", vmin=0,
                       vmax=1, alpha=0.6)
    fig.colorbar(im, ax=ax, label="normalised variance", shrink=0.8)
    spacing = (hi[1] - lo[1]) / (n - 1)  # the longest arrow spans 90 % of the grid spacing
    q = ax.quiver(gx, gy, force[:, 0].reshape(gx.shape), force[:, 1].reshape(gx.shape), mag.reshape(gx.shape),
                  cmap="viridis", angles="xy", scale_units="xy", scale=max(mag.max(), 1e-9) / (0.9 * spacing))
    fig.colorbar(q, ax=ax, label="|K_s Δx| [N]", shrink=0.8)
    ax.plot(demo[:, 0], demo[:, 1], "r-", lw=1.5, label="demonstration (TCP)")
    ax.plot(goal[0], goal[1], "b*", ms=14, label="box goal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m] (push axis)")
    ax.set_aspect("equal")
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title("Attractor field K_s·Δx at the paddle's height")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path.name
