"""Plug insertion by fifteen non-expert teachers (paper §IV, "Evaluation with Non-Expert Users", Table V):
the participant (teacher with a persona per seed), analysis, report and the experiment ``insert``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..registry import Experiment, ExperimentSpec, register, register_teacher
from . import analysis, report
from .teacher import InsertTeacher


class InsertExperiment(Experiment):
    doc = analysis.__doc__ or ""

    def analyse(self, rec: Any, teacher_rounds: list[dict]) -> dict[str, Any]:
        return analysis.analyse(rec, teacher_rounds)

    def summarise(self, runs: list[dict]) -> dict[str, Any]:
        return analysis.summarise(runs)

    def report(self, summary: dict, runs: list[dict], out_dir: Path, recs: list[Any]) -> str:
        return report.report(summary, runs, out_dir, recs)


register_teacher("insert", InsertTeacher)
register(ExperimentSpec(name="insert", description="Table V: fifteen simulated non-expert participants insert "
                        "a peg", scene="insert", task="insert", teacher_config={}, policy_config=dict(analysis.POLICY_CONFIG),
                        sim_config={}, runs=15, max_time_s=100.0), InsertExperiment)
