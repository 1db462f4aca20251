"""Reduced runs of the unplug experiments through the real processes, checked against the physical facts."""

import json
import subprocess
import sys

import pytest

from services.experiments.inprocess import run_session
from services.experiments.unplug.teacher import UnplugTeacherConfig, UnplugTeacher
from services.experiments.compare_metrics import differences
from tests.experiments.same import assert_same

pytestmark = pytest.mark.slow


def experiment(name, out, runs=1, seed=0, jobs=1):
    proc = subprocess.run([sys.executable, "-m", "services.cli", "experiment", name, "--runs", str(runs),
                           "--seed", str(seed), "--out", str(out), "--jobs", str(jobs)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((out / name / "metrics.json").read_text())


def test_unplug_comes_out_and_reaches_the_goal_and_repeats(tmp_path):
    # seeds 0 and 1 side by side (--jobs 2)
    both = experiment("unplug", tmp_path / "b", runs=2, jobs=2)["runs"]
    run = both[0]
    assert run["plug_out"] and run["success"] and run["goal_error_m"] <= 0.03
    assert run["feedback_time_s"] > 0 and 0 < run["data_efficiency"] <= 1
    assert (tmp_path / "b" / "unplug" / "report.md").read_text().count("paper") >= 1
    # seed 1 alone gives what it gave beside seed 0: a lockstep session is a function of its seed
    alone = experiment("unplug", tmp_path / "c", seed=1)["runs"][0]
    assert list(differences(alone, both[1], 0.0)) == []
    # and they did run side by side: seed 1's session started before seed 0's recording was closed
    folder = tmp_path / "b" / "unplug"
    assert (folder / "run2" / "sim.json").stat().st_mtime < (folder / "run1" / "session.mcap").stat().st_mtime


def test_three_demonstrations_at_different_heights(tmp_path):
    run = experiment("unplug-multi", tmp_path)["runs"][0]
    assert run["demos"] == 3
    assert run["plug_out"] and run["goal_error_m"] <= 0.03


def test_the_prior_lowers_the_disturbed_goal_error(tmp_path):
    run = experiment("disturbance", tmp_path)["runs"][0]
    assert run["teach"]["success"]
    assert run["with_prior"]["goal_error_m"] < run["without_prior"]["goal_error_m"]
    assert (tmp_path / "disturbance" / "disturbance.png").stat().st_size > 0
    # the processes in lockstep are a function of the seed: one process stepping the same session agrees
    here = _disturbance_in_process(seed=0)
    for variant in ("with_prior", "without_prior"):
        for key in ("goal_error_m", "max_error_m", "final_error_m"):
            assert here[variant][key] == pytest.approx(run[variant][key], rel=1e-9, abs=1e-12), (variant, key)


def _disturbance_in_process(seed: int) -> dict:
    """The disturbance experiment's run for ``seed`` in one process: teach, then execute the saved model."""
    from ilosa import PolicyConfig
    from services.experiments.registry import experiment
    from services.experiments.recording import from_trace
    from services.experiments.registry import make_teacher

    exp = experiment("disturbance")
    spec = exp.spec
    taught = run_session(spec.scene, lambda info: make_teacher(spec.task, info,
                                                                  {**spec.teacher_config, "seed": seed}),
                         policy_config=PolicyConfig.from_dict(dict(spec.policy_config)), seed=seed)
    assert taught.teacher.success
    blob = taught.session.policy
    out = {}
    for variant in spec.phases[1:]:
        d = spec.disturbed
        overrides = {**d.policy_config, "use_stabilisation": variant == "with_prior"}
        policy = _copy(blob)
        policy.configure_execution_inplace(**overrides)  # as the policy server does with --load
        res = run_session(spec.scene, lambda info: make_teacher(d.task, info,
                                                                   {**d.teacher_config, "seed": seed}),
                          policy_config=policy.config, seed=seed, policy=policy)
        out[variant] = exp.analyse(from_trace(res.trace), res.teacher.rounds)
    return out


def _copy(policy):
    import tempfile
    from pathlib import Path

    from ilosa import Policy

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "model.npz"
        policy.save(path)
        return Policy.load(path)


def test_in_process_session_matches_itself_for_a_seed():
    cfg = UnplugTeacherConfig(variation=0.2, seed=3)
    a = run_session("unplug", lambda info: UnplugTeacher(info, cfg), seed=3, record_trace=False).metrics
    b = run_session("unplug", lambda info: UnplugTeacher(info, cfg), seed=3, record_trace=False).metrics
    assert_same(a, b)  # every key, round_details included; NaN equals NaN
