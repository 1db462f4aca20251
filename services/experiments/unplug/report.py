"""Reports of the unplug task: the experiment's section (Table I beside ours), the ``ilosa demo`` report
(one session beside Table I), and the attractor-field figure both draw."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ...keys import Keys
from ..contract import POLICY, PolicyEvent
from ..metrics import fmt, paper_table
from ..paper import TABLE_I_MULTI, TABLE_I_SINGLE

#: Table I by experiment
PAPER = {"unplug": TABLE_I_SINGLE, "unplug-multi": TABLE_I_MULTI}
TARGET_GOAL_ERROR_M, TARGET_EFFICIENCY = 0.009, 0.95
LABELS = {"demo_time_s": "Demo time [s]", "feedback_time_s": "Feedback time [s]",
          "data_efficiency": "Data efficiency [%]", "goal_error_m": "Goal error [m]"}
ROW_KEYS = ("demo_time_s", "feedback_time_s", "data_efficiency", "goal_error_m")


def report(name: str, summary: dict, runs: list[dict], out_dir: Path, recs: list) -> str:
    """The experiment's markdown section: Table I beside ours, the targets, the field figure, one row a run."""
    lines = [paper_table(PAPER[name], summary, LABELS), ""]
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
    lines += ["| run | seed | " + " | ".join(LABELS[k] for k in ROW_KEYS) + " |",
              "|---|---|" + "---|" * len(ROW_KEYS)]
    for i, r in enumerate(runs):
        lines.append(f"| {i + 1} | {r['seed']} | " + " | ".join(fmt(k, r.get(k)) for k in ROW_KEYS) + " |")
    return "\n".join(lines)


def _plot_field(model: str, rec, path: Path) -> str:
    from ilosa import Policy

    demos, cur = [], None
    for t, _src, name, _d in rec.events:
        if name == PolicyEvent.RECORDING_STARTED:
            cur = [t, None]
        elif name == PolicyEvent.RECORDING_STOPPED and cur is not None:
            cur[1] = t
            w = rec.window(cur[0], cur[1])
            if len(w.t) > 1:
                demos.append(w.tcp_pos[::10])
            cur = None
    goal = rec.task[-1].get("goal") if rec.task else None
    plot_attractor_field(Policy.load(model), demos, path, goal=np.asarray(goal) if goal is not None else None)
    return path.name


