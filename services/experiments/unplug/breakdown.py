"""Where the unplug teacher's feedback seconds and appended points go, seed by seed.

``python -m services.experiments.unplug.breakdown --experiment unplug --seeds 0-19`` runs each seed's
teaching session in one process (:mod:`services.experiments.inprocess`, the lockstep semantics of the real
processes) and splits what the paper's Table I sums up:

- feedback time [s] (the time the person spends pushing the device, :func:`..metrics.feedback_time`) into
  pushes while the plug is still seated (helping the pull) and pushes after it is out (steering the arm to the
  goal), and per round;
- the inputs (device messages plus goal labels) and the appended points into those of the goal label (the
  label always appends a point: Δx = 0 with the goal stiffness) and those of corrections whose normalised
  variance was above the append threshold;
- the goal error [m] of the clean round, and the rounds.

Data efficiency is counted per applied device message (20 Hz here). The authors' loop applies the held cap's
offset once per control tick, 100 Hz (``Interactive_Control`` in ``ILoSA/ILoSA.py`` and ``control_freq`` in
``ILoSA/panda.py`` of franzesegiovanni/ILoSA, revisions 47361d7 and d7425ad), so the same push is five times as
many inputs there. ``data_efficiency_per_tick`` is what the same session scores counted that way (feedback time
× 100 Hz inputs plus the labels), given only where no correction appended (the goal label appends once at any
rate; a correction in an uncertain region would append once per tick there, which we cannot replay).

Data efficiency is ``(inputs − appended) / inputs``. With one appended goal label and no other appended point,
it is ``1 − 1/inputs``: 90 % for ten device messages, and the paper's 96.1 % needs at least 26 inputs. So a
teacher who needs fewer corrections scores a lower data efficiency; the table shows how many inputs each run
needed. Prints one JSON line per seed, then a summary line.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from ..metrics import data_efficiency, feedback_time

#: the authors' control loop rate [Hz], at which their code applies a held SpaceNavigator offset
AUTHORS_CONTROL_HZ = 100.0


def seeds_arg(text: str) -> list[int]:
    """``0-19`` or ``0,3,5`` → the list of seeds."""
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b) + 1) if b else [int(a)])
    return out


def breakdown(name: str, seed: int, teacher_overrides: dict | None = None) -> dict:
    """One seed's session of experiment ``name`` (``unplug`` or ``unplug-multi``), split as the module says.

    teacher_overrides: teacher settings to change from the experiment's (for measuring what a setting does).
    """
    from ilosa import PolicyConfig

    from ..inprocess import run_session
    from ..registry import experiment, make_teacher

    spec = experiment(name).spec
    res = run_session(spec.scene, lambda info: make_teacher(spec.task, info, {**spec.teacher_config, **(teacher_overrides or {}), "seed": seed}),
                      policy_config=PolicyConfig.from_dict(dict(spec.policy_config)), seed=seed)
    tr = res.trace
    fb = np.asarray(tr.feedback)
    pushing = np.linalg.norm(fb, axis=1) > 0
    seated = np.array([bool(task.get("plug_seated", False)) for task in tr.task])
    t = np.asarray(tr.t)
    rounds = [(ti, d.get("round")) for ti, src, name_, d in tr.events if name_ == "round_started"]
    starts = [r[0] for r in rounds] + [np.inf]
    per_round = []
    for i in range(len(rounds)):
        inside = (t >= starts[i]) & (t < starts[i + 1])
        per_round.append(round(feedback_time(t[pushing & inside]), 2))
    goals = sum(1 for _, src, n, _ in tr.events if n == "goal_marked")
    m = res.metrics
    ticks = int(round(float(m["feedback_time_s"]) * AUTHORS_CONTROL_HZ))
    by_corrections = int(m["appended"]) - goals
    per_tick = (round(data_efficiency(ticks + goals, goals), 4) if by_corrections == 0 and ticks + goals else None)
    return {"seed": seed, "success": bool(res.teacher.success), "rounds": len(rounds),
            "goal_error_m": round(float(m["goal_error_m"]), 4),
            "feedback_time_s": round(float(m["feedback_time_s"]), 2),
            "pull_s": round(feedback_time(t[pushing & seated]), 2),
            "to_goal_s": round(feedback_time(t[pushing & ~seated]), 2),
            "per_round_s": per_round, "device_messages": int(pushing.sum()), "goal_labels": goals,
            "inputs": int(m["feedback_inputs"]), "appended": int(m["appended"]),
            "appended_by_corrections": by_corrections,
            "data_efficiency": round(float(m["data_efficiency"]), 4), "data_efficiency_per_tick": per_tick}


def summary(rows: list[dict]) -> dict:
    """Means over the rows of the figures that add up to the feedback time and the data efficiency."""
    keys = ("feedback_time_s", "pull_s", "to_goal_s", "rounds", "inputs", "appended", "appended_by_corrections",
            "data_efficiency", "goal_error_m")
    out = {k: round(float(np.mean([r[k] for r in rows])), 4) for k in keys}
    for k in ("feedback_time_s", "data_efficiency", "goal_error_m"):
        out[k + "_range"] = [float(min(r[k] for r in rows)), float(max(r[k] for r in rows))]
    per_tick = [r["data_efficiency_per_tick"] for r in rows if r.get("data_efficiency_per_tick") is not None]
    out["data_efficiency_per_tick"] = round(float(np.mean(per_tick)), 4) if per_tick else None
    out["runs"], out["successes"] = len(rows), sum(r["success"] for r in rows)
    out["rounds_with_feedback_after_the_first"] = round(float(np.mean(
        [sum(1 for s in r["per_round_s"][1:] if s > 0) for r in rows])), 2)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.experiments.unplug.breakdown",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--experiment", choices=("unplug", "unplug-multi"), default="unplug")
    ap.add_argument("--seeds", type=seeds_arg, default=seeds_arg("0-19"), help="e.g. 0-19 or 0,5,7 (default 0-19)")
    args = ap.parse_args(argv)
    rows = []
    for seed in args.seeds:
        rows.append(breakdown(args.experiment, seed))
        print(json.dumps(rows[-1]), flush=True)
    print(json.dumps({"summary": summary(rows)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
