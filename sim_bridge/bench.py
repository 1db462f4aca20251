"""Real-time factor of physics plus the full controller, per scene, beside bare ``mj_step``.

    python -m sim_bridge.bench [--seconds 2] [--runs 5] [--scenes free unplug ...] [--hand]

Each run resets the scene, commands a 5-8 cm attractor step at 600 N/m (:data:`PUSH`: the plug
is pulled free, the box pushed, the board pressed, the peg moved, the open hand lowered toward the block) and times
``PandaSim.step`` over the simulated horizon on one core (with ``--hand``, the teacher's virtual hand
held throughout, pulling the TCP toward the same target at its default stiffness and damping, as in every
demonstration and kinesthetic correction: the plant then also computes the hand's wrench each step);
then, in the same run
and on the same ``MjData``, as many bare ``mj_step`` calls (physics alone, the
controller's torques of the last step held). The table shows per scene the
median over the runs of

- ``RTF``: simulated seconds per wall second with the controller (timestep / wall time per step);
- ``us/step``: wall time of one physics step with the controller [us];
- ``bare us``, ``bare RTF``: the same for bare ``mj_step``;
- ``ctrl us``: ``us/step - bare us``, what the controller and the scene's readouts add [us];
- ``RTF cpu``: the RTF from the thread's CPU time instead of wall time, which on a
  loaded machine is closer to what an idle core would do (wall time also counts the
  time the thread waited for a core).

A first, untimed run warms the caches and the allocator. The load average is printed
before and after the table: compare figures taken at different loads by the
same-run ratios, not by the absolute times.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import mujoco
import numpy as np

from .scenes import SCENES
from .sim import PandaSim

PUSH = {"free": (0.05, 0.0, 0.0), "unplug": (0.0, 0.0, 0.06), "box": (0.0, 0.05, 0.0),
        "whiteboard": (0.08, 0.0, 0.0), "insert": (0.0, 0.0, -0.05), "pick": (0.05, 0.0, -0.05)}
"""The attractor step [m] from the start, per scene: every scene of :data:`sim_bridge.scenes.SCENES` has one."""


def _load() -> str:
    return "load average %.2f %.2f %.2f (1, 5, 15 min)" % os.getloadavg()


def time_scene(scene: str, seconds: float, runs: int, hand: bool = False) -> dict[str, float]:
    """Median per-step times [us] with and without the controller, and the RTFs, over ``runs`` runs
    (``hand``: with the virtual hand held)."""
    sim = PandaSim(scene)
    h = sim.config.timestep
    n = max(1, int(round(seconds / h)))
    wall, cpu, bare = [], [], []
    for run in range(runs + 1):  # run 0 warms up and is not counted
        st = sim.reset()
        sim.command(st.tcp_pos + np.asarray(PUSH[scene]), [600.0, 600.0, 600.0])
        if hand:
            sim.set_hand(st.tcp_pos + np.asarray(PUSH[scene]))
        c0, t0 = time.thread_time(), time.perf_counter()
        sim.step(n)
        t1, c1 = time.perf_counter(), time.thread_time()
        m, d = sim.model, sim.data
        t2 = time.perf_counter()
        for _ in range(n):
            mujoco.mj_step(m, d)
        t3 = time.perf_counter()
        if run:
            wall.append((t1 - t0) / n)
            cpu.append((c1 - c0) / n)
            bare.append((t3 - t2) / n)
    step, step_cpu, bare_s = statistics.median(wall), statistics.median(cpu), statistics.median(bare)
    return {"us_per_step": step * 1e6, "rtf": h / step, "bare_us": bare_s * 1e6, "bare_rtf": h / bare_s,
            "ctrl_us": (step - bare_s) * 1e6, "rtf_cpu": h / step_cpu if step_cpu > 0 else float("inf")}


def main(seconds: float = 2.0, runs: int = 5, scenes: tuple[str, ...] = SCENES, hand: bool = False) -> list[dict]:
    """Time every scene and print the table (and the load average before and after); returns its rows."""
    rows = []
    print(f"# {_load()}; {runs} runs of {seconds:g} s per scene, medians{', hand held' if hand else ''}")
    print(f"{'scene':<11} {'RTF':>7} {'us/step':>8} {'bare us':>8} {'bare RTF':>9} {'ctrl us':>8} {'RTF cpu':>8}")
    for scene in scenes:
        r = time_scene(scene, seconds, runs, hand)
        rows.append({"scene": scene, **r})
        print(f"{scene:<11} {r['rtf']:7.1f} {r['us_per_step']:8.1f} {r['bare_us']:8.1f} {r['bare_rtf']:9.0f} "
              f"{r['ctrl_us']:8.1f} {r['rtf_cpu']:8.1f}")
    print(f"# {_load()}")
    return rows


def _cli() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per run")
    parser.add_argument("--runs", type=int, default=5, help="timed runs per scene (median reported)")
    parser.add_argument("--scenes", nargs="*", default=list(SCENES), choices=list(SCENES))
    parser.add_argument("--hand", action="store_true", help="hold the virtual hand throughout (issue #31's case)")
    args = parser.parse_args()
    if args.seconds <= 0 or args.runs < 1:
        parser.error(f"--seconds must be > 0 and --runs >= 1 (got {args.seconds}, {args.runs})")
    main(args.seconds, args.runs, tuple(args.scenes), args.hand)


if __name__ == "__main__":
    _cli()
