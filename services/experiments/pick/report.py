"""The pick experiment's report: successes over the seeds, a table of the runs, and the block's height and the
TCP's over the last (clean) round of every run."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..contract import Note
from ..metrics import fmt

COLUMNS = ("seed", "success", "rounds", "gripper_corrections", "place_error_m", "held_s", "demo_time_s", "n_points")


def report(summary: dict, runs: list[dict], out_dir: Path, recs: list) -> str:
    lines = [f"Successes (block placed at B within 2 cm, let go, in a clean last round): "
             f"**{summary['successes']} of {summary['runs']}**.", ""]
    fig = _plot_last_rounds(recs, out_dir / "pick_rounds.png")
    if fig:
        lines += [f"![last rounds]({fig})", ""]
    lines += ["| run | " + " | ".join(COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    for i, r in enumerate(runs):
        lines.append(f"| {i + 1} | " + " | ".join(fmt(k, r.get(k)) for k in COLUMNS) + " |")
    return "\n".join(lines)


def _plot_last_rounds(recs: list, path: Path) -> str | None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    drawn = False
    for k, rec in enumerate(recs):
        starts = [e[0] for e in rec.events_named(Note.ROUND_STARTED)]
        ends = [e[0] for e in rec.events_named(Note.ROUND_FINISHED)]
        if not starts or not ends:
            continue
        w = rec.window(starts[-1], ends[-1])
        if len(w.t) < 2:
            continue
        block = np.array([t.get("block_pos", [np.nan] * 3) for t in w.task], dtype=float)
        ax.plot(w.t - w.t[0], w.tcp_pos[:, 2], color="tab:blue", lw=1, alpha=0.6, label="TCP z" if not drawn else None)
        ax.plot(w.t - w.t[0], block[:, 2], color="tab:red", lw=1, alpha=0.6, label="block z" if not drawn else None)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("time in the last round [s]")
    ax.set_ylabel("height [m]")
    ax.legend()
    ax.set_title("Last round of every run: the TCP and the block")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path.name
