"""The insertion experiment's report: Table V beside ours, the targets, what we found, one row per
participant, and the trajectories figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..contract import POLICY, TEACHER, Note, PolicyEvent
from ..metrics import fmt, paper_table, spans
from ..paper import TABLE_V
from ..recording import Recording
from .analysis import SUCCESS_DEPTH_M, TARGET_MEAN_ROUNDS

LABELS = {"feedback_time_s": "Feedback time [s]", "total_time_s": "Total time [s]",
          "rounds_of_correction": "Rounds of correction", "demo_time_s": "Demo time [s]",
          "data_efficiency": "Data efficiency [%]"}

#: what was found about the setup (always printed: it is why the numbers look as they do)
FINDINGS = (
    "**What makes insertion work here, and what does not (what we found).** (1) Without a lead-in (the scene "
    "before: a sharp-edged ±0.5 mm window) 0 of 15 succeeded: a learnt field lands the peg a few millimetres "
    "off, and a SpaceNavigator nudge (2 mm per axis and message at the dead band) cannot place it within half a "
    "millimetre. The 6 mm 45° bevel catches a peg up to 6.5 mm off per axis and the straight part below still has "
    "the 1 mm clearance; the socket's friction is 0.3 (at MuJoCo's default 1.0 a 45° bevel lies inside the "
    "friction cone and guides nothing). (2) Training puts the x and z lengthscales at their upper bound (seed 0: "
    "0.2, 0.07, 0.2 m by default; 0.1, 0.07, 0.1 m with the cap) and the noise at its floor. At 0.2 m the field blends the 15 cm carry's sideways attractor into the 4 cm descent, the first "
    "execution lands 5-20 mm off (outside the bevel), and a correction on the rim (eq. 3 spreads it over the "
    "neighbourhood) moves the next landing elsewhere; measured in-process with the same 15 teachers and the "
    "lead-in, 12 of 15 succeeded with mean 3.0 rounds of correction (max 6). "
    "Capping the lengthscales at 0.1 m (the default's initial value), as a user would for a task whose features "
    "are centimetres apart, keeps the descent's field separate from the carry's. (3) The goal label (exact rule) makes Δx = 0 where it is pressed: "
    "a participant who presses it as soon as the peg is in (past 25 mm but not at the floor) may get a next round "
    "that stops just short of 25 mm and presses the peg down once more, and that press moves the field above the "
    "hole too (the table of careful and hasty participants above). With the authors' 'append' rule instead all 15 "
    "were done in one round (measured in-process); the exact rule is the library default and keeps the label's "
    "meaning, so it is kept. (4) Our feedback and total times are far below the paper's: a simulated "
    "person pushes in bursts of 1-6 device messages (0.05-0.3 s), reacts in 0.2-0.5 s, carries the peg at 5-12 "
    "cm/s, and the scene is put back instantly between rounds; the paper's participants held the cap for seconds, "
    "hesitated and put the plug back by hand, which Table V's times include.")

def report(summary: dict, runs: list[dict], out_dir: Path, recs: list[Recording]) -> str:
    """Markdown: our Table V beside the paper's, the targets, one row per participant, the figure."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n, ok = summary["runs"], summary["successes"]
    mr = summary["rounds_of_correction"]["mean"]
    lines = [paper_table(TABLE_V, summary, LABELS), "",
             f"Participants who succeeded (a round inserted the peg ≥ 25 mm without any input): **{ok} of {n}** "
             f"(paper: 15 of 15). Mean rounds of correction: **{fmt('r', mr)}** (target ≤ {TARGET_MEAN_ROUNDS}; "
             f"{'met' if summary['target']['mean_rounds_at_most_2.07'] and ok == n else 'not met'}). "
             f"Data efficiency of the corrections: mean {fmt('data_efficiency', summary['data_efficiency']['mean'])} % "
             f"(paper: 100 %; the goal label, which always appends, is not counted).", "",
             f"Participants who needed SpaceNavigator corrections (not only the goal label) in their first round: "
             f"{summary.get('first_round_corrected', 0)} of {n}; in any round: {summary.get('ever_corrected', 0)} "
             f"of {n}.", "",
             "A round of correction is a round in which the participant gave any input (SpaceNavigator "
             "pushes or the goal label); the clean round that ends the session is not counted, so the minimum "
             "is 1 (the round in which the goal is labelled). Total time is the demonstration plus every round, "
             "robot time. Policy: K_max 4000 N/m, Δ_lim 0.02 m (the paper's plugging parameters), kernel "
             "lengthscales trained within [0.025, 0.1] m, the rest default (goal rule exact). Scene: 20 mm peg, "
             "21 mm hole (1 mm clearance) 30 mm deep with a 6 mm 45° lead-in (33 mm mouth), socket friction 0.3; "
             "success: the peg tip 25 mm below the mouth, i.e. past the bevel in the straight part.", ""]
    if ok < n or not summary["target"]["mean_rounds_at_most_2.07"]:
        lines += ["**Target missed** (15 of 15, mean rounds of correction ≤ 2.07); see below for what we found.", ""]
    lines += [FINDINGS, ""]
    by = summary.get("by_habit", {})
    if by:
        lines += ["| habit | participants | succeeded | mean rounds of correction |", "|---|---|---|---|"]
        lines += [f"| {h} | {v['runs']} | {v['successes']} | {v['mean_rounds']:.2f} |" for h, v in by.items()]
        lines.append("")
    home = summary.get("by_presses_home", {})
    if home:
        lines += ["| presses the peg home before the goal label | participants | succeeded | "
                  "mean rounds of correction |", "|---|---|---|---|"]
        lines += [f"| {fmt('s', {'True': True, 'False': False}.get(k, k))} | {v['runs']} | {v['successes']} | "
                  f"{v['mean_rounds']:.2f} |" for k, v in home.items()]
        lines.append("")
    lines += ["| participant | seed | habit | presses home | lead-in trust | aim error [mm] | gain | noise | "
              "reaction [s] | patience [s] | rounds of correction | feedback [s] | total [s] | success |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(runs):
        p = r.get("persona", {})
        aim = p.get("align_error")
        lines.append(f"| {i + 1} | {r.get('seed', i)} | {p.get('habit', '?')} | {fmt('s', p.get('presses_home'))} | "
                     f"{fmt('g', p.get('lead_in_trust'))} | {fmt('g', None if aim is None else 1e3 * aim)} | "
                     f"{fmt('g', p.get('gain'))} | "
                     f"{fmt('g', p.get('direction_noise'))} | {fmt('g', p.get('reaction_s'))} | "
                     f"{fmt('g', p.get('patience_s'))} | {r['rounds_of_correction']} | "
                     f"{fmt('f', r['feedback_time_s'])} | {fmt('f', r['total_time_s'])} | {fmt('s', r['success'])} |")
    lines.append("")
    if recs:
        fig = plot_insertions(recs, runs, out_dir / "insert_trajectories.png")
        lines += [f"![insertion trajectories]({fig})", "",
                  "Left: the peg tip's lateral offset from the hole's centre against its height over the mouth, "
                  "for each demonstration (grey) and each participant's last round (blue: inserted without input, "
                  "red: not); hatched: the socket's walls and lead-in bevel offset by the peg's "
                  "half width, so the gap is where the peg's centre fits (±0.5 mm below the bevel). Right: "
                  "insertion depth over the last round.", ""]
    return "\n".join(lines)


def _tip_path(rec: Recording, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w = rec.window(t0, t1)
    tips = np.array([tk.get("peg_tip", [np.nan] * 3) for tk in w.task], dtype=float).reshape(-1, 3)
    depth = np.array([tk.get("insertion_depth", 0.0) for tk in w.task], dtype=float)
    return w.t - t0, tips, depth


def plot_insertions(recs: list[Recording], runs: list[dict], path: Path, hole=(0.50, 0.15), mouth_z: float = 0.03,
                    hole_half: float = 0.0105, chamfer: float = 0.006, wall: float = 0.02, peg_half: float = 0.01,
                    hole_depth: float = 0.03) -> str:
    """The figure: peg tip near the hole (lateral offset vs height), and depth over the last round."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for i, rec in enumerate(recs):
        ok = bool(runs[i]["success"]) if i < len(runs) else False
        demos = spans(rec, PolicyEvent.RECORDING_STARTED, PolicyEvent.RECORDING_STOPPED, POLICY)
        # a round as executed: from the policy's execution start (after the scene's reset) to its end
        execs = spans(rec, PolicyEvent.EXECUTING_STARTED, PolicyEvent.EXECUTING_STOPPED, POLICY)
        rounds = [next(((x, y) for x, y in execs if a <= x <= b), (a, b))
                  for a, b in spans(rec, Note.ROUND_STARTED, Note.ROUND_FINISHED, TEACHER)]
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
    for s in (-1, 1):  # the walls with the lead-in bevel, as the peg's centre sees them (less the peg's half width)
        h, c, w, d = 1e3 * (hole_half - peg_half), 1e3 * chamfer, 1e3 * wall, 1e3 * hole_depth
        ax.fill(s * np.array([h, h, h + c, h + w, h + w]), [-d, -c, 0, 0, -d], color="0.85", hatch="//",
                edgecolor="0.6", lw=0)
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
