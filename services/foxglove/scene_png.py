"""The 3D scene of a recording drawn headless with matplotlib: what Foxglove's 3D panel shows of it.

:func:`render_recording` replays the recording's JSON channels (``state``, ``cmd/impedance``, events) to the
moment asked for (by default one second into the last execution), builds the primitives with
:mod:`services.foxglove.scene` (the functions that feed the Foxglove channels), moves them into the world frame
with the same forward kinematics, and draws them: the arm's capsules, the attractor arrow and the stiffness
ellipsoid, the stabilising force, the demonstrations, the goal and the field slice through the TCP coloured
by normalised variance.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ilosa.orientation import quat_to_mat

from ..keys import Keys
from .scene import (WORLD, Primitive, command_primitives, demo_primitives, field_primitives, field_slice,
                        link_poses, robot_primitives)


def _to_world(p: Primitive, poses: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and rotation (3, 3) of a primitive in the world frame."""
    base = np.eye(4) if p.frame == WORLD else poses[p.frame]
    local = np.eye(4)
    local[:3, :3], local[:3, 3] = quat_to_mat(np.asarray(p.quat)), p.pos
    world = base @ local
    return world[:3, 3], world[:3, :3]


def moment(path: str | Path, robot: str = "panda", at: float | None = None) -> dict[str, Any]:
    """The session at robot time ``at`` [s] (default: 1 s after the last ``executing_started``, else the end)."""
    from mcap.reader import make_reader

    k = Keys(robot)
    states, commands, events = [], [], []
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(topics=[k.state, k.cmd_impedance, k.events("policy")]):
            msg = json.loads(m.data)
            {k.state: states, k.cmd_impedance: commands}.get(ch.topic, events).append(msg)
    if not states:
        raise ValueError(f"{path} has no {k.state} messages")
    if at is None:
        starts = [e["t"] for e in events if e["name"] == "executing_started"]
        at = starts[-1] + 1.0 if starts else states[-1]["t"]
    state = max((s for s in states if s["t"] <= at), key=lambda s: s["t"], default=states[0])
    cmd = max((c for c in commands if c["t"] <= state["t"]), key=lambda c: c["t"], default=None)
    demos, current, goal = [], None, None
    for e in sorted(events, key=lambda e: e["t"]):
        if e["t"] > state["t"]:
            break
        if e["name"] == "recording_started":
            current = e["t"]
        elif e["name"] == "recording_stopped" and current is not None:
            demos.append(np.array([s["tcp_pos"] for s in states if current <= s["t"] <= e["t"]]))
            current = None
        elif e["name"] == "goal_marked":
            goal = np.asarray(e["detail"]["position"], float)
    return {"t": float(state["t"]), "state": state, "impedance": cmd, "demos": [d for d in demos if len(d) > 1],
            "goal": goal}


def render(m: dict[str, Any], policy: Any, out: str | Path, goal: np.ndarray | None = None) -> str:
    """Draw the moment ``m`` (from :func:`moment`) with the policy's field and stabilising force; returns ``out``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    state = m["state"]
    q, tcp = np.asarray(state["q"], float), np.asarray(state["tcp_pos"], float)
    poses = link_poses(q)
    goal = m["goal"] if m["goal"] is not None else goal
    f_stable = None
    prims = list(robot_primitives())
    if policy is not None:
        f_stable = np.asarray(policy.query(tcp).f_stable, float)
        grid, batch = field_slice(policy, float(tcp[2]), m["demos"])
        prims += field_primitives(grid, batch)
    prims += command_primitives(tcp, m["impedance"], f_stable, goal) + demo_primitives(m["demos"])

    fig = plt.figure(figsize=(8, 7), dpi=110)
    ax = fig.add_subplot(projection="3d")
    u = np.linspace(0, 2 * np.pi, 14)
    v = np.linspace(0, np.pi, 8)
    for p in prims:
        pos, rot = _to_world(p, poses)
        if p.kind == "sphere":
            sx, sy, sz = (np.asarray(p.size) / 2)
            if max(sx, sy, sz) < 0.008:
                ax.scatter(*pos, color=p.rgba[:3], s=18, depthshade=False)
                continue
            pts = np.stack([sx * np.outer(np.cos(u), np.sin(v)), sy * np.outer(np.sin(u), np.sin(v)),
                            sz * np.outer(np.ones_like(u), np.cos(v))], axis=-1) @ rot.T + pos
            ax.plot_surface(pts[..., 0], pts[..., 1], pts[..., 2], color=p.rgba[:3], alpha=p.rgba[3],
                            linewidth=0, shade=True)
        elif p.kind == "cylinder":
            r, length = p.size[0] / 2, p.size[2]
            zz = np.array([-length / 2, length / 2])
            pts = np.stack([r * np.outer(np.cos(u), np.ones(2)), r * np.outer(np.sin(u), np.ones(2)),
                            np.outer(np.ones_like(u), zz)], axis=-1) @ rot.T + pos
            ax.plot_surface(pts[..., 0], pts[..., 1], pts[..., 2], color=p.rgba[:3], alpha=p.rgba[3],
                            linewidth=0, shade=True)
        elif p.kind == "arrow":
            d = rot[:, 0] * p.size[0]
            ax.quiver(*pos, *d, color=p.rgba[:3], linewidth=1.6 if p.size[1] > 0.005 else 1.0,
                      arrow_length_ratio=0.3)
        elif p.kind == "line":
            pts = np.asarray(p.points)
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color=p.rgba[:3], lw=2)
    ax.set_xlim(-0.1, 0.8)
    ax.set_ylim(-0.45, 0.45)
    ax.set_zlim(0.0, 0.9)
    ax.set_box_aspect((0.9, 0.9, 0.9))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.view_init(elev=22, azim=-140)
    mode = (m["impedance"] or {}).get("mode", "hold")
    ax.set_title(f"ILoSA at t = {m['t']:.2f} s ({mode}): attractor (blue), stiffness ellipsoid (orange),\n"
                 f"stabilising force (magenta), demonstration (red), goal (gold);\n"
                 f"field on the slice z = {tcp[2]:.3f} m: direction of K_s·Δx, green certain → red unsure",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return str(out)


def render_recording(path: str | Path, out: str | Path, model: str | Path | None = None,
                     goal: np.ndarray | None = None, at: float | None = None) -> str:
    """:func:`moment` then :func:`render`, with the policy saved at ``model`` (None: no field)."""
    policy = None
    if model is not None:
        from ilosa import Policy
        policy = Policy.load(model)
    return render(moment(path, at=at), policy, out, goal)
