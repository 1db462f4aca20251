"""The whiteboard experiments' report: Table IV beside ours ("Orig." and "Adap."), loop consistency,
coverage, joint drift, and the figures (overlapping loops, the replayed attractor field, joint drift)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..contract import POLICY, TEACHER, Note, PolicyEvent
from ..paper import TABLE_IV as PAPER
from ..recording import Recording
from .teacher import WhiteboardRound
from .analysis import COMPARED_LOOPS, CONSISTENCY_TARGET_M, loops_of, plan_of, rounds_of, stage_of


def _f(v, fmt="{:.3f}"):
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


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


def report(spec: Any, summary: dict, runs: list[dict], out_dir: Path, recs: list[Recording]) -> str:
    """Markdown section with our Table IV beside the paper's, the configuration, and the figures
    (``spec``: the experiment's :class:`~services.experiments.registry.ExperimentSpec`)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = spec.name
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
           "", f"Configuration: teacher {dict(spec.teacher_config) or 'defaults'}, policy {dict(spec.policy_config)}, "
           f"sim {dict(spec.sim_config) or 'defaults'}, horizon {spec.max_time_s} s. The lengthscale bound 0.06 m "
           "(authors' code: 0.2 m) keeps the learned field from blurring opposite sides of the 16 cm loop: with "
           "0.2 m the likelihood picks 0.1–0.18 m and the executed loop shrinks toward its centre.", ""]
    figs = _figures(spec, runs, out_dir, recs)
    md += [f"![{f.stem}]({f.name})" for f in figs]
    return "\n".join(md) + "\n"


# -- figures ---------------------------------------------------------------------------------------------
def replay_policy(policy_config: Mapping, rec: Recording):
    """The run's policy rebuilt from the recording: the demonstration as the policy server sampled it
    (10 Hz by the robot clock), with the kernel of the session's ``trained`` event (trained again with
    the run's seed if the event has none), then every correction the teacher sent,
    at the TCP position of the tick it was applied in. Returns (policy, demo positions (T, 3))."""
    from ilosa import Policy, PolicyConfig

    plan = plan_of(rec)
    a = rec.events_named(PolicyEvent.RECORDING_STARTED, POLICY)[0][0]
    b = rec.events_named(PolicyEvent.RECORDING_STOPPED, POLICY)[0][0]
    idx, last = [], -math.inf
    for i in np.flatnonzero((rec.t >= a) & (rec.t < b)):
        if rec.t[i] - last >= 0.1 - 1e-9:
            idx.append(i)
            last = rec.t[i]
    X, Q = rec.tcp_pos[idx], rec.q[idx]
    cfg = PolicyConfig.from_dict(dict(policy_config))
    trained = rec.events_named(PolicyEvent.TRAINED, POLICY)
    hp = trained[0][3].get("hyperparameters") if trained else None
    if hp:  # the kernel the session trained, as it announced it: no training again, the same numbers
        cfg = cfg.replace(signal_variance=hp["signal_variance"], noise_variance=hp["noise_variance"],
                          lengthscale=(hp["lengthscale_x"], hp["lengthscale_y"], hp["lengthscale_z"]))
    policy = Policy.from_demonstrations([X], joints=[Q], config=cfg, seed=int(plan.get("seed") or 0),
                                        train=not hp)
    pushes = sorted(p for e in rec.events_named(Note.ROUND_FINISHED, TEACHER)
                    for p in WhiteboardRound.from_dict(e[3]).pushes)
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
    try:
        return json.loads((Path(out_dir).parent / other / "metrics.json").read_text())["summary"]
    except (OSError, ValueError, KeyError):
        return None


def _figures(spec: Any, runs: list[dict], out_dir: Path, recs: list[Recording]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name = spec.name
    figs: list[Path] = []
    if not recs:
        return figs
    rec = recs[0]
    plan = plan_of(rec)
    rounds = rounds_of(rec, None)
    stages = [("original", "Orig.")] + ([("obstacle", "Adap.")] if name == "whiteboard-obstacle" else [])
    # the overlapping loops of the clean round(s), in the board plane
    fig, axes = plt.subplots(1, len(stages), figsize=(4.2 * len(stages), 3.4), squeeze=False)
    for ax, (stage, label) in zip(axes[0], stages):
        st = stage_of(rounds, stage)
        _board_axes(ax, plan, stage == "obstacle")
        if st["clean_round"] is not None:
            L = loops_of(rec, st["clean_round"]["t_exec"], st["clean_round"]["t1"], plan)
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
        policy, demo = replay_policy(spec.policy_config, rec)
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
