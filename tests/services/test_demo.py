"""``ilosa demo`` in lockstep, as CI runs it: four processes, the plug out, the goal within 3 cm, repeatable."""

import json
import subprocess
import sys

import pytest
from mcap.reader import make_reader

pytestmark = pytest.mark.slow

DETERMINISTIC = ("goal_error_m", "data_efficiency", "feedback_time_s", "demo_time_s", "n_points", "success",
                 "rounds", "feedback_inputs", "appended", "feedback_messages", "round_details")


def run_demo(out, seed=0):
    proc = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--out", str(out), "--seed", str(seed)],
                          capture_output=True, text=True, timeout=900)
    assert (out / "metrics.json").exists(), proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc, json.loads((out / "metrics.json").read_text()), out


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    return run_demo(tmp_path_factory.mktemp("demo1"))


def test_demo_unplugs_and_reaches_the_goal(first):
    proc, m, _ = first
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert m["plug_out"] and m["success"]
    assert m["goal_error_m"] <= 0.03
    assert len({s["pid"] for s in m["services"]}) >= 4
    assert {"plant", "policy", "teacher", "logger"} <= {s["name"] for s in m["services"]}
    assert 0.0 < m["data_efficiency"] <= 1.0 and m["n_points"] > 10
    assert m["demo_time_s"] > 1.0 and m["feedback_time_s"] > 0.0


def test_demo_writes_its_files(first):
    _, _, folder = first
    for name in ("report.md", "metrics.json", "session.mcap", "model.npz", "attractor_field.png", "scene3d.png"):
        assert (folder / name).stat().st_size > 0, name
    report = (folder / "report.md").read_text()
    assert "paper" in report and "Goal error" in report
    with open(folder / "session.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic for c in summary.channels.values()}
    assert {"ilosa/panda/state", "ilosa/panda/cmd/impedance", "ilosa/panda/teleop/feedback"} <= topics
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values() if s.name.startswith("ilosa."))
    assert {"/viz/tf", "/viz/robot", "/viz/command", "/viz/log", "ilosa/panda/metrics"} <= topics


def test_same_seed_same_metrics(first, tmp_path):
    _, m1, _ = first
    _, m2, _ = run_demo(tmp_path / "demo2")
    for key in DETERMINISTIC:
        assert m1[key] == m2[key], key
