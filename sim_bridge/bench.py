"""Real-time factor of physics plus the full controller, per scene.

    python -m sim_bridge.bench [--seconds 2] [--runs 5] [--scenes free unplug ...]

Each run resets the scene, commands a 5 cm attractor step at 600 N/m (the plug
is pulled free, the box pushed, the board pressed, the peg moved) and times
``PandaSim.step`` over the simulated horizon on one core. The table shows the
median over the runs of the real-time factor (simulated seconds per wall second)
and of the cost of one 1 ms step, and, for reference, bare ``mj_step`` without
the controller.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np

from .scenes import SCENES
from .sim import PandaSim

PUSH = {"free": (0.05, 0.0, 0.0), "unplug": (0.0, 0.0, 0.06), "box": (0.0, 0.05, 0.0),
        "whiteboard": (0.08, 0.0, 0.0), "insert": (0.0, 0.0, -0.05)}


def time_scene(scene: str, seconds: float, runs: int) -> dict[str, float]:
    """Median wall time per step [us] with and without the controller, and the RTF."""
    sim = PandaSim(scene)
    n = int(round(seconds / sim.config.timestep))
    per_step, bare = [], []
    for _ in range(runs):
        st = sim.reset()
        sim.command(st.tcp_pos + np.asarray(PUSH[scene]), [600.0, 600.0, 600.0])
        t0 = time.perf_counter()
        sim.step(n)
        per_step.append((time.perf_counter() - t0) / n)
        m, d = sim.model, sim.data
        t0 = time.perf_counter()
        for _ in range(n):
            mujoco.mj_step(m, d)
        bare.append((time.perf_counter() - t0) / n)
    step = statistics.median(per_step)
    return {"us_per_step": step * 1e6, "rtf": sim.config.timestep / step,
            "bare_us": statistics.median(bare) * 1e6}


def main(seconds: float = 2.0, runs: int = 5, scenes: tuple[str, ...] = SCENES) -> list[dict]:
    """Time every scene and print the table; returns its rows."""
    rows = []
    print(f"{'scene':<11} {'RTF':>7} {'us/step':>8} {'bare mj_step us':>16}")
    for scene in scenes:
        r = time_scene(scene, seconds, runs)
        rows.append({"scene": scene, **r})
        print(f"{scene:<11} {r['rtf']:7.1f} {r['us_per_step']:8.1f} {r['bare_us']:16.1f}")
    return rows


def _cli() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per run")
    parser.add_argument("--runs", type=int, default=5, help="runs per scene (median reported)")
    parser.add_argument("--scenes", nargs="*", default=list(SCENES), choices=list(SCENES))
    args = parser.parse_args()
    main(args.seconds, args.runs, tuple(args.scenes))


if __name__ == "__main__":
    _cli()
