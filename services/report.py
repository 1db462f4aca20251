"""Reports of a teaching session: the metrics table beside the paper's, and the attractor-field figure."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

#: paper Table I, single demonstration (max, mean, min)
PAPER_UNPLUG_SINGLE = {
    "demo_time_s": (8.00, 6.73, 5.67),
    "feedback_time_s": (3.47, 1.96, 1.27),
    "data_efficiency": (0.9706, 0.9536, 0.9286),
    "goal_error_m": (0.016, 0.009, 0.003),
}

_LABELS = {"demo_time_s": "Demo time [s]", "feedback_time_s": "Feedback time [s]",
           "data_efficiency": "Data efficiency [%]", "goal_error_m": "Goal error [m]"}


def _fmt(key: str, value: float) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if key == "data_efficiency":
        return f"{100 * value:.2f}"
    if key == "goal_error_m":
        return f"{value:.4f}"
    return f"{value:.2f}"


def demo_report(metrics: dict[str, Any], figure: str | None, seed: int, clock: str) -> str:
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
        f"{_fmt('goal_error_m', metrics['goal_error_m'])} m (tolerance 0.03 m): "
        f"**{'success' if metrics['success'] else 'failure'}**.",
        f"- Database: {metrics['n_points']} points; {metrics['feedback_inputs']} feedback inputs of which "
        f"{metrics['appended']} appended points (goal marks included).",
        "",
        "## Rounds",
        "",
        "| round | corrections given | plug out | goal error [m] | ended |",
        "|---|---|---|---|---|",
    ]
    for r in metrics.get("round_details", []):
        lines.append(f"| {r['round']} | {'yes' if r.get('feedback') else 'no'} | {'yes' if r['plug_out'] else 'no'} "
                     f"| {_fmt('goal_error_m', r['goal_error_m'])} | {r.get('ended', '')} |")
    lines += ["", "## Metrics beside the paper (Table I, single demonstration, real Panda, human teachers)", "",
              "| metric | this run | paper max | paper mean | paper min |", "|---|---|---|---|---|"]
    for key, (mx, mean, mn) in PAPER_UNPLUG_SINGLE.items():
        lines.append(f"| {_LABELS[key]} | {_fmt(key, metrics.get(key))} | {_fmt(key, mx)} | {_fmt(key, mean)} "
                     f"| {_fmt(key, mn)} |")
    lines += ["", "Demonstration and feedback times are robot (simulated) time. Data efficiency is the share of "
              "feedback inputs that modified existing data instead of appending a point (paper §IV).", ""]
    if figure:
        lines += ["## Learned attractor field", "", f"![attractor field]({figure})", "",
                  "Arrows: the commanded force K_s·Δx in the plane of the demonstration; shading: normalised "
                  "variance; line: the demonstration.", ""]
    lines += ["## Files", "", "- `metrics.json`: the numbers above", "- `scene.png`: the scene at the end (offscreen)",
              "- `session.mcap`: every message "
              "(open in Foxglove Studio)", "- `model.npz`: the learned policy (`ilosa.Policy.load`)",
              "- `logs/`: one log per process", ""]
    return "\n".join(lines)


def plot_attractor_field(policy: Any, demos: list[np.ndarray], path: str | Path, goal: np.ndarray | None = None,
                         plane: str | None = None, n: int = 25) -> str:
    """Draw K_s·Δx as arrows over a slice of the workspace through the demonstrations; returns ``path``.

    plane: two of "xyz", e.g. "yz"; by default the two axes along which the demonstrations extend most.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = np.concatenate(demos) if demos else np.zeros((1, 3))
    if plane is None:
        a, b = sorted(np.argsort(np.ptp(pts, axis=0))[-2:])
        plane = "xyz"[a] + "xyz"[b]
    axes = {"x": 0, "y": 1, "z": 2}
    a, b = axes[plane[0]], axes[plane[1]]
    other = 3 - a - b
    lo, hi = pts.min(axis=0) - 0.08, pts.max(axis=0) + 0.08
    ga, gb = np.meshgrid(np.linspace(lo[a], hi[a], n), np.linspace(lo[b], hi[b], n))
    grid = np.zeros((ga.size, 3))
    grid[:, a], grid[:, b], grid[:, other] = ga.ravel(), gb.ravel(), float(np.median(pts[:, other]))
    batch = policy.query_batch(grid)
    force = np.asarray(batch.stiffness) * np.asarray(batch.attractor_distance)
    var = np.asarray(batch.variance).reshape(ga.shape)
    fig, ax = plt.subplots(figsize=(7, 5.5), dpi=110)
    im = ax.pcolormesh(ga, gb, var, shading="auto", cmap="Greys", vmin=0, vmax=1, alpha=0.6)
    fig.colorbar(im, ax=ax, label="normalised variance")
    q = ax.quiver(ga, gb, force[:, a].reshape(ga.shape), force[:, b].reshape(ga.shape),
                  np.linalg.norm(force, axis=1).reshape(ga.shape), cmap="viridis", angles="xy")
    fig.colorbar(q, ax=ax, label="|K_s Δx| [N]")
    for d in demos:
        ax.plot(d[:, a], d[:, b], "r-", lw=1.5, label="demonstration" if d is demos[0] else None)
    if goal is not None:
        ax.plot(goal[a], goal[b], "b*", ms=14, label="goal")
    ax.set_xlabel(f"{plane[0]} [m]")
    ax.set_ylabel(f"{plane[1]} [m]")
    ax.set_aspect("equal")
    ax.legend(loc="best")
    ax.set_title("ILoSA attractor field K_s·Δx")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return str(path)


def demos_from_mcap(path: str | Path, robot: str = "panda") -> list[np.ndarray]:
    """The TCP paths recorded between ``recording_started`` and ``recording_stopped`` in an MCAP file."""
    from mcap.reader import make_reader

    demos: list[list[np.ndarray]] = []
    recording = False
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            msg = json.loads(message.data)
            if channel.topic.endswith("/events/policy"):
                if msg["name"] == "recording_started":
                    recording = True
                    demos.append([])
                elif msg["name"] == "recording_stopped":
                    recording = False
            elif recording and channel.topic == f"ilosa/{robot}/state":
                demos[-1].append(np.asarray(msg["tcp_pos"]))
    return [np.asarray(d) for d in demos if len(d) > 1]
