"""Insertion into a socket tilted 15°, taught with the SpaceNavigator's rotations (issue #30 item 4, beyond the
paper): orientation learned (``PolicyConfig(orientation="learned")``, :mod:`ilosa.rotation`) against the same
session with the orientation held (the default).

Each run is one simulated person (:mod:`.teacher`, persona from the run's seed) in two sessions with the same
seed, the same scene and the same policy settings but the orientation rule: ``learned`` and ``held``. The scene
is the ``insert`` scene with ``insert_tilt`` = 15° (the socket turned about the base y axis; a 20 mm peg, 1 mm
clearance, 30 mm deep, the 6 mm lead-in bevel). The policy uses the insertion experiment's settings (K_max
4000 N/m, Δ_lim 0.02 m, lengthscales trained within [0.025, 0.1] m). The demonstration cannot tilt the peg (the
simulated hand pulls the TCP, with no torque), so the tilt must be taught with rotations: held, the person's
rotations change nothing and the peg stays upright; learned, they move the orientation attractor.

Per session: success (a round inserts the peg ≥ 25 mm without any input), rounds of correction (rounds with any
input, the goal label included), rotation and translation messages, the peg's angle to the socket's axis and
its depth when the last round ended.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..metrics import fmt, stats
from ..registry import Experiment, ExperimentSpec, register, register_teacher
from ..runner import run_phase, session_part
from ..insert.analysis import POLICY_CONFIG as INSERT_POLICY
from .teacher import TiltRound, TiltTeacher

TILT_RAD = math.radians(15.0)
VARIANTS = {"learned": "learned", "held": "hold"}
POLICY_CONFIG = dict(INSERT_POLICY)


def analyse(rounds: list[dict]) -> dict[str, Any]:
    """One session's metrics from the teacher's round records."""
    rs = [TiltRound.from_dict(r) for r in rounds]
    last = rs[-1] if rs else None
    return {"success": bool(last and last.inserted and not last.feedback),
            "rounds": len(rs), "rounds_of_correction": sum(1 for r in rs if r.feedback),
            "rotation_messages": int(sum(r.rotation_messages for r in rs)),
            "translation_messages": int(sum(r.feedback_messages for r in rs)),
            "ever_inserted": any(r.inserted for r in rs),
            "final_angle_deg": float(last.angle_deg) if last else math.nan,
            "final_depth_m": float(last.depth_seen) if last else math.nan,
            "round_details": [r.to_dict() for r in rs]}


class InsertTiltExperiment(Experiment):
    doc = __doc__ or ""

    def run(self, seed: int, folder: Path, rate: float) -> tuple[dict, Any]:
        spec, out, recs = self.spec, {"seed": seed}, []
        for name, rule in VARIANTS.items():
            ph = run_phase(folder / name, scene=spec.scene, task=spec.task, seed=seed,
                           teacher_config=spec.teacher_config,
                           policy_config={**spec.policy_config, "orientation": rule}, sim_config=spec.sim_config,
                           rate=rate, max_time_s=spec.max_time_s, envelope=spec.envelope)
            m = {**session_part(ph), **analyse(ph.rounds), "wall_s": round(ph.wall_s, 2)}
            if name == "learned":  # the headline numbers are the learned session's
                out.update(m)
            else:
                out[name] = m
            recs.append(ph.recording)
        return out, recs

    def summarise(self, runs: list[dict]) -> dict[str, Any]:
        def part(ms: list[dict]) -> dict[str, Any]:
            return {"successes": sum(bool(m["success"]) for m in ms), "runs": len(ms),
                    "ever_inserted": sum(bool(m["ever_inserted"]) for m in ms),
                    "rounds_of_correction": stats(m["rounds_of_correction"] for m in ms),
                    "rounds_of_correction_successful": stats(m["rounds_of_correction"] for m in ms if m["success"]),
                    "rotation_messages": stats(m["rotation_messages"] for m in ms),
                    "final_angle_deg": stats(m["final_angle_deg"] for m in ms)}
        learned, held = part(runs), part([r["held"] for r in runs])
        return {"learned": learned, "held": held,
                "learned_beats_held": learned["successes"] > held["successes"]}

    def report(self, summary: dict, runs: list[dict], out_dir: Path, recs: list[Any]) -> str:
        L, H = summary["learned"], summary["held"]

        def row(label: str, s: dict) -> str:
            r = s["rounds_of_correction"]
            ok = s["rounds_of_correction_successful"]
            return (f"| {label} | {s['successes']} of {s['runs']} | {s['ever_inserted']} | {fmt('r', r['mean'])} "
                    f"(max {fmt('r', r['max'])}) | {fmt('r', ok['mean'])} | {fmt('r', s['rotation_messages']['mean'])} "
                    f"| {fmt('r', s['final_angle_deg']['mean'])} |")
        lines = [
            "| orientation | success | ever inserted | rounds of correction, mean | rounds, successful, mean | "
            "rotation messages, mean | peg to socket axis at the end, mean [deg] |",
            "|---|---|---|---|---|---|---|", row("learned", L), row("held", H), "",
            f"Learned orientation {'beats' if summary['learned_beats_held'] else 'does not beat'} held orientation "
            f"on these {L['runs']} teachers ({L['successes']} against {H['successes']} successes). A session that "
            "does not succeed ends after the teacher's last round (6).", "",
            "| seed | learned: success, rounds of correction, rotations, final angle [deg], depth [mm] | held: same |",
            "|---|---|---|"]
        for r in runs:
            h = r["held"]
            lines.append(f"| {r['seed']} | {fmt('b', r['success'])}, {r['rounds_of_correction']}, "
                         f"{r['rotation_messages']}, {r['final_angle_deg']:.1f}, {1e3 * r['final_depth_m']:.1f} | "
                         f"{fmt('b', h['success'])}, {h['rounds_of_correction']}, {h['rotation_messages']}, "
                         f"{h['final_angle_deg']:.1f}, {1e3 * h['final_depth_m']:.1f} |")
        return "\n".join(lines)


register_teacher("insert_tilt", TiltTeacher)
register(ExperimentSpec(name="insert_tilt", description="beyond the paper: a 15° tilted socket taught with rotations, "
                        "orientation learned against held", scene="insert", task="insert_tilt",
                        teacher_config={}, policy_config=POLICY_CONFIG, sim_config={"insert_tilt": TILT_RAD},
                        runs=15, max_time_s=150.0), InsertTiltExperiment)

__all__ = ["InsertTiltExperiment", "analyse"]
