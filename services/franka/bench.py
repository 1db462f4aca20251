"""Loop-rate figures of the franka backend against franky-sim: ``python -m services.franka.bench [--cycles N]``.

Three rows, same run, same machine, each against a fresh franky-sim process on its own loopback address:

- ``bare pylibfranka``: the baseline, ``readOnce`` then ``writeOnce(Torques(0))``, nothing else;
- ``torque loop``: :class:`services.franka.loop.TorqueLoop` in hold (model terms, the impedance law, limits,
  snapshot), without the Zenoh side;
- ``law only``: one :meth:`FrankaLaw.torque` call on fixed libfranka arrays, no robot (the compute budget).

Columns: cycles, wall rate [Hz], late cycles (robot-time period > 1.5 ms: packets the loop missed), worst
robot-time period [ms], mean wall time per cycle [ms]. franky-sim is a Python server: its own step rate is
the ceiling of the first two rows (the README's table says what this machine measured).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .config import FrankaConfig
from .law import FrankaLaw, Setpoint
from .loop import TorqueLoop

ROOT = Path(__file__).resolve().parents[2]


class _Sim:
    def __init__(self) -> None:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen([sys.executable, "-m", "services.franka.simulator"], env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline().split()
        if not line or line[0] != "ready":
            self.close()
            raise RuntimeError("franky-sim did not start")
        self.host = line[1]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def bare(host: str, cycles: int) -> dict:
    import pylibfranka as plf

    robot = plf.Robot(host, plf.RealtimeConfig.kIgnore)
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    ctrl = robot.start_torque_control()
    zero = plf.Torques([0.0] * 7)
    late, worst = 0, 0.0
    t0 = time.perf_counter()
    for _ in range(cycles):
        _state, period = ctrl.readOnce()
        p = period.to_sec()
        late += p > 0.0015
        worst = max(worst, p)
        ctrl.writeOnce(zero)
    wall = time.perf_counter() - t0
    fin = plf.Torques([0.0] * 7)
    fin.motion_finished = True
    ctrl.readOnce()
    ctrl.writeOnce(fin)
    return {"cycles": cycles, "hz": cycles / wall, "late": late, "worst_ms": worst * 1e3, "ms": wall / cycles * 1e3}


def ours(host: str, cycles: int) -> dict:
    loop = TorqueLoop(FrankaConfig(robot_ip=host, realtime=False), max_cycles=cycles)
    t0 = time.perf_counter()
    loop.run()
    wall = time.perf_counter() - t0
    s = loop.stats
    return {"cycles": s["cycles"], "hz": s["cycles"] / wall, "late": s["late_cycles"],
            "worst_ms": s["worst_period_ms"], "ms": wall / max(s["cycles"], 1) * 1e3}


def law_only(reps: int) -> dict:
    from sim_bridge import PandaSim

    sim = PandaSim("free")
    m, d = sim.model, sim.data
    import mujoco

    jp, jr = np.zeros((3, 7)), np.zeros((3, 7))
    mujoco.mj_jacSite(m, d, jp, jr, sim._h.site)
    mass = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, mass)
    st = sim.state()
    law = FrankaLaw()
    law.install(Setpoint("impedance", st.tcp_pos + 0.01, st.tcp_quat, np.full(3, 500.0), st.q, 5.0))
    args = (st.q, st.dq, st.tcp_pos, st.tcp_quat, np.vstack([jp, jr]), mass, np.asarray(d.qfrc_bias))
    t0 = time.perf_counter()
    for _ in range(reps):
        law.torque(*args)
    wall = time.perf_counter() - t0
    return {"cycles": reps, "hz": reps / wall, "late": "-", "worst_ms": "-", "ms": wall / reps * 1e3}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.franka.bench", description=__doc__.split("\n")[0])
    parser.add_argument("--cycles", type=int, default=3000, help="cycles per row (default %(default)s)")
    args = parser.parse_args(argv)
    rows = []
    for name, fn in (("bare pylibfranka (baseline)", bare), ("torque loop (ours)", ours)):
        sim = _Sim()
        try:
            rows.append((name, fn(sim.host, args.cycles)))
        finally:
            sim.close()
    rows.append(("law only (ours, no robot)", law_only(args.cycles)))
    print(f"| {'row':28s} | cycles | wall Hz | late > 1.5 ms | worst period ms | ms / cycle |")  # the product
    print(f"|{'-' * 30}|-------:|--------:|--------------:|----------------:|-----------:|")
    for name, r in rows:
        worst = r["worst_ms"] if isinstance(r["worst_ms"], str) else f"{r['worst_ms']:.1f}"
        print(f"| {name:28s} | {r['cycles']:6d} | {r['hz']:7.0f} | {str(r['late']):>13s} | {worst:>15s} "
              f"| {r['ms']:10.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
