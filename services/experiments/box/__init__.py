"""Pushing a box (paper §IV "Pushing a Box", Table III and Fig. 6) and its attractor-only ablation:
the teacher, analysis and report, and the two experiments ``box`` and ``box-ablation``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..registry import Experiment, ExperimentSpec, register, register_teacher
from . import analysis, report
from .teacher import BoxTeacher

# The person grips the paddle firmly to push a heavy box (a 1000 N/m hand would lag 6 cm behind it); a
# heavy box that slides fast overshoots the goal, so the person may need more rounds than the default 8.
TEACH = dict(scene="box", task="box",
             teacher_config={"variation": 0.2, "hand_stiffness": 4000.0, "hand_damping": 200.0, "max_rounds": 12},
             sim_config=analysis.SIM_CONFIG, runs=5, max_time_s=240.0)


class BoxExperiment(Experiment):
    doc = analysis.__doc__ or ""

    def analyse(self, rec: Any, teacher_rounds: list[dict]) -> dict[str, Any]:
        return analysis.analyse(self.name, rec, teacher_rounds)

    def summarise(self, runs: list[dict]) -> dict[str, Any]:
        return analysis.summarise(runs)

    def report(self, summary: dict, runs: list[dict], out_dir: Path, recs: list[Any]) -> str:
        return report.report(self.name, summary, runs, out_dir, recs)


register_teacher("box", BoxTeacher)
register(ExperimentSpec(name="box", description="Table III: push a heavy box to a goal; remove it mid-push",
                        policy_config={}, **TEACH), BoxExperiment)
# The ablation starts every execution with its attractor up to 0.133 m ahead of the paddle at K_mean (80 N at
# once): a step the equilibrium ramp forbids (services/plant/envelope.py, 0.25 m/s). Under that ramp its
# executions overshoot the goal 5-8 mm and the person brakes in every round, so it never has a clean round
# (seeds 0-2, in process). It is an unsafe variant kept to be measured: its ramp is the TCP speed limit,
# 0.5 m/s, which the speed_limit hold still guards (services/experiments/README.md, "Guards in simulation").
register(ExperimentSpec(name="box-ablation", description="the box session with feedback moving the attractor "
                        "only (K = K_mean)", policy_config={"feedback_mode": "attractor_only"},
                        envelope={"max_equilibrium_speed": 0.5}, **TEACH),
         BoxExperiment)
