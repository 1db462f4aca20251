"""Wiping a whiteboard (paper §IV "Cleaning a Whiteboard", Table IV): the teacher, analysis and report, and
the experiments ``whiteboard``, ``whiteboard-obstacle`` (adaptation under an obstacle) and
``whiteboard-nullspace-off`` (the null-space ablation)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..registry import Experiment, ExperimentSpec, register, register_teacher
from . import analysis, report
from .teacher import WhiteboardTeacher

#: lengthscales bounded at 0.06 m so the field does not blur opposite sides of the 16 cm loop
POLICY = {"lengthscale_bounds": [0.025, 0.06], "lengthscale": [0.05, 0.05, 0.05]}


class WhiteboardExperiment(Experiment):
    doc = analysis.__doc__ or ""

    @property
    def obstacle(self) -> bool:
        return bool(self.spec.teacher_config.get("obstacle", False))

    def analyse(self, rec: Any, teacher_rounds: list[dict]) -> dict[str, Any]:
        return analysis.analyse(rec, teacher_rounds, self.obstacle)

    def summarise(self, runs: list[dict]) -> dict[str, Any]:
        return analysis.summarise(runs, self.obstacle)

    def report(self, summary: dict, runs: list[dict], out_dir: Path, recs: list[Any]) -> str:
        return report.report(self.spec, summary, runs, out_dir, recs)


register_teacher("whiteboard", WhiteboardTeacher)
_COMMON = dict(scene="whiteboard", task="whiteboard", sim_config={})
register(ExperimentSpec(name="whiteboard", description="Table IV Orig.: wipe a closed loop, corrections press "
                        "where it leaves dirt", teacher_config={}, policy_config=dict(POLICY), runs=2,
                        max_time_s=400.0, **_COMMON), WhiteboardExperiment)
register(ExperimentSpec(name="whiteboard-obstacle", description="Table IV Adap.: then push the loop under an "
                        "obstacle", teacher_config={"obstacle": True}, policy_config=dict(POLICY), runs=2,
                        max_time_s=700.0, **_COMMON), WhiteboardExperiment)
register(ExperimentSpec(name="whiteboard-nullspace-off", description="the whiteboard session without the "
                        "null-space policy: joint drift across loops", teacher_config={"clean_loops": 10},
                        policy_config={**POLICY, "nullspace_stiffness": 0.0}, runs=1, max_time_s=500.0, **_COMMON),
         WhiteboardExperiment)
