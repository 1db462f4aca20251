"""Offscreen pictures and the benchmark script run (timings are printed by the script, not asserted)."""

import pytest

from sim_bridge import PandaSim
from sim_bridge import bench
from sim_bridge.render import RenderError


def test_offscreen_png(tmp_path):
    sim = PandaSim("whiteboard")
    try:
        path = sim.render(str(tmp_path / "board.png"), width=320, height=240)
    except RenderError as exc:
        pytest.skip(f"no OpenGL here: {exc}")
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert img.shape[:2] == (240, 320)
    assert img[..., :3].std() > 0.01  # not a blank frame


def test_viewer_refuses_without_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RenderError):
        PandaSim("free").view()


def test_bench_prints_a_table(capsys):
    rows = bench.main(seconds=0.05, runs=1, scenes=("free", "box"))
    assert [r["scene"] for r in rows] == ["free", "box"]
    for r in rows:
        assert r["rtf"] > 0 and r["bare_rtf"] > 0 and r["rtf_cpu"] > 0
        # the columns are one measurement seen two ways: RTF is the timestep over the time of a step
        assert r["rtf"] == pytest.approx(1e-3 / (r["us_per_step"] * 1e-6))
        assert r["ctrl_us"] == pytest.approx(r["us_per_step"] - r["bare_us"])
    out = capsys.readouterr().out
    assert "RTF" in out and "bare us" in out and out.count("load average") == 2


def test_every_scene_has_a_push(capsys):
    """The bench's default is every scene: each needs its attractor step (pick once had none: a KeyError)."""
    from sim_bridge.scenes import SCENES

    assert set(bench.PUSH) == set(SCENES)
    rows = bench.main(seconds=0.02, runs=1, scenes=("pick",), hand=True)
    assert [r["scene"] for r in rows] == ["pick"] and rows[0]["rtf_cpu"] > 0