def demo_report(metrics: dict[str, Any], figure: str | None, seed: int, clock: str,
                scene3d: str | None = None) -> str:
    """The markdown report of one ``ilosa demo`` run."""
    lines = [
        "# ILoSA demo: unplugging in simulation",
        "",
        f"Simulated Franka Panda (MuJoCo) under Cartesian impedance control, scripted teacher, {clock} clock, "
        f"seed {seed}. Every service ran as its own process on loopback Zenoh peers "
        f"({', '.join('%s (pid %s)' % (s['name'], s['pid']) for s in metrics.get('services', []))}).",
        "",
        "## What happened",
        "",
        f"- One kinesthetic demonstration of {metrics['demo_time_s']:.2f} s (robot time), trained into "
        f"{metrics.get('n_points_after_training', metrics['n_points'])} points.",
        f"- {metrics['rounds']} execution round(s); {metrics['rounds_of_correction']} needed corrections, "
        f"{metrics['feedback_time_s']:.2f} s of feedback in {metrics['feedback_messages']} device messages.",
        f"- Final clean execution: plug {'out' if metrics['plug_out'] else 'still seated'}, goal error "
        f"{fmt('goal_error_m', metrics['goal_error_m'])} m (tolerance 0.03 m): "
        f"**{'success' if metrics['success'] else 'failure'}**.",
        f"- Database: {metrics['n_points']} points; {metrics['feedback_inputs']} feedback inputs of which "
        f"{metrics['appended']} appended points (goal marks included).",
        "",
        "## Rounds",
        "",
        "Two goal errors per round: *measured* is the TCP's distance from the goal in the plant's state at the "
        "moment the round ended (what the metrics use); *seen* is what the scripted person saw when deciding to "
        "end it, a reaction delay (0.25 s) earlier, so the arm may still have been moving.",
        "",
        "| round | corrections given | plug out | goal error measured [m] | goal error seen [m] | ended |",
        "|---|---|---|---|---|---|",
    ]
    for r in metrics.get("round_details", []):
        seen = r.get("goal_error_seen")
        lines.append(f"| {r['round']} | {'yes' if r.get('feedback') else 'no'} | {'yes' if r['plug_out'] else 'no'} "
                     f"| {fmt('goal_error_m', r['goal_error_m'])} "
                     f"| {fmt('goal_error_m', seen) if seen is not None else '—'} | {r.get('ended', '')} |")
    lines += ["", "## Metrics beside the paper (Table I, single demonstration, real Panda, human teachers)", "",
              "| metric | this run | paper max | paper mean | paper min |", "|---|---|---|---|---|"]
    for key, (mx, mean, mn) in TABLE_I_SINGLE.items():
        lines.append(f"| {LABELS[key]} | {fmt(key, metrics.get(key))} | {fmt(key, mx)} | {fmt(key, mean)} "
                     f"| {fmt(key, mn)} |")
    lines += ["", "Demonstration and feedback times are robot (simulated) time. Data efficiency is the share of "
              "feedback inputs that modified existing data instead of appending a point (paper §IV).", ""]
    if figure:
        lines += ["## Learned attractor field", "", f"![attractor field]({figure})", "",
                  "Arrows: the direction of the commanded force K_s·Δx in the plane of the demonstration, coloured "
                  "by its magnitude; shading: normalised variance; line: the demonstration from its start (green); "
                  "the socket and the goal as the plant describes them.", ""]
    if scene3d:
        lines += ["## The 3D scene", "", f"![3D scene]({scene3d})", "",
                  "What Foxglove's 3D panel shows of `session.mcap` (drawn from the same primitives): the arm "
                  "from its measured joints, the attractor arrow and stiffness ellipsoid, the stabilising force, "
                  "the demonstration and the field on the slice through the TCP, coloured by variance.", ""]
    lines += ["## Files", "", "- `metrics.json`: the numbers above", "- `scene.png`: the scene at the end (offscreen)",
              "- `scene3d.png`: the recording's Foxglove 3D scene, drawn headless",
              "- `session.mcap`: every message "
              "(open in Foxglove with `deploy/foxglove-layout.json`)", "- `model.npz`: the learned policy (`ilosa.Policy.load`)",
              "- `logs/`: one log per process", ""]
    return "\n".join(lines)


