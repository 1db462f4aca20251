"""The unplug task (paper §IV-A, Table I): its teacher, analysis, report and the session metrics.

Experiments ``unplug`` (one demonstration) and ``unplug-multi`` (three at different heights). The success
test every session's recording is judged by (:mod:`.outcome`: plug out, goal within 3 cm, a clean round) and
the ``ilosa demo`` report (:mod:`.report`) are this task's too: the demo is one unplug session.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..registry import Experiment, ExperimentSpec, register, register_teacher
from . import analysis, report
from .teacher import UnplugTeacher

#: how the unplug session is taught (the disturbance experiment teaches the same way)
TEACH = dict(scene="unplug", task="unplug", teacher_config={"variation": 0.2}, policy_config={}, sim_config={})


class UnplugExperiment(Experiment):
    doc = analysis.__doc__ or ""

    def analyse(self, rec: Any, teacher_rounds: list[dict]) -> dict[str, Any]:
        return analysis.analyse(rec)

    def summarise(self, runs: list[dict]) -> dict[str, Any]:
        return analysis.summarise(runs)

    def report(self, summary: dict, runs: list[dict], out_dir: Path, recs: list[Any]) -> str:
        return report.report(self.name, summary, runs, out_dir, recs)


register_teacher("unplug", UnplugTeacher)
register(ExperimentSpec(name="unplug", description="Table I: unplug from one demonstration, corrections "
                        "until a clean run", runs=5, **TEACH), UnplugExperiment)
register(ExperimentSpec(name="unplug-multi", description="Table I: unplug from three demonstrations at "
                        "different heights", runs=5,
                        **{**TEACH, "teacher_config": {"variation": 0.2, "demo_heights": [0.03, 0.07, 0.11]}}),
         UnplugExperiment)
