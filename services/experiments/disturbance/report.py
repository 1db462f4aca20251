"""The disturbance experiment's report: Table II beside ours, diverged runs, the disturbed executions."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..metrics import fmt, paper_table
from ..paper import TABLE_II
from .analysis import DIVERGED_M, disturbed_window

TARGET_RATIO = 10.0
LABELS = {"goal_error_without_prior_m": "Goal error without prior [m]",
          "goal_error_with_prior_m": "Goal error with prior [m]"}
#: table column → the run's phase it reads the goal error of
ROW_KEYS = {"goal_error_with_prior_m": "with_prior", "goal_error_without_prior_m": "without_prior"}


def report(summary: dict, runs: list[dict], out_dir: Path, recs: list[dict]) -> str:
    ratio = summary["ratio_without_over_with"]
    lines = [paper_table(TABLE_II, summary, LABELS), "",
             f"Runs that diverged (mean error > {DIVERGED_M} m): without prior {summary['diverged_without_prior']} "
             f"of {len(runs)}, with prior {summary['diverged_with_prior']} of {len(runs)}. Mean error without / "
             f"with the prior: {ratio:.1f}× (paper: about 10×; target ≥ {TARGET_RATIO:.0f}×: "
             f"{'met' if ratio >= TARGET_RATIO else 'MISSED'}).", ""]
    fig = _plot_disturbed(recs, out_dir / "disturbance.png")
    lines += [f"![disturbed executions]({fig})", ""]
    lines += ["| run | seed | " + " | ".join(LABELS[k] for k in ROW_KEYS) + " |",
              "|---|---|" + "---|" * len(ROW_KEYS)]
    for i, r in enumerate(runs):
        vals = [fmt(k, r[phase]["goal_error_m"]) for k, phase in ROW_KEYS.items()]
        lines.append(f"| {i + 1} | {r['seed']} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _plot_disturbed(recs: list[dict], path: Path) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for rec in recs:
        for variant, color in (("with_prior", "tab:blue"), ("without_prior", "tab:red")):
            r = rec.get(variant) if isinstance(rec, dict) else None
            w = disturbed_window(r) if r is not None else None
            if w is None:
                continue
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
