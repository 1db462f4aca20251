"""The experiment registry: a throw-away experiment registered the way a folder does it, run end to end;
the registry's contents; and ``ilosa experiment`` list and argument errors as a real process."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ilosa import PolicyConfig
from ilosa.errors import ConfigError
from services.experiments import registry
from services.experiments.contract import Note, PolicyEvent, RoundRecord
from services.experiments.inprocess import run_session
from services.experiments.metrics import demo_time, stats
from services.experiments.recording import from_trace
from services.experiments.registry import Experiment, ExperimentSpec
from services.experiments.teacher import Teacher, TeacherAction

ROOT = Path(__file__).resolve().parents[2]


# -- a tiny experiment: lift the TCP by hand 4 cm, train, execute once, note where it went ------------------------
@dataclass(frozen=True)
class LiftConfig:
    lift_m: float = 0.04
    hand_stiffness: float = 1000.0
    hand_damping: float = 60.0
    feedback_hz: float = 20.0
    device_scale: float = 0.04
    seed: int = 0


@dataclass(frozen=True)
class LiftRound(RoundRecord):
    height_seen: float = 0.0


class LiftTeacher(Teacher):
    """Grips the arm, lifts it ``lift_m`` in 1 s (a demonstration), trains, executes for 1 s, stops."""

    Config = LiftConfig
    task = "lift-test"

    def __init__(self, scene: dict, config: LiftConfig = LiftConfig()) -> None:
        super().__init__(config)
        self.start: np.ndarray | None = None

    def step(self, obs: dict) -> TeacherAction:
        t, x = float(obs["t"]), np.asarray(obs["tcp_pos"], dtype=float)
        if self.phase == "start":
            self.start = x.copy()
            self._goto("demo", t)
            return TeacherAction(event="record", note=Note.DEMONSTRATION_STARTED)
        if self.phase == "demo":
            s = min((t - self.phase_t) / 1.0, 1.0)
            if s >= 1.0 and t - self.phase_t >= 1.5:
                self._goto("trained", t)
                return TeacherAction(event="train", note=Note.DEMONSTRATION_FINISHED)
            return TeacherAction(hand=self.hand(self.start + [0.0, 0.0, s * self.cfg.lift_m]))
        if self.phase == "trained" and t - self.phase_t >= 0.1:
            self.round = 1
            self._goto("executing", t)
            return TeacherAction(event="execute", note=Note.ROUND_STARTED, note_detail={"round": 1})
        if self.phase == "executing" and t - self.phase_t >= 1.0:
            return self.finish_round(t, LiftRound(round=1, feedback=False, success=True, ended="watched",
                                                  height_seen=float(x[2] - self.start[2])))
        if self.phase == "round_end":
            return self.finish_session(t, True)
        return TeacherAction()


class LiftExperiment(Experiment):
    doc = "Lift the arm by hand and let the policy hold it (a test)."

    def analyse(self, rec, teacher_rounds):
        rounds = [LiftRound.from_dict(d) for d in teacher_rounds]
        return {"demo_time_s": demo_time(rec), "height_m": rounds[-1].height_seen,
                "trained": len(rec.events_named(PolicyEvent.TRAINED))}

    def summarise(self, runs):
        return {"height_m": stats([r["height_m"] for r in runs])}

    def report(self, summary, runs, out_dir, recs):
        return f"lifted {summary['height_m']['mean']:.3f} m"


@pytest.fixture
def lift():
    registry.register_teacher("lift-test", LiftTeacher)
    spec = ExperimentSpec(name="lift-test", description="a throw-away experiment of the registry test",
                          scene="unplug", task="lift-test", teacher_config={"lift_m": 0.04}, runs=1, max_time_s=10.0)
    exp = registry.register(spec, LiftExperiment)
    yield exp
    registry.unregister("lift-test")
    registry.unregister_teacher("lift-test")


def test_a_registered_experiment_resolves_and_runs(lift):
    exp = registry.experiment("lift-test")
    assert exp is lift and "lift-test" in registry.experiments() and registry.teachers()["lift-test"] is LiftTeacher
    spec = exp.spec
    res = run_session(spec.scene, lambda info: registry.make_teacher(spec.task, info, dict(spec.teacher_config)),
                      policy_config=PolicyConfig(n_restarts=1), seed=0, max_time_s=spec.max_time_s)
    assert res.teacher.finished and res.teacher.success and res.teacher.cfg.lift_m == 0.04
    rec = from_trace(res.trace)
    m = exp.analyse(rec, [e[3] for e in rec.events_named(Note.ROUND_FINISHED)])
    # the hand lifted the TCP 4 cm over 1 s and dwelt 0.5 s more; executing, the learned policy keeps it up
    # there (or carries it a little further along the lift), it does not fall back to the start
    assert m["trained"] == 1 and 1.5 <= m["demo_time_s"] <= 1.7
    assert 0.025 <= m["height_m"] <= 0.08
    s = exp.summarise([m])
    assert s["height_m"]["n"] == 1 and exp.report(s, [m], Path("."), [rec]).startswith("lifted 0.0")


def test_registry_refuses_a_clash_and_an_unknown_name(lift):
    other = ExperimentSpec(name="lift-test", description="another", scene="unplug", task="lift-test")
    with pytest.raises(ConfigError, match="already registered"):
        registry.register(other, LiftExperiment)
    with pytest.raises(ConfigError, match="unknown experiment 'nope'; known: .*unplug"):
        registry.experiment("nope")
    with pytest.raises(ConfigError, match="no scripted teacher for task 'nope'"):
        registry.make_teacher("nope", {})
    with pytest.raises(ConfigError, match="bad teacher config"):
        registry.make_teacher("lift-test", {}, {"no_such_field": 1})


@pytest.mark.parametrize("bad", [dict(runs=0), dict(description=""), dict(description="two\nlines"),
                                 dict(max_time_s=-1.0), dict(phases=("teach", "x"))])
def test_spec_is_validated(bad):
    with pytest.raises(ConfigError):
        ExperimentSpec(**{"name": "x", "description": "d", "scene": "unplug", "task": "unplug", **bad})


def test_the_paper_experiments_are_registered_with_their_teachers():
    names = set(registry.experiments())
    assert names >= {"unplug", "unplug-multi", "disturbance", "box", "box-ablation", "whiteboard",
                     "whiteboard-obstacle", "whiteboard-nullspace-off", "insert"}
    assert set(registry.teachers()) >= {"unplug", "disturbance", "box", "whiteboard", "insert"}
    for exp in registry.experiments().values():
        assert all(t in registry.teachers() for t in exp.spec.tasks())


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", "experiment", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_list_prints_one_line_per_experiment_with_its_description():
    proc = _cli("list")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    exps = registry.experiments()
    assert len(lines) == 1 + len(exps) and lines[0].split() == ["experiment", "scene", "runs", "description"]
    for line, (name, exp) in zip(lines[1:], exps.items()):
        assert line.split()[:3] == [name, exp.spec.scene, str(exp.spec.runs)]
        assert line.endswith(exp.spec.description)


@pytest.mark.parametrize("option", ["--runs", "--jobs"])
@pytest.mark.parametrize("runs", ["-1", "0"])
def test_runs_or_jobs_below_one_is_one_line_and_exit_2(option, runs, tmp_path):
    proc = _cli("unplug", option, runs, "--out", str(tmp_path))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"ilosa experiment: {option} must be >= 1, got {runs}"]
    assert not any(tmp_path.iterdir())  # nothing ran, nothing written


def test_an_unknown_experiment_is_one_line_and_exit_2(tmp_path):
    proc = _cli("nope", "--out", str(tmp_path))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "unknown experiment 'nope'" in proc.stderr and "unplug" in proc.stderr
