"""Pick and place with the learned gripper (issue #30): the teacher, analysis and report, and the experiment
``pick`` (``ilosa experiment pick``).

The policy learns lengthscales between 1.5 and 3 cm here (``PICK_POLICY``): the task turns sharply at the block
and at the place (level onto A and straight up off it, straight down onto B and level off it), and the default
bounds (2.5-20 cm) let the likelihood smooth those corners away so that the arm passes above the block
(measured in process, seed 0: with the default bounds training put two lengthscales at 20 cm and the hand came
no lower than 7 cm over A). Its lookahead is one sample (``lookahead: 1``, Δx = x[t+1] − x[t] at 10 Hz): the
fingers take 0.4 s to close, and with the default two samples the arm passed the block about three times as
fast as the person had (in process, seed 0), so the learned close came 2-3 cm late.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..registry import Experiment, ExperimentSpec, register, register_teacher
from . import analysis, report
from .teacher import PickTeacher

PICK_POLICY = {"lengthscale_bounds": [0.015, 0.03], "lengthscale": [0.025, 0.025, 0.025], "lookahead": 1}


class PickExperiment(Experiment):
    doc = analysis.__doc__ or ""

    def analyse(self, rec: Any, teacher_rounds: list[dict]) -> dict[str, Any]:
        return analysis.analyse(rec, teacher_rounds)

    def summarise(self, runs: list[dict]) -> dict[str, Any]:
        return analysis.summarise(runs)

    def report(self, summary: dict, runs: list[dict], out_dir: Path, recs: list[Any]) -> str:
        return report.report(summary, runs, out_dir, recs)


register_teacher("pick", PickTeacher)
register(ExperimentSpec(name="pick", description="pick a block at A with the hand, carry it, place it at B "
                        "(the gripper learned along the demonstration)", scene="pick", task="pick",
                        teacher_config={"variation": 0.2}, policy_config=PICK_POLICY,
                        sim_config={"scene_jitter": 0.02}, runs=10, max_time_s=150.0), PickExperiment)
