"""``ilosa demo`` in lockstep, as CI runs it: four processes, the plug out, the goal within 3 cm, repeatable
(seed 0 twice: ``test_secure.py``'s run under mTLS; and under another BLAS kernel, below)."""

import math
import os
import platform

import pytest
from mcap.reader import make_reader

from .procs import run_demo

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("demo")]  # the demo_seed0 run is shared

DETERMINISTIC = ("goal_error_m", "data_efficiency", "feedback_time_s", "demo_time_s", "n_points", "success",
                 "rounds", "feedback_inputs", "appended", "feedback_messages", "round_details")


@pytest.fixture(scope="module")
def first(demo_seed0):
    return demo_seed0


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


# The same seed giving the same metrics (the DETERMINISTIC keys of two metrics.json files, exactly) is shown by
# tests/services/test_secure.py: its demo under mTLS is a second, independent run of seed 0 in the same group,
# compared key by key with this one.


def _close(a, b, rtol, path="metrics"):
    """Assert two metric values equal: numbers within ``rtol`` (relative) or one unit of their sixth significant
    digit, whichever is larger; the rest exactly."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], rtol, f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, rtol, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        # metrics.json keeps six significant digits, so a difference of 1e-8 can flip the last one
        big = max(abs(a), abs(b))
        last_digit = 10.0 ** (math.floor(math.log10(big)) - 5) if big > 0 else 0.0
        assert abs(a - b) <= max(rtol * big, 1.000001 * last_digit, 1e-12), f"{path}: {a!r} != {b!r}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def _openblas_kernel():
    from threadpoolctl import threadpool_info

    return next((i.get("architecture") or "" for i in threadpool_info() if i["internal_api"] == "openblas"), "")


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="OpenBLAS x86-64 kernel names")
def test_another_blas_kernel_gives_the_same_metrics(first, tmp_path):
    """The README's promise across machines: another BLAS kernel (another CPU) gives the demo's metrics to 1e-6.

    The demo runs once more with OpenBLAS forced to another of its x86-64 kernels (Haswell, or Sandybridge where
    this process already runs Haswell). Counts and verdicts are equal; real numbers agree to 1e-6 relative, or to
    the last of the six digits metrics.json keeps (measured: goal_error_seen 0.00506234 against 0.00506233).
    Bit-identity is promised only on one machine (same kernel, same calls), so it is not asserted here.
    """
    _, m1, _ = first
    other = "Sandybridge" if _openblas_kernel() == "Haswell" else "Haswell"
    proc, m2, _ = run_demo(tmp_path / "demo_other_kernel", env=dict(os.environ, OPENBLAS_CORETYPE=other))
    assert proc.returncode == 0, proc.stderr[-3000:]
    for key in DETERMINISTIC:
        _close(m1[key], m2[key], 1e-6, key)