def plot_attractor_field(policy: Any, demos: list[np.ndarray], path: str | Path, goal: np.ndarray | None = None,
                         plane: str | None = None, n: int = 21, scene_info: dict | None = None) -> str:
    """Draw K_s·Δx as arrows over a slice of the workspace through the demonstrations; returns ``path``.

    plane: two of "xyz", e.g. "yz"; by default the two axes along which the demonstrations extend most. The
    slice sits at the median of the demonstrations along the third axis (named in the title). Arrows show the
    direction of the commanded force, all of one length so that every head reads; colour is its magnitude
    |K_s Δx| [N]. Shading: normalised variance. The demonstrations start at the green circle; ``scene_info``
    (the plant's ``sim/ctl/info``) adds the socket of the unplug scene, and its ``goal`` when ``goal`` is None.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    pts = np.concatenate(demos) if demos else np.zeros((1, 3))
    if plane is None:
        a, b = sorted(np.argsort(np.ptp(pts, axis=0))[-2:])
        plane = "xyz"[a] + "xyz"[b]
    axes = {"x": 0, "y": 1, "z": 2}
    a, b = axes[plane[0]], axes[plane[1]]
    other = 3 - a - b
    info = scene_info or {}
    if goal is None and info.get("goal") is not None:
        goal = np.asarray(info["goal"], dtype=float)
    lo, hi = pts.min(axis=0) - 0.08, pts.max(axis=0) + 0.08
    if b == 2:
        lo[2] = max(lo[2], 0.0)  # nothing below the table
    ga, gb = np.meshgrid(np.linspace(lo[a], hi[a], n), np.linspace(lo[b], hi[b], n))
    slice_at = float(np.median(pts[:, other]))
    grid = np.zeros((ga.size, 3))
    grid[:, a], grid[:, b], grid[:, other] = ga.ravel(), gb.ravel(), slice_at
    batch = policy.query_batch(grid)
    force = np.asarray(batch.stiffness) * np.asarray(batch.attractor_distance)
    var = np.asarray(batch.variance).reshape(ga.shape)
    mag = np.linalg.norm(force[:, [a, b]], axis=1)
    unit = np.where(mag[:, None] > 1e-9, force[:, [a, b]] / np.maximum(mag, 1e-12)[:, None], 0.0)
    fig, ax = plt.subplots(figsize=(8, 6.2), dpi=110)
    im = ax.pcolormesh(ga, gb, var, shading="auto", cmap="Greys", vmin=0, vmax=1, alpha=0.55)
    fig.colorbar(im, ax=ax, label="normalised variance", pad=0.02)
    q = ax.quiver(ga, gb, unit[:, 0].reshape(ga.shape), unit[:, 1].reshape(ga.shape), mag.reshape(ga.shape),
                  cmap="viridis", angles="xy", pivot="mid", scale=n * 1.15, width=0.0045, headwidth=4.0,
                  headlength=4.5, headaxislength=4.0)
    fig.colorbar(q, ax=ax, label=f"|K_s Δx| in the {plane} plane [N]", pad=0.02)
    sock = info.get("socket_pos")
    if sock is not None:
        from sim_bridge.scenes.unplug import SOCKET_HALF_WIDTH

        sock = np.asarray(sock, dtype=float)
        w = SOCKET_HALF_WIDTH
        if b == 2:  # a vertical plane: the block from the table up to the socket face
            rect = Rectangle((sock[a] - w, 0.0), 2 * w, sock[2], facecolor="#d9cfb8", edgecolor="#6b5a3a", lw=1.2)
        else:
            rect = Rectangle((sock[a] - w, sock[b] - w), 2 * w, 2 * w, facecolor="#d9cfb8", edgecolor="#6b5a3a",
                             lw=1.2)
        rect.set_label("socket")
        ax.add_patch(rect)
    for i, d in enumerate(demos):
        ax.plot(d[:, a], d[:, b], "r-", lw=1.8, label="demonstration" if i == 0 else None, zorder=4)
        ax.plot(d[0, a], d[0, b], "o", ms=9, mfc="limegreen", mec="k", label="demonstration start" if i == 0 else None,
                zorder=5)
    if goal is not None:
        ax.plot(goal[a], goal[b], "b*", ms=15, mec="w", label="goal", zorder=5)
    ax.set_xlim(lo[a], hi[a])
    ax.set_ylim(lo[b], hi[b])
    ax.set_xlabel(f"{plane[0]} [m]")
    ax.set_ylabel(f"{plane[1]} [m]")
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    ax.set_title(f"ILoSA attractor field K_s·Δx, slice {'xyz'[other]} = {slice_at:.3f} m")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return str(path)


def demos_from_mcap(path: str | Path, robot: str = "panda") -> list[np.ndarray]:
    """The TCP paths recorded between ``recording_started`` and ``recording_stopped`` in an MCAP file."""
    from mcap.reader import make_reader

    demos: list[list[np.ndarray]] = []
    recording = False
    k = Keys(robot)
    state_topic, policy_events = k.state, k.events(POLICY)
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in (state_topic, policy_events):
                continue  # the Foxglove scene channels are protobuf, and nothing here needs them
            msg = json.loads(message.data)
            if channel.topic == policy_events:
                if msg["name"] == "recording_started":
                    recording = True
                    demos.append([])
                elif msg["name"] == "recording_stopped":
                    recording = False
            elif recording:
                demos[-1].append(np.asarray(msg["tcp_pos"]))
    return [np.asarray(d) for d in demos if len(d) > 1]
